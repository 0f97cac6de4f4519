"""Runs the jobs on Ray: connect, probe the binary, skip what is done, one task per log,
collect results as they come, write the report."""

from __future__ import annotations

import datetime
import logging
import os
import socket
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

from rigidflow_ray import (
    UserError,
    __version__,
    discover,
    provenance,
    report,
    storage,
    task,
)
from rigidflow_ray.progress import Progress

#: Report names under ``--out`` unless given.
REPORT_JSON = "rigidflow-ray-report.json"
REPORT_CSV = "rigidflow-ray-report.csv"


@dataclass
class Options:
    """What ``rigidflow-ray run`` was asked to do (see :mod:`rigidflow_ray.cli`)."""

    patterns: List[str]
    out: str
    process_args: List[str] = field(default_factory=list)
    address: Optional[str] = None
    cpus_per_log: float = 1
    rigidflow: str = "rigidflow"
    max_retries: int = 3
    s3_endpoint: Optional[str] = None
    env: Dict[str, str] = field(default_factory=dict)
    runtime_env: Dict[str, Any] = field(default_factory=dict)
    scratch: Optional[str] = None
    report_json: Optional[str] = None
    report_csv: Optional[str] = None
    force: bool = False
    check_threads: int = 16


class AttemptLog:
    """A Ray actor (on the driver's node) that hears each attempt of each task start, so
    the report can say which logs Ray ran again after a node or worker died."""

    def __init__(self) -> None:
        self.seen: Dict[int, List[Optional[str]]] = {}

    def started(self, index: int, node: Optional[str]) -> None:
        """An attempt of log ``index`` started on ``node``."""
        self.seen.setdefault(index, []).append(node)

    def snapshot(self) -> Dict[int, List[Optional[str]]]:
        """Every attempt heard so far."""
        return self.seen


def _reachable(address: str) -> None:
    """Fails fast with a clear error when ``HOST:PORT`` (or ``ray://HOST:PORT``) does not
    accept a TCP connection, instead of Ray's long retries."""
    hostport = address.split("://", 1)[-1].rstrip("/")
    if ":" not in hostport:
        return
    host, _, port = hostport.rpartition(":")
    if not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
    except OSError as e:
        raise UserError(f"cannot reach the Ray cluster at {address}: {e}") from e


def _running_local_ray() -> Optional[str]:
    """The address of the Ray that ``ray start`` runs on this machine (the one a plain
    ``ray.init()`` joins: Ray's ``ray_current_cluster`` file), or ``None``."""
    try:
        from ray._private import services

        return services.canonicalize_bootstrap_address(None)
    except Exception:  # noqa: BLE001 - none found, or an unknown Ray: start one
        return None


def plan_address(opts: Options) -> Tuple[str, bool]:
    """Which Ray the run uses, as Ray's own ``ray.init()`` chooses: ``--address``, else
    ``$RAY_ADDRESS``, else the Ray ``ray start`` runs on this machine, else a new Ray of
    the run's own (``local`` asks for that one directly). Returns the address for
    ``ray.init`` and whether it is the run's own Ray."""
    address = opts.address or os.environ.get("RAY_ADDRESS") or None
    if address == "local":
        return "local", True
    if address:
        return address, False
    running = _running_local_ray()
    if running:
        return running, False
    return "local", True


#: Ray's switch for a single-machine Ray: its nodes then use the loopback address.
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def _own_ray_env() -> None:
    """Makes a Ray started here serve this machine only: its processes listen on
    127.0.0.1, not on the machine's outside address, and report no usage statistics
    (unless the user set either switch)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if os.environ.setdefault(LOCAL_ONLY_ENV, "0").lower() in ("0", "false"):
        try:
            from ray._private import ray_constants

            ray_constants.ENABLE_RAY_CLUSTER = False  # read at import; Ray is imported
        except Exception:  # noqa: BLE001 - then the outside address it is
            pass


def connect(opts: Options, address: str, own: bool) -> None:
    """``ray.init`` for ``address`` (``own``: a new Ray of the run's own on this machine,
    started here and stopped at the end), with the runtime environment the tasks need
    (``--env``, ``--runtime-env``)."""
    import ray

    runtime_env = dict(opts.runtime_env)
    if opts.env:
        runtime_env["env_vars"] = {**runtime_env.get("env_vars", {}), **opts.env}
    kwargs: Dict[str, Any] = dict(
        runtime_env=runtime_env or None,
        logging_level=logging.WARNING,
        log_to_driver=False,
    )
    if own:
        _own_ray_env()
        kwargs["include_dashboard"] = False
    elif address != "auto":
        _reachable(address)
    try:
        ray.init(address=address, **kwargs)
    except Exception as e:  # noqa: BLE001 - Ray raises many kinds; all mean "not connected"
        where = "a local Ray" if own else address
        hint = "" if own or opts.address else " (found in $RAY_ADDRESS or left by `ray start`; --address local starts a new one)"
        raise UserError(f"cannot connect to {where}{hint}: {type(e).__name__}: {e}") from e


def _probe(opts: Options) -> Dict[str, Any]:
    """The binary's identity, from a task on a node where the log tasks can run (the
    driver, or a head without CPUs for tasks, may have no rigidflow)."""
    import ray

    fn = ray.remote(task.probe).options(num_cpus=opts.cpus_per_log, max_retries=opts.max_retries)
    try:
        ident = ray.get(fn.remote(opts.rigidflow), timeout=300)
    except Exception as e:  # noqa: BLE001
        raise UserError(
            f"the Ray nodes cannot run rigidflow-ray's tasks ({type(e).__name__}: {e}); "
            "install rigidflow-ray on the nodes (see docs/many-logs.md)"
        ) from e
    if "error" in ident:
        raise UserError(ident["error"])
    return ident


def _fast_checks(jobs: List[discover.Job], opts: Options, sha: str) -> Dict[int, provenance.Check]:
    """The driver's provenance checks of every job, in parallel (metadata reads only)."""

    def one(job: discover.Job) -> provenance.Check:
        try:
            return provenance.fast_check(job.input, job.output, opts.process_args, sha, opts.s3_endpoint)
        except Exception as e:  # noqa: BLE001 - the node path decides then
            return provenance.Check(False, f"check failed: {e}")

    with ThreadPoolExecutor(max_workers=opts.check_threads) as pool:
        return dict(zip((j.index for j in jobs), pool.map(one, jobs)))


