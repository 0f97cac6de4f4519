#!/usr/bin/env python3
"""The figures of docs/many-logs.md: Ray's overhead on one log, and a batch's throughput
with one and with two worker processes.

Run with the Ray venv's python (scripts/ray-pyenv.sh makes it):

    $(scripts/ray-pyenv.sh) scripts/bench_many_logs.py --rigidflow target/release/rigidflow \\
        --work /tmp/rfbench [--repeats 5]

It makes the logs with `rigidflow synth` (synth high, 640x480, 31 frames = 30 pairs; the
batch is seeds 7-12), starts a one-node Ray on the loopback address with `ray start`
(python/tests/raycluster.py, ended by PID at the end), and interleaves, in each repeat:

* overhead: `rigidflow process LOG` (all cores), `rigidflow-ray run LOG --cpus-per-log 2`
  against that Ray (joining it), and the same with no --address (the tool starts and
  stops a Ray of its own);
* batch: the 6 logs one after another with `rigidflow process` (all cores), with
  `xargs -P 2` (`--threads 1` each), and `rigidflow-ray` with `--cpus-per-log 2` (one
  worker process at a time, 2 threads) and `--cpus-per-log 1` (two, 1 thread each).

Prints one JSON line per run and the medians at the end (JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "python", "tests"))
import raycluster  # noqa: E402

SEEDS = [7, 8, 9, 10, 11, 12]


def synth(rigidflow: str, out: str, seed: int) -> None:
    if os.path.exists(out):
        return
    os.makedirs(os.path.dirname(out), exist_ok=True)
    subprocess.run(
        [rigidflow, "synth", "--preset", "high", "--seed", str(seed), "--frames", "31"]
        + ["--width", "640", "--height", "480", "-o", out],
        check=True,
        capture_output=True,
    )


def timed(cmd, env=None, shell=False) -> float:
    t = time.monotonic()
    r = subprocess.run(cmd, env=env, shell=shell, capture_output=True, text=True, timeout=1200)
    if r.returncode != 0:
        raise SystemExit(f"{cmd} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return time.monotonic() - t


def tool(args, out: str, env) -> dict:
    """`rigidflow-ray run ARGS --out OUT --force`: wall and the report's figures."""
    exe = os.path.join(os.path.dirname(sys.executable), "rigidflow-ray")
    shutil.rmtree(out, ignore_errors=True)
    wall = timed([exe, "run", *args, "--out", out, "--force"], env=env)
    with open(os.path.join(out, "rigidflow-ray-report.json")) as f:
        doc = json.load(f)
    t = doc["totals"]
    logs = doc["logs"]
    return {
        "wall_s": round(wall, 3),
        "connect_s": t["connect_s"],
        "process_s": t["process_s"],
        "pairs_per_s": t["pairs_per_s"],
        "task_s": round(sum(r["seconds"] for r in logs), 3),
        "rigidflow_s": round(sum(r["rigidflow_s"] or 0 for r in logs), 3),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rigidflow", required=True)
    ap.add_argument("--work", required=True, help="folder for the logs and outputs")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch-repeats", type=int, default=3)
    a = ap.parse_args()
    rf = os.path.abspath(a.rigidflow)
    work = os.path.abspath(a.work)
    one = os.path.join(work, "one", "h640.mcap")
    synth(rf, one, 7)
    batch = [os.path.join(work, "batch", f"h640_{s}.mcap") for s in SEEDS]
    for seed, log in zip(SEEDS, batch):
        synth(rf, log, seed)
    out = os.path.join(work, "out")
    os.makedirs(out, exist_ok=True)

    cluster = raycluster.Cluster(cpus=os.cpu_count() or 2)
    runs = []

    def record(what: str, figures: dict) -> None:
        row = {"what": what, **figures, "load1": round(os.getloadavg()[0], 2)}
        runs.append(row)
        print(json.dumps(row), flush=True)

    try:
        cluster.start(worker=False)
        joined = cluster.env()
        local = dict(joined)
        for k in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_ADDRESS"):
            local.pop(k, None)
        base = ["--rigidflow", rf]
        for _ in range(a.repeats):
            record("one: rigidflow process", {"wall_s": round(timed([rf, "process", one, "-o", f"{out}/d.mcap"]), 3)})
            record(
                "one: rigidflow-ray, joining a running Ray",
                tool([one, "--address", cluster.address, "--cpus-per-log", "2", *base], f"{out}/rj", joined),
            )
            record("one: rigidflow-ray, starting its own Ray", tool([one, "--cpus-per-log", "2", *base], f"{out}/rl", local))
        pairs = 30 * len(batch)
        for _ in range(a.batch_repeats):
            serial = " && ".join(f"{rf} process {b} -o {out}/s_{i}.mcap" for i, b in enumerate(batch))
            w = timed(serial, shell=True)
            record("batch: rigidflow process, one after another", {"wall_s": round(w, 3), "pairs_per_s": round(pairs / w, 3)})
            xargs = f"ls {work}/batch/*.mcap | xargs -P 2 -I{{}} sh -c '{rf} process {{}} -o {out}/x_$(basename {{}}) --threads 1'"
            w = timed(xargs, shell=True)
            record("batch: xargs -P 2, --threads 1", {"wall_s": round(w, 3), "pairs_per_s": round(pairs / w, 3)})
            for cpus in ("2", "1"):
                record(
                    f"batch: rigidflow-ray --cpus-per-log {cpus}",
                    tool([*batch, "--address", cluster.address, "--cpus-per-log", cpus, *base], f"{out}/b{cpus}", joined),
                )
    finally:
        cluster.stop()
    medians = {}
    for what in dict.fromkeys(r["what"] for r in runs):
        rows = [r for r in runs if r["what"] == what]
        medians[what] = {
            k: round(statistics.median(r[k] for r in rows), 3) for k in rows[0] if k != "what"
        }
    print(json.dumps({"medians": medians, "repeats": a.repeats, "batch_repeats": a.batch_repeats}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
