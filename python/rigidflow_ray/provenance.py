"""The output's provenance record and the sidecar that lets a rerun skip without reading
the input.

Every output of ``rigidflow process`` holds an MCAP metadata record named ``rigidflow``:
version, git_commit, config (the settings that change the output), outputs, model,
model_sha256, input name, input_bytes, input_sha256 and ``status`` (``complete`` or
``incomplete: WHY``). Its settings are rigidflow's own canonical spelling, which only
rigidflow computes, so the skip is decided in two ways:

* **Fast path** (on the driver, reads neither input nor output data): beside each output
  that a task finished, ``OUT.rigidflow-ray.json`` (the sidecar) records the input's URL,
  size, fingerprint (ETag or mtime) and SHA-256, the SHA-256 of the ``rigidflow`` binary,
  the process arguments, and a copy of the provenance record. A log is skipped when the
  input's size and fingerprint, the binary and the arguments are those of the sidecar, and
  the provenance record read from the output itself (its MCAP summary: a few small range
  reads) is complete, equals the sidecar's copy and names the input's size and SHA-256.
* **Node path** (everything else, e.g. outputs made by plain ``rigidflow process``, or an
  input touched but unchanged): the task runs ``rigidflow process --skip-existing`` on the
  input and the existing output, which hashes the input once and compares every field
  itself; when it keeps the output, nothing is uploaded and the sidecar is written.

The sidecar is only a cache of facts about a finished output: it never makes a log skip
unless the output's own record agrees with it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Dict, List, Optional

from rigidflow_ray import storage

#: The metadata record rigidflow writes.
RECORD = "rigidflow"
#: The sidecar's name beside ``OUT``.
SIDECAR_SUFFIX = ".rigidflow-ray.json"
SIDECAR_SCHEMA = "rigidflow-ray/1"


def sidecar_url(output_url: str) -> str:
    """Where the sidecar of ``output_url`` lives."""
    return output_url + SIDECAR_SUFFIX


def read_record(output_url: str, s3_endpoint: Optional[str] = None) -> Optional[Dict[str, str]]:
    """The ``rigidflow`` metadata record of an MCAP file, or ``None`` when the file is
    missing, unreadable or has none. Reads the summary only (seeks; ranged reads remotely)."""
    from mcap.reader import make_reader

    fs, path = storage.filesystem(output_url, s3_endpoint)
    try:
        if storage.is_remote(output_url):
            opened = fs.open(path, "rb", block_size=256 * 1024)
        else:
            opened = open(path, "rb")
        with opened as f:
            reader = make_reader(f)
            for m in reader.iter_metadata():
                if m.name == RECORD:
                    return dict(m.metadata)
    except FileNotFoundError:
        return None
    except Exception:  # noqa: BLE001 - a damaged or foreign file has no usable record
        return None
    return None


def count_pairs(path: str) -> Optional[int]:
    """Pairs in a local output: its ``/rigidflow/stats`` messages, from the MCAP summary
    (``None`` when the file has no summary or no stats topic)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - unknown is an answer
        return None
    if summary is None or summary.statistics is None:
        return None
    for cid, ch in summary.channels.items():
        if ch.topic == "/rigidflow/stats":
            return summary.statistics.channel_message_counts.get(cid, 0)
    return None


def is_complete(record: Optional[Dict[str, str]]) -> bool:
    """Whether a record says the run finished with every pair."""
    return bool(record) and record.get("status") == "complete"


@dataclass
class Sidecar:
    """What a task knew when it finished an output (see the module doc)."""

    input: str
    input_bytes: int
    input_fingerprint: str
    input_sha256: str
    rigidflow_sha256: str
    rigidflow_version: str
    process_args: List[str]
    output_bytes: int
    pairs: Optional[int]
    provenance: Dict[str, str]

    def to_json(self) -> bytes:
        """The sidecar file's content."""
        d = {"schema": SIDECAR_SCHEMA, **self.__dict__}
        return (json.dumps(d, indent=1, sort_keys=True) + "\n").encode()

    @classmethod
    def parse(cls, data: Optional[bytes]) -> Optional["Sidecar"]:
        """The sidecar in ``data``, or ``None`` when absent or not one of ours."""
        if not data:
            return None
        try:
            d = json.loads(data)
            if d.pop("schema", None) != SIDECAR_SCHEMA:
                return None
            return cls(**d)
        except (ValueError, TypeError):
            return None


def load_sidecar(output_url: str, s3_endpoint: Optional[str] = None) -> Optional[Sidecar]:
    """The sidecar beside ``output_url``, if any."""
    return Sidecar.parse(storage.read_bytes(sidecar_url(output_url), s3_endpoint))


@dataclass
class Check:
    """The driver's fast-path verdict on one log."""

    skip: bool
    reason: str
    pairs: Optional[int] = None
    output_record: Optional[Dict[str, str]] = None


def fast_check(
    input_url: str,
    output_url: str,
    process_args: List[str],
    rigidflow_sha256: str,
    s3_endpoint: Optional[str] = None,
) -> Check:
    """Whether ``output_url`` is already a complete run of ``input_url`` with these
    arguments and this binary, decided from metadata only (see the module doc)."""
    out_info = storage.info(output_url, s3_endpoint)
    if out_info is None:
        return Check(False, "no output")
    side = load_sidecar(output_url, s3_endpoint)
    record = read_record(output_url, s3_endpoint)
    if side is None:
        return Check(False, "no sidecar", output_record=record)
    in_info = storage.info(input_url, s3_endpoint)
    if in_info is None:
        return Check(False, "input vanished", output_record=record)
    why = None
    if side.process_args != list(process_args):
        why = "other process arguments"
    elif side.rigidflow_sha256 != rigidflow_sha256:
        why = "another rigidflow binary"
    elif side.input_bytes != in_info.get("size") or side.input_fingerprint != storage.fingerprint(in_info):
        why = "input changed (size or fingerprint)"
    elif side.output_bytes != out_info.get("size"):
        why = "output changed since its sidecar"
    elif not is_complete(record):
        why = "output incomplete"
    elif record != side.provenance:
        why = "output provenance differs from its sidecar"
    elif record.get("input_sha256") != side.input_sha256 or record.get("input_bytes") != str(
        in_info.get("size")
    ):
        why = "output made from another input"
    if why:
        return Check(False, why, output_record=record)
    return Check(True, "provenance matches", pairs=side.pairs, output_record=record)
