"""A real Ray cluster on this machine for the tests: a head and one worker node, each
started with ``ray start`` and one CPU (``cpus``), on free ports of a loopback address, in a private
temp dir. Token authentication is on, with a token made for the cluster.

``ray start`` leaves its processes running detached, and some of them rename themselves
(``ray::DashboardAgent``), so they are found again as descendants: the test process makes
itself their child subreaper (``PR_SET_CHILD_SUBREAPER``), so every process started under
it stays its descendant, orphaned or not. ``stop`` ends those of them that are Ray's, by
PID, and reaps them; never ``ray stop``, which would end every Ray on the machine.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from typing import Dict, List, Optional

#: The nodes' address: on the loopback range, but not 127.0.0.1, which Ray replaces
#: with the machine's outside address.
NODE_IP = "127.0.0.2"


def free_port() -> int:
    """A TCP port nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ports(n: int) -> List[int]:
    socks = []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def pids_matching(*needles: str) -> List[int]:
    """PIDs of processes whose command line contains one of ``needles``."""
    me = os.getpid()
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == me:
            continue
        cmd = _cmdline(int(entry))
        if cmd and any(n in cmd for n in needles):
            out.append(int(entry))
    return out


def kill_pids(pids: List[int], grace: float = 3.0) -> None:
    """SIGTERM, then SIGKILL whatever is left after ``grace`` seconds."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    deadline = time.monotonic() + grace
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        reap()
        time.sleep(0.1)
    for pid in pids:
        if _alive(pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except (OSError, IndexError):
        return False


def become_subreaper() -> None:
    """Makes this process the reaper of its orphaned descendants (Linux)."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    pr_set_child_subreaper = 36
    if libc.prctl(pr_set_child_subreaper, 1, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_CHILD_SUBREAPER)")


