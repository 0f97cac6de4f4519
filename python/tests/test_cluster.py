"""rigidflow-ray on a real two-node Ray cluster on this machine (one CPU each): outputs
byte-identical to `rigidflow process`, a rerun that skips everything by provenance, a
damaged log reported while the others finish, and the worker node's raylet killed in the
middle of a run."""

from __future__ import annotations

import filecmp
import os
import shutil
import signal
import subprocess
import time

import pytest
from conftest import SMALL, cli_against, direct, rigidflow_ray_exe, synth
from helpers import by_name, files_under, report, status, temp_files

#: Figures printed at the end (run pytest with -s to see them).
FIGURES = {}


@pytest.fixture(scope="module")
def first_run(small_logs, cli, tmp_path_factory):
    """The six small logs processed once on the cluster: (out folder, result)."""
    out = str(tmp_path_factory.mktemp("cluster") / "results")
    r = cli(os.path.join(small_logs, "**", "*.mcap"), "--out", out)
    return out, r


# `cli` is function-scoped; the module fixture needs its own.
@pytest.fixture(scope="module")
def cli(cluster, rigidflow):
    return cli_against(cluster, rigidflow)


def test_outputs_are_byte_identical_to_rigidflow_process(first_run, small_logs, rigidflow, tmp_path):
    out, r = first_run
    assert r.code == 0, r.stderr
    doc = report(out)
    assert doc["totals"]["ok"] == 6 and doc["totals"]["pairs"] == 6 * 4, doc["totals"]
    assert {row["node"] for row in doc["logs"]} and len({row["node"] for row in doc["logs"]}) == 2, (
        "both nodes ran tasks",
        doc["logs"],
    )
    for rel in SMALL:
        want = str(tmp_path / rel)
        assert direct(rigidflow, os.path.join(small_logs, rel), want) == 0
        assert filecmp.cmp(want, os.path.join(out, rel), shallow=False), rel
        assert status(os.path.join(out, rel)) == "complete"
    assert temp_files(out) == []
    # Progress lines as logs finished, then the totals.
    progress = [l for l in r.stderr.splitlines() if "/6]" in l]
    assert len(progress) == 6 and "pairs/s" in progress[-1] and "ETA" in progress[-1], r.stderr
    FIGURES["first run wall s (6 small logs)"] = round(r.seconds, 2)


def test_rerun_skips_every_log_by_provenance(first_run, small_logs, cli):
    out, _ = first_run
    before = {f: os.stat(os.path.join(out, f)).st_mtime_ns for f in files_under(out) if f.endswith(".mcap")}
    r = cli(small_logs, "--out", out)
    assert r.code == 0, r.stderr
    doc = report(out)
    assert [row["status"] for row in doc["logs"]] == ["skipped"] * 6, doc["logs"]
    assert doc["totals"]["pairs_skipped"] == 24
    after = {f: os.stat(os.path.join(out, f)).st_mtime_ns for f in before}
    assert after == before, "a skipped output was rewritten"
    assert r.seconds < 30, r.seconds
    FIGURES["fully-skipped rerun wall s"] = round(r.seconds, 2)

    # Without the sidecars (outputs made elsewhere), rigidflow's own --skip-existing
    # decides on the nodes, and keeps them too.
    for f in files_under(out):
        if f.endswith(".rigidflow-ray.json"):
            os.remove(os.path.join(out, f))
    r = cli(small_logs, "--out", out)
    assert r.code == 0, r.stderr
    assert [row["status"] for row in report(out)["logs"]] == ["skipped"] * 6
    assert {os.stat(os.path.join(out, f)).st_mtime_ns for f in before} == set(before.values())
    # Other settings are not a match: every log runs again.
    r = cli(small_logs, "--out", out, process_args=["--outputs", "stats"])
    assert r.code == 0, r.stderr
    assert [row["status"] for row in report(out)["logs"]] == ["ok"] * 6


