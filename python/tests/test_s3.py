"""s3:// input and output against a local S3-compatible server (moto in server mode), on
the two-node cluster: outputs byte-identical to `rigidflow process` on the same logs, no
object but the outputs, their sidecars and the report, and a rerun that skips all.

The nodes are started without credentials: the tool hands them to the tasks
(``--env NAME``, Ray's runtime_env) with the endpoint (``--s3-endpoint``)."""

from __future__ import annotations

import filecmp
import os

from conftest import SMALL, direct


def test_s3_inputs_and_outputs(cluster, cli, s3, small_logs, rigidflow, tmp_path):
    import s3fs

    if len(cluster.alive_nodes()) < 2:
        cluster.start_worker()
    endpoint, creds = s3
    fs = s3fs.S3FileSystem(endpoint_url=endpoint, key=creds["AWS_ACCESS_KEY_ID"], secret=creds["AWS_SECRET_ACCESS_KEY"])
    fs.mkdir("fleet")
    for rel in SMALL:
        fs.put_file(os.path.join(small_logs, rel), f"fleet/logs/{rel}")
    args = [
        "s3://fleet/logs/**/*.mcap",
        "--out",
        "s3://fleet/results",
        "--s3-endpoint",
        endpoint,
        "--env",
        "AWS_ACCESS_KEY_ID",
        "--env",
        "AWS_SECRET_ACCESS_KEY",
    ]
    r = cli(*args, env=creds)
    assert r.code == 0, r.stderr
    fs.invalidate_cache()
    keys = sorted(k[len("fleet/results/") :] for k in fs.find("fleet/results"))
    assert keys == sorted(
        SMALL
        + [rel + ".rigidflow-ray.json" for rel in SMALL]
        + ["rigidflow-ray-report.csv", "rigidflow-ray-report.json"]
    ), keys
    import json

    doc = json.loads(fs.cat_file("fleet/results/rigidflow-ray-report.json"))
    assert [row["status"] for row in doc["logs"]] == ["ok"] * 6, doc["logs"]
    assert doc["logs"][0]["input"].startswith("s3://fleet/logs/")
    for rel in SMALL:
        want = str(tmp_path / "direct" / rel)
        assert direct(rigidflow, os.path.join(small_logs, rel), want) == 0
        got = str(tmp_path / "got" / rel)
        os.makedirs(os.path.dirname(got), exist_ok=True)
        fs.get_file(f"fleet/results/{rel}", got)
        assert filecmp.cmp(want, got, shallow=False), rel

    r = cli(*args, env=creds)
    assert r.code == 0, r.stderr
    fs.invalidate_cache()
    doc = json.loads(fs.cat_file("fleet/results/rigidflow-ray-report.json"))
    assert [row["status"] for row in doc["logs"]] == ["skipped"] * 6, doc["logs"]
    assert r.seconds < 30, r.seconds
