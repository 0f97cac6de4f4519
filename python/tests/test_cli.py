"""The command line's user errors (one line, no traceback, no Ray needed) and the pure
parts: output naming, the exit code."""

from __future__ import annotations

import os

import pytest
from conftest import SMALL, run_cli, synth

from rigidflow_ray import UserError, discover, report


def _one_line_error(r, code: int, text: str) -> None:
    assert r.code == code, r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("rigidflow-ray: error:"), r.stderr
    assert text in lines[0], r.stderr


def test_no_input_matched(tmp_path, rigidflow):
    r = run_cli(
        [
            "run",
            str(tmp_path / "nothing" / "**" / "*.mcap"),
            "--out",
            str(tmp_path / "out"),
            "--rigidflow",
            rigidflow,
        ]
    )
    _one_line_error(r, 1, "no input matched")


def test_missing_binary(tmp_path, small_logs):
    r = run_cli(
        ["run", small_logs, "--out", str(tmp_path / "out"), "--rigidflow", str(tmp_path / "no-rigidflow")]
    )
    _one_line_error(r, 1, "not found")
    env = dict(os.environ, PATH=str(tmp_path))
    r = run_cli(["run", small_logs, "--out", str(tmp_path / "out")], env=env)
    _one_line_error(r, 1, "'rigidflow' not found on PATH")


def test_unreachable_cluster(tmp_path, small_logs, rigidflow):
    from raycluster import free_port

    address = f"127.0.0.1:{free_port()}"
    r = run_cli(
        ["run", small_logs, "--out", str(tmp_path / "out"), "--rigidflow", rigidflow, "--address", address]
    )
    _one_line_error(r, 1, f"cannot reach the Ray cluster at {address}")


def test_reserved_process_args(tmp_path, small_logs, rigidflow):
    r = run_cli(
        ["run", small_logs, "--out", str(tmp_path / "out"), "--rigidflow", rigidflow, "--", "-o", "x.mcap"]
    )
    _one_line_error(r, 2, "sets -o itself")


def test_outputs_mirror_the_inputs_below_the_fixed_prefix(small_logs, tmp_path):
    jobs = discover.plan([os.path.join(small_logs, "**", "*.mcap")], str(tmp_path / "results"))
    assert sorted(j.rel for j in jobs) == sorted(SMALL)
    for j in jobs:
        assert j.output == os.path.join(str(tmp_path / "results"), j.rel)
    # A folder stands for all its .mcap files; a file for itself.
    assert len(discover.plan([small_logs], str(tmp_path / "results"))) == len(SMALL)
    one = discover.plan([os.path.join(small_logs, "b", "c", "s4.mcap")], str(tmp_path / "r"))
    assert [j.rel for j in one] == ["s4.mcap"]
    assert discover.fixed_prefix("bucket/fleet/2024-*/**/*.mcap") == "bucket/fleet/"
    assert discover.fixed_prefix("logs/x.mcap") == "logs/"


def test_two_inputs_for_one_output_are_refused(tmp_path, rigidflow):
    synth(rigidflow, str(tmp_path / "a" / "x.mcap"), 1)
    synth(rigidflow, str(tmp_path / "b" / "x.mcap"), 2)
    with pytest.raises(UserError, match="would both be written") as e:
        discover.plan([str(tmp_path / "a" / "*.mcap"), str(tmp_path / "b" / "*.mcap")], str(tmp_path / "out"))
    assert e.value.code == 2
    r = run_cli(
        [
            "run",
            str(tmp_path / "a" / "*.mcap"),
            str(tmp_path / "b" / "*.mcap"),
            "--out",
            str(tmp_path / "out"),
            "--rigidflow",
            rigidflow,
        ]
    )
    _one_line_error(r, 2, "would both be written")
    # Outputs under an input folder are not inputs of the next run.
    jobs = discover.plan([str(tmp_path / "a")], str(tmp_path / "a" / "results"))
    assert [j.rel for j in jobs] == ["x.mcap"]


def test_exit_code_says_failed_then_lost_data_then_ok():
    row = lambda s, c=0: {"status": s, "exit_code": c}  # noqa: E731
    assert report.exit_code([row("ok"), row("skipped")]) == 0
    assert report.exit_code([row("ok"), row("partial", 3)]) == 3
    assert report.exit_code([row("partial", 3), row("failed", 1)]) == 1
    assert report.exit_code([row("ok"), row("cancelled", None)]) == 1
    assert report.exit_code([row("failed", 2)]) == 2
