"""The Ray task: one input log, processed by the ``rigidflow`` binary on the node.

:func:`process_one` is a plain function (the runner wraps it with ``ray.remote``): it
downloads a remote input into the node's scratch space (a local or shared input is read
where it is), runs ``rigidflow process`` into scratch, and publishes the output
atomically (:func:`rigidflow_ray.storage.publish`), then its sidecar. An existing complete
output the driver could not vouch for is handed to ``rigidflow process --skip-existing``
(a symlink to a local one, a download of a remote one), which keeps it when it is a run
of this input with these settings.

rigidflow's own outcomes are results, never exceptions, so Ray does not retry them:
exit 0 ``ok``, exit 3 ``partial`` (the output holds every pair read, its record says
``incomplete: ...``, and it is published so), exit 1/2 ``failed`` with stderr's last
line. Only the death of the worker or its node (Ray's system failures), or of rigidflow
by a signal (:class:`RigidflowKilled`, the one exception Ray retries), makes Ray run the
task again (``max_retries``); rigidflow is started with ``PR_SET_PDEATHSIG`` so that it
dies with its worker.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Any, Dict, List, Optional

from rigidflow_ray import provenance, storage

#: What ``rigidflow process --skip-existing`` prints when it keeps the output.
KEPT_MARK = "skipped (--skip-existing)"
PAIRS_RE = re.compile(r"^wrote .*: (\d+) pairs\s*$", re.MULTILINE)


@dataclass(frozen=True)
class Identity:
    """The ``rigidflow`` binary a node runs."""

    path: str
    sha256: str
    version: str
    host: str


class BinaryMissing(Exception):
    """``rigidflow`` is not on the node (or not executable)."""


_IDENTITY_CACHE: Dict[tuple, Identity] = {}


def identity(binary: str) -> Identity:
    """The resolved path, SHA-256 and ``--version`` of ``binary`` (a name on ``PATH`` or a
    path) on this node, cached per process while the file is unchanged."""
    found = shutil.which(binary) if os.sep not in binary else binary
    if not found or not os.path.isfile(found) or not os.access(found, os.X_OK):
        where = "on PATH" if os.sep not in binary else "there"
        raise BinaryMissing(
            f"rigidflow binary {binary!r} not found {where} on node {socket.gethostname()} "
            "(install it in the node image, or pass --rigidflow PATH)"
        )
    real = os.path.realpath(found)
    st = os.stat(real)
    key = (real, st.st_size, st.st_mtime_ns)
    if key not in _IDENTITY_CACHE:
        h = hashlib.sha256()
        with open(real, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        try:
            out = subprocess.run([real, "--version"], capture_output=True, text=True, timeout=60)
            version = out.stdout.strip() or out.stderr.strip()
        except (OSError, subprocess.TimeoutExpired) as e:
            raise BinaryMissing(f"{real} does not run on node {socket.gethostname()}: {e}") from e
        _IDENTITY_CACHE[key] = Identity(real, h.hexdigest(), version, socket.gethostname())
    return _IDENTITY_CACHE[key]


def probe(binary: str) -> Dict[str, Any]:
    """The node's :class:`Identity` as a dict, or ``{"error": ...}`` (the runner's first task)."""
    try:
        return dict(identity(binary).__dict__)
    except BinaryMissing as e:
        return {"error": str(e)}


def _die_with_parent_fn():
    """A ``preexec_fn`` that makes the child get SIGKILL when the worker dies (Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1

    def fn() -> None:
        prctl(pr_set_pdeathsig, signal.SIGKILL)

    return fn


class NodeLost(Exception):
    """The process that started this worker (the raylet) is gone."""


class RigidflowKilled(Exception):
    """``rigidflow`` was ended by a signal (the OOM killer, an operator, a dying node):
    not a verdict on the log, so the runner lets Ray retry the task (``retry_exceptions``),
    within ``--max-retries``."""


def _check_parent(parent: Optional[int]) -> None:
    """Ends this worker when its parent, the node's raylet, has died (see :func:`_run_watched`)."""
    if parent is not None and os.getppid() != parent:
        raise NodeLost()


def _run_watched(cmd: List[str], cwd: str, parent: Optional[int]) -> subprocess.CompletedProcess:
    """Runs ``cmd`` (rigidflow) to the end, unless this worker's parent, the raylet, dies
    meanwhile: then rigidflow is killed and :class:`NodeLost` raised, so that a node Ray
    has given up on does no more work (Ray runs the task again elsewhere)."""
    import tempfile

    with tempfile.TemporaryFile(dir=cwd) as out, tempfile.TemporaryFile(dir=cwd) as err:
        proc = subprocess.Popen(
            cmd,
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=err,
            preexec_fn=_die_with_parent_fn(),
        )
        try:
            while True:
                try:
                    rc = proc.wait(timeout=0.2)
                    break
                except subprocess.TimeoutExpired:
                    _check_parent(parent)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        out.seek(0)
        err.seek(0)
        decode = lambda b: b.decode("utf-8", errors="replace")  # noqa: E731
        return subprocess.CompletedProcess(cmd, rc, decode(out.read()), decode(err.read()))


def _node_id() -> Optional[str]:
    try:
        import ray

        # Not under Ray (a direct call): asking would start a Ray.
        if not ray.is_initialized():
            return None
        return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - not under Ray
        return None


def _error_line(stderr: str) -> str:
    """The line of rigidflow's stderr that says what went wrong: its last ``rigidflow:``
    or ``error:`` line (argument errors end with usage hints), else the last line."""
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    for line in reversed(lines):
        if line.startswith(("rigidflow: error", "rigidflow: data loss", "error:")):
            return line
    return lines[-1] if lines else ""


def process_one(spec: Dict[str, Any]) -> Dict[str, Any]:
    """Processes one log; returns its report row (see :mod:`rigidflow_ray.report`).

    ``spec``: ``index``, ``input``, ``output`` (URLs), ``rigidflow`` (binary),
    ``process_args`` (list), ``threads`` (rigidflow ``--threads`` unless the arguments give
    it), ``s3_endpoint``, ``scratch`` (root or ``None``), ``force`` (ignore an existing
    output), ``attempts`` (an actor handle recording attempts, or ``None``).
    """
    started = time.monotonic()
    node = _node_id()
    host = socket.gethostname()
    row: Dict[str, Any] = {
        "index": spec["index"],
        "input": spec["input"],
        "output": spec["output"],
        "status": "failed",
        "exit_code": 1,
        "pairs": None,
        "seconds": 0.0,
        "node": node,
        "host": host,
        "error": "",
    }
    if spec.get("attempts") is not None:
        try:
            import ray

            ray.get(spec["attempts"].started.remote(spec["index"], node), timeout=10)
        except Exception:  # noqa: BLE001 - counting attempts is best effort
            pass
    # Under Ray, the worker's parent is the node's raylet: if it dies the node is lost.
    spec = {**spec, "_parent": os.getppid() if node is not None else None}
    root = storage.scratch_root(spec.get("scratch"))
    storage.clean_dead_scratch(root)
    work = storage.make_scratch(root)
    try:
        _run(spec, work, row)
    except NodeLost:
        # Leave as a dead worker does: Ray counts it as a system failure and retries.
        shutil.rmtree(work, ignore_errors=True)
        os._exit(1)
    except RigidflowKilled:
        raise
    except BinaryMissing as e:
        row.update(status="failed", exit_code=1, error=str(e))
    except Exception as e:  # noqa: BLE001 - storage errors etc. become the log's error
        row.update(status="failed", exit_code=1, error=f"rigidflow-ray: {type(e).__name__}: {e}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
        row["seconds"] = round(time.monotonic() - started, 3)
    return row


def _run(spec: Dict[str, Any], work: str, row: Dict[str, Any]) -> None:
    endpoint = spec.get("s3_endpoint")
    ident = identity(spec["rigidflow"])
    in_url, out_url = spec["input"], spec["output"]
    args: List[str] = list(spec.get("process_args") or [])

    # The input: its fingerprint before it is read, then a local path to it.
    in_info = storage.info(in_url, endpoint)
    if in_info is None:
        row.update(error=f"{in_url}: no such input")
        return
    name = os.path.basename(in_url.rstrip("/"))
    if storage.is_remote(in_url):
        os.makedirs(os.path.join(work, "in"))
        local_in = os.path.join(work, "in", name)
        fs, path = storage.filesystem(in_url, endpoint)
        fs.get_file(path, local_in)
    else:
        local_in = storage.local_path(in_url)

    # An existing complete output goes to rigidflow's own --skip-existing check.
    os.makedirs(os.path.join(work, "out"))
    local_out = os.path.join(work, "out", os.path.basename(out_url))
    check_existing = False
    if not storage.is_remote(out_url):
        storage.remove_stale_temps(storage.local_path(out_url))
    if not spec.get("force") and storage.info(out_url, endpoint) is not None:
        if provenance.is_complete(provenance.read_record(out_url, endpoint)):
            if storage.is_remote(out_url):
                fs, path = storage.filesystem(out_url, endpoint)
                fs.get_file(path, local_out)
            else:
                os.symlink(storage.local_path(out_url), local_out)
            check_existing = True

    cmd = [ident.path, "process", local_in, "-o", local_out, *args]
    if not any(a == "--threads" or a.startswith("--threads=") for a in args):
        cmd += ["--threads", str(spec.get("threads") or 1)]
    if check_existing:
        cmd.append("--skip-existing")
    t = time.monotonic()
    proc = _run_watched(cmd, work, spec.get("_parent"))
    row["rigidflow_s"] = round(time.monotonic() - t, 3)
    rc = proc.returncode
    row["exit_code"] = rc
    m = PAIRS_RE.search(proc.stdout)
    pairs = int(m.group(1)) if m else None
    is_file = os.path.isfile(local_out) and not os.path.islink(local_out)

    _check_parent(spec.get("_parent"))
    if rc == 0 and check_existing and KEPT_MARK in proc.stderr:
        record = provenance.read_record(local_out)
        row.update(status="skipped", pairs=provenance.count_pairs(local_out), error="")
        _write_sidecar(spec, ident, in_info, record, row["pairs"], local_out, endpoint)
        return
    if rc == 0 and is_file:
        record = provenance.read_record(local_out)
        pairs = pairs if pairs is not None else provenance.count_pairs(local_out)
        storage.remove(provenance.sidecar_url(out_url), endpoint)
        size = os.path.getsize(local_out)
        storage.publish(local_out, out_url, endpoint)
        row.update(status="ok", pairs=pairs, error="")
        _write_sidecar(spec, ident, in_info, record, pairs, None, endpoint, size)
        return
    if rc == 3 and is_file:
        storage.remove(provenance.sidecar_url(out_url), endpoint)
        storage.publish(local_out, out_url, endpoint)
        row.update(status="partial", pairs=pairs, error=_error_line(proc.stderr))
        return
    if rc < 0:
        raise RigidflowKilled(f"{in_url}: rigidflow killed by signal {-rc}")
    error = _error_line(proc.stderr) or f"rigidflow exited {rc}"
    row.update(status="partial" if rc == 3 else "failed", pairs=pairs, error=error)


def _write_sidecar(
    spec: Dict[str, Any],
    ident: Identity,
    in_info: Dict[str, Any],
    record: Optional[Dict[str, str]],
    pairs: Optional[int],
    local_out: Optional[str],
    endpoint: Optional[str],
    size: Optional[int] = None,
) -> None:
    """Writes the sidecar of a complete output, when its record names this input's size."""
    if not provenance.is_complete(record) or record.get("input_bytes") != str(in_info.get("size")):
        return
    if size is None:
        size = os.path.getsize(local_out) if local_out else None
    side = provenance.Sidecar(
        input=spec["input"],
        input_bytes=in_info.get("size"),
        input_fingerprint=storage.fingerprint(in_info),
        input_sha256=record.get("input_sha256", ""),
        rigidflow_sha256=ident.sha256,
        rigidflow_version=ident.version,
        process_args=list(spec.get("process_args") or []),
        output_bytes=size,
        pairs=pairs,
        provenance=record,
    )
    storage.write_bytes(provenance.sidecar_url(spec["output"]), side.to_json(), endpoint)
