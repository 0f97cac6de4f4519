"""Checks shared by the tests: reading reports and provenance, listing outputs."""

from __future__ import annotations

import csv
import json
import os
from typing import Dict, List

from rigidflow_ray import provenance


def report(out: str) -> dict:
    """The JSON report under ``out``, after checking the CSV has the same rows."""
    with open(os.path.join(out, "rigidflow-ray-report.json")) as f:
        doc = json.load(f)
    with open(os.path.join(out, "rigidflow-ray-report.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(doc["logs"]) + 1, rows
    assert rows[-1]["status"] == "total"
    for r, j in zip(rows, doc["logs"]):
        assert r["input"] == j["input"] and r["status"] == j["status"], (r, j)
    return doc


def by_name(doc: dict) -> Dict[str, dict]:
    """Report rows by the input's file name."""
    return {os.path.basename(r["input"]): r for r in doc["logs"]}


def files_under(root: str) -> List[str]:
    """Every file under ``root``, relative, sorted."""
    out = []
    for folder, _, files in os.walk(root):
        for name in files:
            out.append(os.path.relpath(os.path.join(folder, name), root))
    return sorted(out)


def temp_files(root: str) -> List[str]:
    """Files under ``root`` that are temporary (written by an attempt not finished)."""
    return [f for f in files_under(root) if ".tmp-" in f or f.endswith(".partial")]


def status(path: str) -> str:
    """The provenance status of an output."""
    rec = provenance.read_record(path)
    return rec.get("status") if rec else "no record"
