"""The final report: one row per log, totals, JSON and CSV, and the exit code.

A row: ``input``, ``output``, ``status`` (``ok``, ``skipped``, ``partial``, ``failed``,
``cancelled``), ``exit_code`` (rigidflow's; 0 for a skip), ``pairs``, ``seconds`` (the
task's time on its node, last attempt), ``rigidflow_s`` (the part of it that
``rigidflow process`` ran), ``attempts`` (Ray attempts that started; more
than 1 after a node or worker died), ``node``/``host`` (where the last attempt ran),
``finished_s`` (seconds from the start of the run to the driver seeing the result),
``error`` (stderr's last line for exit 1/3, or what went wrong).

The exit code: 1 when a log failed (or was cancelled), else 3 when one lost data
(``partial``), else 0; 2 when rigidflow refused the process arguments.
"""

from __future__ import annotations

import csv
import io
import json
from typing import Any, Dict, List, Optional

from rigidflow_ray import storage

COLUMNS = [
    "input",
    "output",
    "status",
    "exit_code",
    "pairs",
    "seconds",
    "rigidflow_s",
    "attempts",
    "node",
    "host",
    "finished_s",
    "error",
]


def exit_code(rows: List[Dict[str, Any]]) -> int:
    """The run's exit code from its rows (see the module doc)."""
    statuses = [r["status"] for r in rows]
    if any(r["status"] == "failed" and r.get("exit_code") == 2 for r in rows):
        return 2
    if any(s in ("failed", "cancelled") for s in statuses):
        return 1
    if "partial" in statuses:
        return 3
    return 0


def totals(
    rows: List[Dict[str, Any]], wall_s: float, process_s: float, connect_s: float = 0.0
) -> Dict[str, Any]:
    """Counts per status, pairs processed (ok and partial) and skipped, and rates.

    ``wall_s`` is the whole run (connecting, checking, processing); ``connect_s`` the part
    spent starting or joining Ray (``ray.init``, and the probe task on a cluster); the
    rates use ``process_s``, the time from the first task's submission to the last result."""
    count = {s: 0 for s in ("ok", "skipped", "partial", "failed", "cancelled")}
    for r in rows:
        count[r["status"]] = count.get(r["status"], 0) + 1
    processed = [r for r in rows if r["status"] in ("ok", "partial")]
    pairs = sum(r.get("pairs") or 0 for r in processed)
    skipped_pairs = sum(r.get("pairs") or 0 for r in rows if r["status"] == "skipped")
    rate = lambda n: round(n / process_s, 3) if process_s > 0 else None
    return {
        "logs": len(rows),
        **count,
        "pairs": pairs,
        "pairs_skipped": skipped_pairs,
        "retried": sum(1 for r in rows if (r.get("attempts") or 0) > 1),
        "wall_s": round(wall_s, 3),
        "connect_s": round(connect_s, 3),
        "process_s": round(process_s, 3),
        "logs_per_s": rate(len(processed)),
        "pairs_per_s": rate(pairs),
        "exit_code": exit_code(rows),
    }


def to_json(rows: List[Dict[str, Any]], summary: Dict[str, Any], meta: Dict[str, Any]) -> bytes:
    """The JSON report: ``{"meta": ..., "totals": ..., "logs": [rows]}``."""
    doc = {
        "meta": meta,
        "totals": summary,
        "logs": [{k: r.get(k) for k in COLUMNS} for r in rows],
    }
    return (json.dumps(doc, indent=1) + "\n").encode()


def to_csv(rows: List[Dict[str, Any]], summary: Dict[str, Any]) -> bytes:
    """The CSV report: a header, one row per log, and a last row with ``status=total``
    (``pairs``, ``seconds`` = the run's wall time, ``exit_code`` = the run's)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r.get(k) is None else r.get(k) for k in COLUMNS})
    w.writerow(
        {
            "input": f"{summary['logs']} logs",
            "status": "total",
            "exit_code": summary["exit_code"],
            "pairs": summary["pairs"],
            "seconds": summary["wall_s"],
            "attempts": "",
            "error": " ".join(
                f"{k}={summary[k]}" for k in ("ok", "skipped", "partial", "failed", "cancelled")
            ),
        }
    )
    return buf.getvalue().encode()


def write(
    rows: List[Dict[str, Any]],
    summary: Dict[str, Any],
    meta: Dict[str, Any],
    json_url: str,
    csv_url: str,
    s3_endpoint: Optional[str] = None,
) -> None:
    """Writes both reports (local paths or URLs), each atomically."""
    storage.write_bytes(json_url, to_json(rows, summary, meta), s3_endpoint)
    storage.write_bytes(csv_url, to_csv(rows, summary), s3_endpoint)
