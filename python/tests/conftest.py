"""Fixtures: the rigidflow binary ($RIGIDFLOW_BIN), synth logs, a real two-node Ray
cluster on this machine, a moto S3 server, and a runner for the ``rigidflow-ray`` CLI."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Dict, List, Optional

import pytest

sys.path.insert(0, os.path.dirname(__file__))
import raycluster  # noqa: E402


@pytest.fixture(scope="session")
def rigidflow() -> str:
    """The binary under test: $RIGIDFLOW_BIN (set by tests/ray.rs), else `rigidflow` on PATH."""
    path = os.environ.get("RIGIDFLOW_BIN") or shutil.which("rigidflow")
    if not path or not os.access(path, os.X_OK):
        pytest.fail("set RIGIDFLOW_BIN to the rigidflow binary")
    return os.path.abspath(path)


def synth(rigidflow: str, out: str, seed: int, frames: int = 5, size=(160, 120)) -> str:
    """`rigidflow synth --preset low` into ``out``; returns ``out``."""
    os.makedirs(os.path.dirname(out), exist_ok=True)
    subprocess.run(
        [
            rigidflow,
            "synth",
            "--preset",
            "low",
            "--seed",
            str(seed),
            "--frames",
            str(frames),
            "--width",
            str(size[0]),
            "--height",
            str(size[1]),
            "-o",
            out,
        ],
        check=True,
        capture_output=True,
    )
    return out


def direct(rigidflow: str, log: str, out: str, args: List[str] = ()) -> int:
    """`rigidflow process LOG -o OUT ARGS` run directly; its exit code."""
    os.makedirs(os.path.dirname(out), exist_ok=True)
    return subprocess.run([rigidflow, "process", log, "-o", out, *args], capture_output=True).returncode


#: The six small logs' places relative to the input root.
SMALL = ["a/s1.mcap", "a/s2.mcap", "b/s3.mcap", "b/c/s4.mcap", "s5.mcap", "s6.mcap"]


@pytest.fixture(scope="session")
def small_logs(rigidflow, tmp_path_factory) -> str:
    """Six 5-frame 160×120 synth logs in nested folders; the folder."""
    root = str(tmp_path_factory.mktemp("small") / "logs")
    for seed, rel in enumerate(SMALL, 1):
        synth(rigidflow, os.path.join(root, rel), seed)
    return root


@pytest.fixture(scope="session")
def cluster():
    """The two-node Ray cluster, ended (every process, by PID) when the session ends."""
    c = raycluster.Cluster()
    try:
        c.start()
        yield c
    finally:
        c.stop()


@dataclass
class Result:
    code: int
    stderr: str
    seconds: float


def rigidflow_ray_exe() -> str:
    """The installed ``rigidflow-ray`` console script, beside this venv's python."""
    return os.path.join(os.path.dirname(sys.executable), "rigidflow-ray")


def run_cli(args: List[str], env: Optional[Dict[str, str]] = None, timeout: float = 240) -> Result:
    """Runs the installed ``rigidflow-ray`` console script."""
    t = time.monotonic()
    r = subprocess.run([rigidflow_ray_exe(), *args], env=env, capture_output=True, text=True, timeout=timeout)
    return Result(r.returncode, r.stderr, time.monotonic() - t)


def cli_against(cluster, rigidflow: str):
    """``go(args...)``: ``rigidflow-ray run`` against ``cluster``, with ``--rigidflow``."""

    def go(*args: str, env: Optional[Dict[str, str]] = None, process_args: List[str] = ()) -> Result:
        full = ["run", *args, "--address", cluster.address, "--rigidflow", rigidflow]
        if process_args:
            full += ["--", *process_args]
        e = cluster.env()
        if env:
            e.update(env)
        return run_cli(full, e)

    return go


@pytest.fixture
def cli(cluster, rigidflow):
    """``cli(args...)``: ``rigidflow-ray`` against the cluster, with ``--rigidflow``."""
    return cli_against(cluster, rigidflow)


@pytest.fixture(scope="session")
def s3(tmp_path_factory):
    """A moto S3 server on a free loopback port: (endpoint, env with its credentials)."""
    import logging

    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.WARNING)
    port = raycluster.free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port)
    server.start()
    env = {
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
    }
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield f"http://127.0.0.1:{port}", env
    finally:
        server.stop()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
