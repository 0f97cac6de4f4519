"""Finding the input logs and naming their outputs.

A pattern is a path or URL with glob characters (``*``, ``?``, ``[...]``, ``**`` for any
depth): ``logs/**/*.mcap``, ``s3://bucket/fleet/2024-*/**/*.mcap``. A folder stands for
``FOLDER/**/*.mcap``; a file for itself. Each input's output is its path relative to the
pattern's fixed prefix (the folders before the first glob character), under ``--out``:
``logs/a/x.mcap`` → ``results/a/x.mcap``. Two inputs that would share an output are
refused, as is an output that would overwrite its own input.
"""

from __future__ import annotations

import posixpath
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

from rigidflow_ray import UserError, storage

GLOB_CHARS = "*?["


@dataclass(frozen=True)
class Job:
    """One input log and where its output goes."""

    index: int
    input: str
    output: str
    rel: str


def fixed_prefix(path: str) -> str:
    """The folders of ``path`` before its first component with a glob character, with a
    trailing ``/`` (``logs/**/*.mcap`` → ``logs/``); for a plain file, its folder."""
    parts = path.split("/")
    for i, part in enumerate(parts):
        if any(c in part for c in GLOB_CHARS):
            return "/".join(parts[:i]) + "/"
    return "/".join(parts[:-1]) + "/"


def expand(pattern: str, s3_endpoint: Optional[str] = None) -> List[tuple]:
    """``(url, relative name)`` of every file ``pattern`` matches, sorted."""
    fs, path = storage.filesystem(pattern, s3_endpoint)
    if not any(c in path for c in GLOB_CHARS):
        try:
            is_dir = fs.isdir(path)
        except Exception as e:  # noqa: BLE001 - reported as the user's error
            raise UserError(f"{pattern}: {e}") from e
        if is_dir:
            path = path.rstrip("/") + "/**/*.mcap"
    prefix = fixed_prefix(path)
    try:
        found = fs.glob(path)
    except Exception as e:  # noqa: BLE001 - reported as the user's error
        raise UserError(f"{pattern}: cannot list: {e}") from e
    out = []
    for p in sorted(found):
        try:
            if fs.isdir(p):
                continue
        except FileNotFoundError:
            continue
        if storage.TMP_RE.search(p):
            continue
        rel = p[len(prefix) :] if p.startswith(prefix) else posixpath.basename(p)
        out.append((storage.unstrip(pattern, p), rel))
    return out


def _canonical(url: str) -> str:
    return url if storage.is_remote(url) else storage.local_path(url)


def _under(url: str, root: str) -> bool:
    root = _canonical(root).rstrip("/") + "/"
    return _canonical(url).startswith(root)


def plan(patterns: Sequence[str], out_root: str, s3_endpoint: Optional[str] = None) -> List[Job]:
    """The jobs for ``patterns`` with outputs under ``out_root``.

    Files under ``out_root`` itself are not inputs (a rerun must not process its own
    outputs). Raises :class:`UserError` when nothing matches (exit 1), or when two inputs
    map to one output or an output would be its input (exit 2).
    """
    seen: Dict[str, str] = {}
    by_output: Dict[str, str] = {}
    jobs: List[Job] = []
    for pattern in patterns:
        for url, rel in expand(pattern, s3_endpoint):
            key = _canonical(url)
            if key in seen or _under(url, out_root):
                continue
            out = storage.join(out_root, rel)
            okey = _canonical(out)
            if okey == key:
                raise UserError(f"{url}: its output would be the input itself; choose another --out", 2)
            if okey in by_output:
                raise UserError(
                    f"{by_output[okey]} and {url} would both be written to {out}; "
                    "give them separate runs or patterns with a common folder",
                    2,
                )
            seen[key] = out
            by_output[okey] = url
            jobs.append(Job(len(jobs), url, out, rel))
    if not jobs:
        raise UserError(f"no input matched {' '.join(patterns)}")
    return jobs