def descendants(root: int, zombies: bool = False) -> List[int]:
    """PIDs of every live (or, with ``zombies``, also unreaped) descendant of ``root``."""
    children: Dict[int, List[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(") ", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [root]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out if zombies else [p for p in out if _alive(p)]


def reap() -> None:
    """Collects the exit status of every finished child (orphans adopted included)."""
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def _is_ray(pid: int) -> bool:
    cmd = _cmdline(pid)
    return "ray" in cmd.split(" ", 1)[0] or "/ray/" in cmd or cmd.startswith("ray::") or " -m ray." in cmd


class Cluster:
    """The head and the worker node (see the module doc)."""

    def __init__(self, root: Optional[str] = None, cpus: int = 1) -> None:
        # Short: Ray's unix socket paths live under it (at most 107 bytes).
        # TMP/ray, so that with RAY_TMPDIR=TMP a plain ray.init() finds this cluster
        # (its ray_current_cluster file) as it finds one `ray start` runs in /tmp/ray.
        self.tmpdir = tempfile.mkdtemp(prefix="rfray-", dir=root or "/tmp")
        self.temp = os.path.join(self.tmpdir, "ray")
        os.makedirs(self.temp)
        self.token = secrets.token_hex(32)
        self.gcs_port = free_port()
        self.address = f"{NODE_IP}:{self.gcs_port}"
        self.scratch = {
            "head": os.path.join(self.temp, "scratch-head"),
            "worker": os.path.join(self.temp, "scratch-worker"),
        }
        self.manager_port: Dict[str, int] = {}
        self.log = os.path.join(self.temp, "ray-start.log")
        self.bin = os.path.dirname(sys.executable)
        self.cpus = cpus

    def env(self, node: Optional[str] = None) -> Dict[str, str]:
        """The environment for ``ray start``, the driver and ``ray`` commands."""
        env = dict(os.environ)
        env.update(
            RAY_AUTH_MODE="token",
            RAY_AUTH_TOKEN=self.token,
            RAY_USAGE_STATS_ENABLED="0",
            RAY_ADDRESS="",
            PATH=self.bin + os.pathsep + env.get("PATH", ""),
        )
        env.pop("RAY_AUTH_TOKEN_PATH", None)
        if node:
            # The nodes get object-store credentials only as the tool passes them.
            for k in [k for k in env if k.startswith("AWS_")]:
                del env[k]
            env["RIGIDFLOW_RAY_SCRATCH"] = self.scratch[node]
        return env

    def _start(self, node: str, extra: List[str]) -> None:
        os.makedirs(self.scratch[node], exist_ok=True)
        manager, objects, agent, agent_grpc, metrics, renv, wmin = _ports(7)
        self.manager_port[node] = manager
        cmd = [
            os.path.join(self.bin, "ray"),
            "start",
            "--num-cpus",
            str(self.cpus),
            "--node-ip-address",
            NODE_IP,
            "--temp-dir",
            self.temp,
            "--node-manager-port",
            str(manager),
            "--object-manager-port",
            str(objects),
            "--dashboard-agent-listen-port",
            str(agent),
            "--dashboard-agent-grpc-port",
            str(agent_grpc),
            "--metrics-export-port",
            str(metrics),
            "--runtime-env-agent-port",
            str(renv),
            "--min-worker-port",
            "0",
            "--max-worker-port",
            "0",
            "--object-store-memory",
            str(80 * 1024 * 1024),
            "--disable-usage-stats",
            *extra,
        ]
        with open(self.log, "ab") as log:
            r = subprocess.run(cmd, env=self.env(node), stdout=log, stderr=subprocess.STDOUT, timeout=120)
        if r.returncode != 0:
            with open(self.log, errors="replace") as f:
                raise RuntimeError(f"ray start ({node}) failed:\n{f.read()[-4000:]}")

    def start(self, worker: bool = True) -> "Cluster":
        """Starts the head, then (``worker``) the worker node, and waits until they are alive."""
        become_subreaper()
        self._start(
            "head",
            [
                "--head",
                "--port",
                str(self.gcs_port),
                "--include-dashboard",
                "false",
                "--dashboard-port",
                str(free_port()),
            ],
        )
        if worker:
            self.start_worker()
        else:
            self.wait_nodes(1)
        return self

    def start_worker(self) -> None:
        """(Re)starts the worker node."""
        self._start("worker", ["--address", self.address])
        self.wait_nodes(2)

    def alive_nodes(self) -> List[dict]:
        """``ray.nodes()`` entries that are alive, asked in a fresh driver process."""
        code = (
            "import json, ray; ray.init(address=%r, logging_level='ERROR');"
            "print('NODES', json.dumps([{'id': n['NodeID'], 'port': n['NodeManagerPort']} "
            "for n in ray.nodes() if n['Alive']]))" % self.address
        )
        r = subprocess.run(
            [sys.executable, "-c", code], env=self.env(), capture_output=True, text=True, timeout=60
        )
        if r.returncode != 0:
            raise RuntimeError(r.stderr[-2000:])
        import json

        # Ray's own messages share the driver's stdout (a node with lagging heartbeats
        # is reported there, after the list): the list is the line marked NODES.
        lines = [l for l in r.stdout.splitlines() if l.startswith("NODES ")]
        if not lines:
            raise RuntimeError("no node list in the driver's output:\n" + r.stdout[-2000:])
        return json.loads(lines[-1][len("NODES ") :])

    def wait_nodes(self, n: int, timeout: float = 60) -> None:
        """Waits until ``n`` nodes are alive."""
        deadline = time.monotonic() + timeout
        while len(self.alive_nodes()) < n:
            if time.monotonic() > deadline:
                raise RuntimeError(f"fewer than {n} Ray nodes alive after {timeout} s")
            time.sleep(0.5)

    def node_id(self, node: str) -> str:
        """Ray's ID of ``node`` (``head`` or ``worker``), found by its node manager port."""
        for n in self.alive_nodes():
            if n["port"] == self.manager_port[node]:
                return n["id"]
        raise RuntimeError(f"node {node} is not alive")

    def raylet_pid(self, node: str) -> int:
        """The PID of ``node``'s raylet (found by its node manager port)."""
        want = f"--node_manager_port={self.manager_port[node]}"
        pids = [
            p
            for p in pids_matching(want)
            if "/raylet " in _cmdline(p) or _cmdline(p).split(" ")[0].endswith("/raylet")
        ]
        if len(pids) != 1:
            raise RuntimeError(f"expected one raylet with {want}, found {pids}")
        return pids[0]

    def processes(self) -> List[int]:
        """Every live Ray process started under this test process."""
        return [p for p in descendants(os.getpid()) if _is_ray(p)]

    def stop(self) -> None:
        """Ends every Ray process under this test process and removes the temp dir."""
        for _ in range(3):
            pids = self.processes()
            if not pids:
                break
            kill_pids(pids)
            reap()
        deadline = time.monotonic() + 5
        while descendants(os.getpid(), zombies=True) and time.monotonic() < deadline:
            reap()
            time.sleep(0.05)
        shutil.rmtree(self.tmpdir, ignore_errors=True)
