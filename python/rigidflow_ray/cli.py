"""The ``rigidflow-ray`` command line.

``rigidflow-ray run PATTERN... --out DIR [options] [-- PROCESS_ARGS...]``: everything
after ``--`` goes to ``rigidflow process`` unchanged (the input and ``-o`` are the
tool's). User errors are one line on stderr, no traceback: exit 2 for bad arguments,
1 for a missing binary, no input, an unreachable cluster. Otherwise the exit code is the
run's (:func:`rigidflow_ray.report.exit_code`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Dict, List, Optional, Sequence

from rigidflow_ray import UserError, __version__

#: Process arguments the tool sets itself.
RESERVED = ("-o", "--output", "--skip-existing")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rigidflow-ray",
        description="Run `rigidflow process` over many MCAP logs on a Ray cluster, one task per log.",
    )
    p.add_argument("--version", action="version", version=f"rigidflow-ray {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser(
        "run",
        help="process every log the patterns match",
        description=(
            "Process every log the patterns match, one Ray task per log, outputs mirrored "
            "under --out; logs whose output already holds a complete run of the same input "
            "and settings are skipped. Exit 0: all finished; 3: some lost data (partial); "
            "1: some failed; 2: bad arguments. Arguments after `--` go to `rigidflow process`."
        ),
        epilog="example: rigidflow-ray run 'logs/**/*.mcap' --out results/ --cpus-per-log 2 -- --outputs all",
    )
    r.add_argument(
        "patterns",
        nargs="+",
        metavar="PATTERN",
        help="input logs: a glob ('logs/**/*.mcap', 's3://bucket/fleet/**/*.mcap'), a folder (all its .mcap files) or a file",
    )
    r.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output root (a path or s3:// URL); an input's output is its path relative to the pattern's fixed prefix, under DIR",
    )
    r.add_argument(
        "--address",
        metavar="ADDR",
        help="Ray cluster: HOST:PORT (the GCS), ray://HEAD:10001 (Ray Client), auto (the one `ray start` runs here) "
        "or local (a new Ray of the run's own, on 127.0.0.1, stopped at the end); default: $RAY_ADDRESS, "
        "else the Ray `ray start` runs on this machine, else local",
    )
    r.add_argument(
        "--cpus-per-log",
        type=float,
        default=1,
        metavar="N",
        help="CPUs each task reserves; rigidflow gets --threads N unless PROCESS_ARGS give it (default 1)",
    )
    r.add_argument(
        "--rigidflow",
        default="rigidflow",
        metavar="PATH",
        help="the rigidflow binary on the nodes: a name looked up on their PATH, or a path (default rigidflow)",
    )
    r.add_argument(
        "--max-retries",
        type=int,
        default=3,
        metavar="N",
        help="Ray retries of a task whose worker or node died (default 3); rigidflow's own errors are never retried",
    )
    r.add_argument(
        "--s3-endpoint",
        metavar="URL",
        help="S3-compatible endpoint for s3:// URLs (MinIO, moto, ...); AWS_ENDPOINT_URL works too",
    )
    r.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="NAME[=VALUE]",
        help="environment variable for the tasks (Ray runtime_env env_vars); NAME alone copies this shell's value; repeatable",
    )
    r.add_argument(
        "--runtime-env",
        metavar="JSON",
        help='extra Ray runtime_env as JSON, e.g. \'{"container": {"image": "..."}}\'',
    )
    r.add_argument(
        "--scratch",
        metavar="DIR",
        help="node scratch folder for downloads and outputs in progress (default $RIGIDFLOW_RAY_SCRATCH, else the system temp dir)",
    )
    r.add_argument("--report", metavar="PATH", help="JSON report (default OUT/rigidflow-ray-report.json)")
    r.add_argument("--report-csv", metavar="PATH", help="CSV report (default OUT/rigidflow-ray-report.csv)")
    r.add_argument("--force", action="store_true", help="process every log, whatever its output holds")
    return p


def _env(items: Sequence[str]) -> Dict[str, str]:
    env: Dict[str, str] = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not name:
            raise UserError(f"--env {item!r}: no name", 2)
        if not eq:
            if name not in os.environ:
                raise UserError(f"--env {name}: not set in this shell", 2)
            value = os.environ[name]
        env[name] = value
    return env


def _check_process_args(args: List[str]) -> None:
    for a in args:
        flag = a.split("=", 1)[0]
        if flag in RESERVED:
            raise UserError(f"{a}: rigidflow-ray sets {flag} itself; leave it out of PROCESS_ARGS", 2)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``rigidflow-ray``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    process_args: List[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, process_args = argv[:i], argv[i + 1 :]
    ns = _parser().parse_args(argv)
    try:
        from rigidflow_ray import runner

        _check_process_args(process_args)
        if ns.cpus_per_log <= 0:
            raise UserError("--cpus-per-log must be positive", 2)
        try:
            runtime_env = json.loads(ns.runtime_env) if ns.runtime_env else {}
        except ValueError as e:
            raise UserError(f"--runtime-env: not JSON: {e}", 2) from e
        opts = runner.Options(
            patterns=ns.patterns,
            out=ns.out,
            process_args=process_args,
            address=ns.address,
            cpus_per_log=ns.cpus_per_log,
            rigidflow=ns.rigidflow,
            max_retries=ns.max_retries,
            s3_endpoint=ns.s3_endpoint,
            env=_env(ns.env),
            runtime_env=runtime_env,
            scratch=ns.scratch,
            report_json=ns.report,
            report_csv=ns.report_csv,
            force=ns.force,
        )
        return runner.run(opts)
    except UserError as e:
        print(f"rigidflow-ray: error: {e}", file=sys.stderr)
        return e.code
    except KeyboardInterrupt:
        print("rigidflow-ray: interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