def test_a_damaged_log_is_reported_and_the_others_finish(small_logs, cli, rigidflow, tmp_path):
    logs = tmp_path / "logs"
    shutil.copytree(small_logs, logs)
    whole = (logs / "s5.mcap").read_bytes()
    (logs / "s5.mcap").write_bytes(whole[: len(whole) // 2])  # truncated: read up to the damage
    (logs / "s6.mcap").write_bytes(b"not a log\n" * 100)  # rejected
    out = str(tmp_path / "results")
    r = cli(str(logs), "--out", out)
    assert r.code == 1, r.stderr  # something failed
    rows = by_name(report(out))
    assert rows["s5.mcap"]["status"] == "partial" and rows["s5.mcap"]["exit_code"] == 3
    assert "data loss" in rows["s5.mcap"]["error"] and "damaged" in rows["s5.mcap"]["error"], rows["s5.mcap"]
    assert status(os.path.join(out, "s5.mcap")).startswith("incomplete"), "the pairs read are kept, marked"
    assert rows["s6.mcap"]["status"] == "failed" and rows["s6.mcap"]["exit_code"] == 1
    assert "not an MCAP file" in rows["s6.mcap"]["error"], rows["s6.mcap"]
    assert not os.path.exists(os.path.join(out, "s6.mcap"))
    assert all(rows[n]["attempts"] == 1 for n in ("s5.mcap", "s6.mcap")), "rigidflow's errors are not retried"
    for name in ("s1.mcap", "s2.mcap", "s3.mcap", "s4.mcap"):
        assert rows[name]["status"] == "ok", rows[name]
    assert "not an MCAP file" in r.stderr and "data loss" in r.stderr, "progress names the errors"
    assert temp_files(out) == []

    # Only data lost (no failure): exit 3; a rerun keeps the finished ones and tries the
    # damaged one again (its output is incomplete), once.
    (logs / "s6.mcap").unlink()
    r = cli(str(logs), "--out", out)
    assert r.code == 3, r.stderr
    rows = by_name(report(out))
    assert [rows[n]["status"] for n in sorted(rows)] == ["skipped"] * 4 + ["partial"], rows
    assert rows["s5.mcap"]["attempts"] == 1


def test_process_arguments_rigidflow_refuses_stop_the_run(small_logs, cli, tmp_path):
    out = str(tmp_path / "results")
    r = cli(small_logs, "--out", out, process_args=["--no-such-flag"])
    assert r.code == 2, r.stderr
    rows = report(out)["logs"]
    failed = [row for row in rows if row["status"] == "failed"]
    assert failed and all(row["exit_code"] == 2 for row in failed), rows
    assert "unexpected argument '--no-such-flag'" in failed[0]["error"], failed[0]
    assert {row["status"] for row in rows} <= {"failed", "cancelled"}, rows
    assert [f for f in files_under(out) if f.endswith(".mcap")] == []


def _start_run(cluster, rigidflow: str, logs, out: str) -> subprocess.Popen:
    """``rigidflow-ray run LOGS --out OUT`` against ``cluster`` in the background, its
    stderr piped, for a test that acts on the cluster while it runs."""
    return subprocess.Popen(
        [rigidflow_ray_exe(), "run", str(logs), "--out", out, "--address", cluster.address, "--rigidflow", rigidflow],
        env=cluster.env(),
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = predicate()
        if got:
            return got
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _writing_on(scratch: str):
    """A rigidflow output being written in ``scratch`` (a task mid-run on that node)."""
    for folder, _, files in os.walk(scratch):
        if any(f.endswith(".partial") for f in files):
            return folder
    return None


def test_killing_the_worker_raylet_reruns_its_task_on_the_head(cluster, cli, rigidflow, tmp_path):
    logs = tmp_path / "logs"
    names = [f"k{i}.mcap" for i in range(6)]
    for i, name in enumerate(names):
        synth(rigidflow, str(logs / name), 100 + i, frames=40)
    out = str(tmp_path / "results")
    head = cluster.node_id("head")
    t0 = time.monotonic()
    proc = _start_run(cluster, rigidflow, logs, out)
    try:
        _wait_for(lambda: _writing_on(cluster.scratch["worker"]), 120, "a task writing on the worker node")
        raylet = cluster.raylet_pid("worker")
        os.kill(raylet, signal.SIGKILL)
        killed_at = time.monotonic() - t0
        _, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    wall = time.monotonic() - t0
    assert proc.returncode == 0, stderr
    doc = report(out)
    rows = by_name(doc)
    retried = [n for n, row in rows.items() if row["attempts"] > 1]
    assert retried, ("a task of the dead node ran again", doc["logs"])
    for n in retried:
        assert rows[n]["node"] == head, ("the retry ran on the head", rows[n])
    assert "1 retried" in stderr or f"{len(retried)} retried" in stderr, stderr
    assert [row["status"] for row in doc["logs"]] == ["ok"] * 6, doc["logs"]
    # Every output complete and byte-identical, one each, no temporary file left.
    assert files_under(out) == sorted(
        names
        + [n + ".rigidflow-ray.json" for n in names]
        + ["rigidflow-ray-report.csv", "rigidflow-ray-report.json"]
    )
    assert temp_files(out) == []
    for name in names:
        want = str(tmp_path / "direct" / name)
        assert direct(rigidflow, str(logs / name), want) == 0
        assert filecmp.cmp(want, os.path.join(out, name), shallow=False), name
    FIGURES["raylet kill"] = {
        "killed at s": round(killed_at, 2),
        "wall s": round(wall, 2),
        "retried": retried,
        "attempts": {n: rows[n]["attempts"] for n in names},
        "process s": doc["totals"]["process_s"],
        "task seconds": {n: rows[n]["seconds"] for n in names},
    }
    # Leave two nodes for the tests after this one.
    cluster.start_worker()


def teardown_module(module):
    if FIGURES:
        print("\nfigures:", FIGURES)


def test_rigidflow_killed_by_a_signal_is_retried(cluster, cli, rigidflow, tmp_path):
    """rigidflow ended by a signal (the OOM killer, say) is no verdict on the log: Ray runs
    the task again, and the output is whole."""
    from raycluster import pids_matching

    if len(cluster.alive_nodes()) < 2:
        cluster.start_worker()
    logs = tmp_path / "logs"
    names = ["v0.mcap", "v1.mcap"]
    for i, name in enumerate(names):
        synth(rigidflow, str(logs / name), 200 + i, frames=40)
    out = str(tmp_path / "results")
    proc = _start_run(cluster, rigidflow, logs, out)
    try:
        victim = _wait_for(
            lambda: [p for p in pids_matching(f"{rigidflow} process ") if "v0.mcap" in _cmdline_of(p)],
            120,
            "rigidflow processing v0.mcap",
        )
        os.kill(victim[0], signal.SIGKILL)
        _, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    rows = by_name(report(out))
    assert rows["v0.mcap"]["status"] == "ok" and rows["v0.mcap"]["attempts"] == 2, rows["v0.mcap"]
    assert rows["v1.mcap"]["attempts"] == 1, rows["v1.mcap"]
    assert temp_files(out) == []
    for name in names:
        want = str(tmp_path / "direct" / name)
        assert direct(rigidflow, str(logs / name), want) == 0
        assert filecmp.cmp(want, os.path.join(out, name), shallow=False), name


def test_without_address_a_ray_of_its_own_runs_on_loopback(cluster, rigidflow, small_logs, tmp_path):
    """The one-machine way: no --address and no `ray start` Ray on the machine (none in
    the temp dir given here), so the run starts a Ray of its own, on 127.0.0.1, and
    stops it at the end."""
    from conftest import run_cli

    env = cluster.env()
    env["RAY_TMPDIR"] = os.path.join(cluster.temp, "own")
    out = str(tmp_path / "results")
    logs = [os.path.join(small_logs, rel) for rel in ("a/s1.mcap", "b/s3.mcap")]
    r = run_cli(["run", *logs, "--out", out, "--rigidflow", rigidflow], env)
    assert r.code == 0, r.stderr
    doc = report(out)
    assert [row["status"] for row in doc["logs"]] == ["ok"] * 2, doc["logs"]
    assert doc["meta"]["ray"] == "own" and doc["totals"]["connect_s"] > 0
    for log, row in zip(logs, doc["logs"]):
        want = str(tmp_path / "direct" / os.path.basename(log))
        assert direct(rigidflow, log, want) == 0
        assert filecmp.cmp(want, row["output"], shallow=False), log
    # On the loopback address: the GCS says where it listened.
    with open(os.path.join(env["RAY_TMPDIR"], "ray", "session_latest", "logs", "gcs_server.out")) as f:
        assert "127.0.0.1:" in f.read()
    # Its Ray ended with the run: no process of it is left.
    own = [p for p in cluster.processes() if os.path.join(cluster.temp, "own") in _cmdline_of(p)]
    assert own == [], own


def test_without_address_the_ray_that_ray_start_runs_here_is_joined(cluster, rigidflow, small_logs, tmp_path):
    """As a plain ray.init() does: no --address, and a Ray that `ray start` runs on this
    machine (the test cluster, found through its temp dir) is the one used."""
    from conftest import run_cli

    env = cluster.env()
    env["RAY_TMPDIR"] = cluster.tmpdir
    out = str(tmp_path / "results")
    r = run_cli(["run", os.path.join(small_logs, "a"), "--out", out, "--rigidflow", rigidflow], env)
    assert r.code == 0, r.stderr
    doc = report(out)
    assert doc["meta"]["ray"] == cluster.address, doc["meta"]
    assert [row["status"] for row in doc["logs"]] == ["ok"] * 2, doc["logs"]
    assert "on the Ray at " + cluster.address in r.stderr, r.stderr


def _cmdline_of(pid: int) -> str:
    from raycluster import _cmdline

    return _cmdline(pid)
