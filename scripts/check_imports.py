#!/usr/bin/env python3
"""The import graph of src/ against ARCHITECTURE.md's layers.

Reads every `use` and every inline `crate::`/`super::`/`self::` path of the non-test code
of each file under src/ (comments, strings and `#[cfg(test)]` items left out; files that
only tests compile, such as `refine/tests.rs`, skipped), resolves each to the file that
defines it (through `pub use` re-exports), and reports

- import loops between files: groups of files that reach each other through their
  imports (strongly connected components of more than one file), and
- imports up the layers: a file of a module that uses a module of a higher layer, or of
  its own layer (the layers are the table under "### Layers" in ARCHITECTURE.md).

Exit status 0 when both are zero, 1 otherwise. `--graph` prints every edge.

    python3 scripts/check_imports.py [--root DIR] [--graph]
"""

import argparse
import re
import sys
from pathlib import Path


def strip_comments_and_strings(text):
    """The source with comments and the contents of string and char literals blanked
    (newlines kept, so line numbers stay)."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            i = j
            continue
        if text.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append("\n" * text.count("\n", i, j))
            i = j
            continue
        m = re.match(r'b?r(#*)"', text[i:])
        if m and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            end = '"' + m.group(1)
            j = text.find(end, i + m.end())
            j = n if j < 0 else j + len(end)
            out.append('""' + "\n" * text.count("\n", i, j))
            i = j
            continue
        if c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append('""' + "\n" * text.count("\n", i, j))
            i = j + 1
            continue
        if c == "'":
            # A char literal ('a', '\n', '\u{..}') or a lifetime ('a).
            m = re.match(r"'(\\u\{[0-9a-fA-F]+\}|\\.|[^\\'])'", text[i:])
            if m:
                out.append("' '")
                i += m.end()
                continue
        out.append(c)
        i += 1
    return "".join(out)


def matching_brace(text, open_at):
    depth = 0
    for j in range(open_at, len(text)):
        if text[j] == "{":
            depth += 1
        elif text[j] == "}":
            depth -= 1
            if depth == 0:
                return j
    return len(text) - 1


CFG_TEST = re.compile(r"#\[cfg\((test|all\(test[^\]]*\))\)\]")


def strip_test_items(text):
    """Blanks each item under `#[cfg(test)]` (a module, a function, an impl, a use)."""
    while True:
        m = CFG_TEST.search(text)
        if not m:
            return text
        j = m.end()
        # Further attributes of the same item.
        while True:
            a = re.match(r"\s*#\[[^\]]*\]", text[j:])
            if not a:
                break
            j += a.end()
        semi = text.find(";", j)
        brace = text.find("{", j)
        if brace >= 0 and (semi < 0 or brace < semi):
            end = matching_brace(text, brace) + 1
        else:
            end = (semi if semi >= 0 else len(text) - 1) + 1
        text = text[: m.start()] + "\n" * text.count("\n", m.start(), end) + text[end:]


def expand_use_tree(tree):
    """`a::{b, c::{d, e}}` -> [[a, b], [a, c, d], [a, c, e]] (`self` drops, `as` names
    and globs stay as the path they name)."""
    tree = re.sub(r"\s+as\s+\w+", "", tree)
    tree = re.sub(r"\s+", "", tree)

    def parse(s):
        # Returns list of segment lists for s.
        if s.startswith("::"):
            s = s[2:]
        depth, parts, start = 0, [], 0
        brace = None
        for k, ch in enumerate(s):
            if ch == "{":
                if depth == 0 and brace is None:
                    brace = k
                depth += 1
            elif ch == "}":
                depth -= 1
        if brace is None:
            segs = [x for x in s.split("::") if x and x != "*"]
            return [segs]
        prefix = [x for x in s[:brace].split("::") if x]
        inner = s[brace + 1 : s.rfind("}")]
        items, depth, start = [], 0, 0
        for k, ch in enumerate(inner):
            if ch == "{":
                depth += 1
            elif ch == "}":
                depth -= 1
            elif ch == "," and depth == 0:
                items.append(inner[start:k])
                start = k + 1
        items.append(inner[start:])
        result = []
        for it in items:
            if not it:
                continue
            for sub in parse(it):
                if sub == ["self"]:
                    result.append(prefix)
                else:
                    result.append(prefix + sub)
        return result

    return parse(tree)


class Crate:
    def __init__(self, src):
        self.src = src
        self.files = {}  # module path tuple -> Path
        self.test_only = set()
        for p in sorted(src.rglob("*.rs")):
            rel = p.relative_to(src)
            if rel.parts[0] in ("main.rs", "bin"):
                continue
            parts = list(rel.parts)
            if parts == ["lib.rs"]:
                mod = ()
            elif parts[-1] == "mod.rs":
                mod = tuple(parts[:-1])
            else:
                mod = tuple(parts[:-1]) + (parts[-1][:-3],)
            self.files[mod] = p
        self.text = {}
        for mod, p in self.files.items():
            self.text[mod] = strip_comments_and_strings(p.read_text())
        # Child modules declared under #[cfg(test)] (and everything inside them).
        for mod, t in self.text.items():
            for m in re.finditer(
                r"#\[cfg\(test\)\]\s*(?:#\[[^\]]*\]\s*)*(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;",
                t,
            ):
                self.test_only.add(mod + (m.group(1),))
        self.test_only = {
            m for m in self.files if any(m[: len(t)] == t for t in self.test_only)
        }
        self.reexports = {}  # module -> {name: absolute path}
        for mod in self.files:
            self.reexports[mod] = {}
        for mod in self.files:
            t = strip_test_items(self.text[mod])
            for m in re.finditer(r"\bpub(?:\([^)]*\))?\s+use\s+([^;]+);", t):
                for segs in expand_use_tree(m.group(1)):
                    absolute = self.absolute(mod, segs)
                    if absolute:
                        self.reexports[mod][segs[-1]] = absolute

    def is_module(self, path):
        return tuple(path) in self.files

    def absolute(self, mod, segs):
        """The crate-absolute path of `segs` used in module `mod`, or None (an outside
        crate or std)."""
        if not segs:
            return None
        head = segs[0]
        if head == "crate":
            return list(segs[1:])
        if head in ("super", "self"):
            base = list(mod)
            rest = list(segs)
            while rest and rest[0] in ("super", "self"):
                if rest[0] == "super":
                    base = base[:-1]
                rest = rest[1:]
            return base + rest
        if self.is_module(mod + (head,)):
            return list(mod) + list(segs)
        return None

    def resolve(self, path, depth=0):
        """The module (file) that defines what `path` names."""
        best = ()
        for k in range(len(path), -1, -1):
            if self.is_module(path[:k]):
                best = tuple(path[:k])
                break
        rest = path[len(best) :]
        if rest and depth < 8:
            target = self.reexports.get(best, {}).get(rest[0])
            if target:
                return self.resolve(list(target) + list(rest[1:]), depth + 1)
        return best

    def uses(self, mod):
        """Modules (files) `mod` uses, outside its tests."""
        t = strip_test_items(self.text[mod])
        found = set()
        use_spans = []
        for m in re.finditer(r"\buse\s+([^;]+);", t):
            use_spans.append((m.start(), m.end()))
            if re.search(r"\bpub(?:\([^)]*\))?\s+$", t[max(0, m.start() - 16) : m.start()]):
                # A re-export: users of the name are resolved through it to its file.
                continue
            for segs in expand_use_tree(m.group(1)):
                absolute = self.absolute(mod, segs)
                if absolute is not None:
                    found.add(self.resolve(absolute))
        rest = list(t)
        for a, b in use_spans:
            rest[a:b] = " " * (b - a)
        rest = "".join(rest)
        for m in re.finditer(r"(?<![\w:])((?:crate|super|self)(?:::\w+)+)", rest):
            segs = m.group(1).split("::")
            absolute = self.absolute(mod, segs)
            if absolute is not None:
                found.add(self.resolve(absolute))
        found.discard(mod)
        return found


def read_layers(architecture):
    """{top-level module: layer number} from the table under "### Layers"."""
    text = architecture.read_text()
    sec = text.split("### Layers", 1)[1]
    layers = {}
    for line in sec.splitlines():
        m = re.match(r"\|\s*(\d+)\s*\|([^|]*)\|", line)
        if m:
            for name in re.findall(r"`([\w:]+)`", m.group(2)):
                layers[name] = int(m.group(1))
        elif layers and line.startswith("##"):
            break
    return layers


def layer_of(mod, layers):
    """The layer of a module: the longest `a::b` entry that is a prefix of it."""
    for k in range(len(mod), 0, -1):
        name = "::".join(mod[:k])
        if name in layers:
            return name, layers[name]
    return None, None


def sccs(nodes, edges):
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]
    sys.setrecursionlimit(10000)

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            out.append(sorted(comp))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return [c for c in out if len(c) > 1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", default=".", help="the repository (default: .)")
    ap.add_argument("--graph", action="store_true", help="print every edge")
    args = ap.parse_args()
    root = Path(args.root)
    crate = Crate(root / "src")
    layers = read_layers(root / "ARCHITECTURE.md")
    name = lambda m: "::".join(m) if m else "crate"
    mods = [m for m in crate.files if m not in crate.test_only and m != ()]
    edges = {m: {u for u in crate.uses(m) if u != () and u not in crate.test_only} for m in mods}
    if args.graph:
        for m in sorted(edges):
            for u in sorted(edges[m]):
                print(f"{name(m)} -> {name(u)}")
    loops = sccs(mods, edges)
    for comp in loops:
        print("loop: " + ", ".join(str(crate.files[m].relative_to(root)) for m in comp))
    up = []
    unknown = set()
    for m in sorted(edges):
        top, lm = layer_of(m, layers)
        if top is None:
            unknown.add(name(m[:1]))
            continue
        for u in sorted(edges[m]):
            utop, lu = layer_of(u, layers)
            if utop is None:
                unknown.add(name(u[:1]))
                continue
            if utop == top:
                continue
            if lu >= lm:
                up.append((m, u, top, lm, utop, lu))
    for m, u, top, lm, utop, lu in up:
        print(
            f"up: {crate.files[m].relative_to(root)} ({top}, layer {lm}) uses "
            f"{crate.files[u].relative_to(root)} ({utop}, layer {lu})"
        )
    for u in sorted(unknown):
        print(f"no layer: {u} (add it to ARCHITECTURE.md's layers)")
    print(f"files {len(mods)}, import loops between files {len(loops)}, imports up the layers {len(up)}")
    return 0 if not loops and not up and not unknown else 1


if __name__ == "__main__":
    sys.exit(main())
