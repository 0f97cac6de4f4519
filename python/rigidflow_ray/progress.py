"""Progress on stderr, one line as each log finishes: logs done / total, the log's
outcome, pairs/s over the cluster and the ETA."""

from __future__ import annotations

import sys
import time
from typing import Any, Dict, Optional, TextIO


def _duration(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


class Progress:
    """Counts finished logs and prints a line for each."""

    def __init__(self, total: int, already: int = 0, stream: Optional[TextIO] = None) -> None:
        """``total`` logs, of which ``already`` were settled before any task (skipped)."""
        self.total = total
        self.done = already
        self.to_run = total - already
        self.ran = 0
        self.pairs = 0
        self.stream = stream or sys.stderr
        self.started = time.monotonic()

    def start(self) -> None:
        """Marks the start of processing (the rates count from here)."""
        self.started = time.monotonic()

    def say(self, text: str) -> None:
        """Prints one line."""
        print(f"rigidflow-ray: {text}", file=self.stream, flush=True)

    def finished(self, row: Dict[str, Any]) -> None:
        """Reports the row of a log that finished."""
        self.done += 1
        self.ran += 1
        if row["status"] in ("ok", "partial"):
            self.pairs += row.get("pairs") or 0
        elapsed = max(time.monotonic() - self.started, 1e-9)
        rate = self.ran / elapsed
        left = self.to_run - self.ran
        eta = _duration(left / rate) if rate > 0 else "?"
        width = len(str(self.total))
        pairs = "" if row.get("pairs") is None else f" {row['pairs']} pairs"
        what = f"{row['status']:<8} {row.get('rel') or row['input']}{pairs} in {row['seconds']:.1f} s"
        if row.get("error"):
            what += f" ({row['error']})"
        self.say(
            f"[{self.done:>{width}}/{self.total}] {what} | "
            f"{rate:.2f} logs/s, {self.pairs / elapsed:.1f} pairs/s, ETA {eta}"
        )