def run(opts: Options) -> int:
    """Does the whole run and returns the exit code (see :mod:`rigidflow_ray.report`)."""
    import ray

    address, local_ray = plan_address(opts)
    t0 = time.monotonic()
    started_at = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    jobs = discover.plan(opts.patterns, opts.out, opts.s3_endpoint)
    json_url = opts.report_json or storage.join(opts.out, REPORT_JSON)
    csv_url = opts.report_csv or storage.join(opts.out, REPORT_CSV)
    progress = Progress(len(jobs))
    connected = False
    connect_s = 0.0
    try:
        if local_ray:
            # The tasks will run here: the binary is this machine's, and a rerun that
            # skips everything never starts Ray.
            try:
                ident = dict(task.identity(opts.rigidflow).__dict__)
            except task.BinaryMissing as e:
                raise UserError(str(e)) from e
        else:
            t = time.monotonic()
            connect(opts, address, local_ray)
            connected = True
            ident = _probe(opts)
            connect_s += time.monotonic() - t
        cleaned = storage.clean_stale_temps_under(opts.out)
        if cleaned:
            progress.say(f"removed {cleaned} temporary file(s) left by killed tasks")
        checks = {} if opts.force else _fast_checks(jobs, opts, ident["sha256"])
        rows: Dict[int, Dict[str, Any]] = {}
        for job in jobs:
            c = checks.get(job.index)
            if c is not None and c.skip:
                rows[job.index] = {
                    "index": job.index,
                    "input": job.input,
                    "output": job.output,
                    "status": "skipped",
                    "exit_code": 0,
                    "pairs": c.pairs,
                    "seconds": 0.0,
                    "attempts": 0,
                    "node": None,
                    "host": None,
                    "finished_s": round(time.monotonic() - t0, 3),
                    "error": "",
                }
        todo = [j for j in jobs if j.index not in rows]
        progress = Progress(len(jobs), already=len(rows))
        if todo and not connected:
            t = time.monotonic()
            connect(opts, address, local_ray)
            connected = True
            connect_s += time.monotonic() - t
        cpus = (
            sum(n.get("Resources", {}).get("CPU", 0) for n in ray.nodes() if n.get("Alive"))
            if connected
            else 0
        )
        ray_name = "a Ray of its own" if local_ray else f"the Ray at {address}"
        where = f" on {ray_name}, {cpus:g} CPUs, {opts.cpus_per_log:g} per log" if todo else ""
        progress.say(
            f"{len(jobs)} logs: {len(rows)} skipped (provenance matches), {len(todo)} to process"
            f"{where}; {ident['version']} at {ident['path']}"
        )
        process_s = 0.0
        if todo:
            t = time.monotonic()
            attempts = _attempt_log(progress)
            connect_s += time.monotonic() - t
            t1 = time.monotonic()
            progress.start()
            _process(todo, opts, rows, progress, t0, attempts)
            process_s = time.monotonic() - t1
    finally:
        if connected:
            ray.shutdown()
    ordered = [rows[j.index] for j in jobs]
    for job in jobs:
        rows[job.index]["rel"] = job.rel
    summary = report.totals(ordered, time.monotonic() - t0, process_s, connect_s)
    meta = {
        "tool": f"rigidflow-ray {__version__}",
        "started": started_at,
        "patterns": opts.patterns,
        "out": opts.out,
        "address": opts.address,
        "ray": "own" if local_ray else address,
        "cpus_per_log": opts.cpus_per_log,
        "process_args": opts.process_args,
        "rigidflow": ident,
    }
    report.write(ordered, summary, meta, json_url, csv_url, opts.s3_endpoint)
    progress.say(
        f"done: {summary['ok']} ok, {summary['skipped']} skipped, {summary['partial']} partial, "
        f"{summary['failed']} failed, {summary['cancelled']} cancelled; {summary['pairs']} pairs in "
        f"{summary['process_s']:.1f} s ({summary['pairs_per_s'] or 0:.1f} pairs/s), "
        f"{summary['retried']} retried; wall {summary['wall_s']:.1f} s "
        f"(Ray start/connect {summary['connect_s']:.1f} s); report {json_url}, {csv_url}"
    )
    return summary["exit_code"]


