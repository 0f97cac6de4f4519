#!/usr/bin/env python3
"""Checks the relative links of the project's Markdown: every `[text](path)` and
`![alt](path)` outside code must name a file or folder that exists, and a `#anchor` must
be a heading of the target (GitHub's slugs). Web links are not fetched.

Run: python3 scripts/check_md_links.py [FILE.md ...]
(default: README.md, ARCHITECTURE.md, CONTRIBUTING.md, docs/*.md, models/*.md).
Prints each broken link as FILE:LINE: TARGET (why) and exits 1 if there is any.
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def slug(heading):
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"`([^`]*)`", r"\1", heading.strip()).lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path):
    seen, out, fenced = {}, set(), False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        m = re.match(r"#{1,6}\s+(.*)", line)
        if m and not fenced:
            s = slug(m.group(1))
            n = seen.get(s, 0)
            seen[s] = n + 1
            out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(path):
    fenced = False
    for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if fenced:
            continue
        for m in LINK.finditer(re.sub(r"`[^`]*`", "", line)):
            yield no, m.group(1)


def main(argv):
    files = [Path(a).resolve() for a in argv] or (
        [ROOT / "README.md", ROOT / "ARCHITECTURE.md", ROOT / "CONTRIBUTING.md"]
        + sorted((ROOT / "docs").glob("*.md"))
        + sorted((ROOT / "models").glob("*.md"))
    )
    bad = 0
    for f in files:
        if not f.exists():
            print(f"{f}: missing")
            bad += 1
            continue
        for no, target in links(f):
            if re.match(r"[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (f.parent / path).resolve() if path else f.resolve()
            why = None
            if not dest.exists():
                why = "no such file"
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                why = f"no heading #{anchor}"
            if why:
                print(f"{f.relative_to(ROOT)}:{no}: {target} ({why})")
                bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