def _attempt_log(progress: Progress) -> Any:
    """Starts the :class:`AttemptLog` actor on the head and waits until it answers (its
    start-up is then part of the run's, not of the first task's); ``None`` if it cannot."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    # The attempt log lives on the head node, which outlives the workers.
    head = [
        n["NodeID"]
        for n in ray.nodes()
        if n.get("Alive") and "node:__internal_head__" in n.get("Resources", {})
    ]
    strategy: Any = NodeAffinitySchedulingStrategy(head[0], soft=True) if head else "DEFAULT"
    attempts: Any = ray.remote(AttemptLog).options(num_cpus=0, scheduling_strategy=strategy).remote()
    try:
        # Started before the tasks, so that its start-up is not part of the first task's.
        ray.get(attempts.snapshot.remote(), timeout=120)
    except Exception as e:  # noqa: BLE001 - the attempts go uncounted, the run goes on
        progress.say(f"could not start the attempt log: {type(e).__name__}: {e}")
        attempts = None
    return attempts


def _process(
    todo: List[discover.Job],
    opts: Options,
    rows: Dict[int, Dict[str, Any]],
    progress: Progress,
    t0: float,
    attempts: Any,
) -> None:
    """Submits one task per job and fills ``rows`` as results arrive; ``attempts`` is the
    :class:`AttemptLog` (or ``None``)."""
    import ray

    fn = ray.remote(task.process_one)
    task_options = dict(
        num_cpus=opts.cpus_per_log,
        max_retries=opts.max_retries,
        # rigidflow ended by a signal is retried; its own verdicts are results, not errors.
        retry_exceptions=[task.RigidflowKilled],
    )
    threads = max(1, int(opts.cpus_per_log))
    refs = {}
    for job in todo:
        spec = {
            "index": job.index,
            "input": job.input,
            "output": job.output,
            "rigidflow": opts.rigidflow,
            "process_args": opts.process_args,
            "threads": threads,
            "s3_endpoint": opts.s3_endpoint,
            "scratch": opts.scratch,
            "force": opts.force,
            "attempts": attempts,
        }
        refs[fn.options(name=f"rigidflow {job.rel}", **task_options).remote(spec)] = job
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                job = refs[ref]
                try:
                    row = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - retries exhausted, cancelled, ...
                    row = {
                        "index": job.index,
                        "input": job.input,
                        "output": job.output,
                        "status": "failed",
                        "exit_code": None,
                        "pairs": None,
                        "seconds": 0.0,
                        "node": None,
                        "host": None,
                        "error": _ray_error(e),
                    }
                row["finished_s"] = round(time.monotonic() - t0, 3)
                row["rel"] = job.rel
                rows[job.index] = row
                progress.finished(row)
                if row["status"] == "failed" and row.get("exit_code") == 2:
                    progress.say(f"rigidflow refused the process arguments: {row['error']}; stopping")
                    _cancel(pending, refs, rows, t0)
                    pending = []
                    break
    except KeyboardInterrupt:
        progress.say("interrupted: cancelling the remaining tasks")
        _cancel(pending, refs, rows, t0)
    try:
        seen = ray.get(attempts.snapshot.remote(), timeout=30) if attempts is not None else {}
    except Exception as e:  # noqa: BLE001 - attempts unknown
        progress.say(f"could not count the attempts: {type(e).__name__}: {e}")
        seen = {}
    for job in todo:
        rows[job.index]["attempts"] = len(seen.get(job.index, [])) or None


def _ray_error(e: BaseException) -> str:
    """One line for a task that Ray gave up on: the task's own exception when it raised
    one (retries exhausted), else Ray's (its node or worker died every time, cancelled)."""
    cause = getattr(e, "cause", None)
    if isinstance(cause, task.RigidflowKilled):
        return f"{cause} (every attempt)"
    text = str(cause if cause is not None else e).strip()
    first = text.splitlines()[0] if text else ""
    return f"ray: {type(cause if cause is not None else e).__name__}: {first}"


def _cancel(pending: list, refs: dict, rows: Dict[int, Dict[str, Any]], t0: float) -> None:
    """Cancels the tasks not finished (their workers are killed; rigidflow dies with
    them, leaving at most temporary files) and marks their rows ``cancelled``."""
    import ray

    for ref in pending:
        try:
            ray.cancel(ref, force=True)
        except Exception:  # noqa: BLE001
            pass
        job = refs[ref]
        rows[job.index] = {
            "index": job.index,
            "input": job.input,
            "output": job.output,
            "status": "cancelled",
            "exit_code": None,
            "pairs": None,
            "seconds": 0.0,
            "node": None,
            "host": None,
            "finished_s": round(time.monotonic() - t0, 3),
            "error": "not run: the run was stopped",
        }
