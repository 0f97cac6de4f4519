"""Independent reader of a rigidflow output log for tests/outputs.rs: decodes every message
of every topic with Foxglove's Python reader (mcap + mcap-ros2-support, from the ros2msg
schema text in the file), looks inside the standard messages as a viewer would, and checks
the provenance record against the input log's SHA-256 computed here with hashlib.

Prints one JSON document:
    {"topics": {TOPIC: {"schema": ..., "messages": N, "decode_errors": N}},
     "points": [{"n": N, "fields": [...], "finite_xyz": bool, "rigid": {"0": n, "1": n},
                 "flow_known": n, "max_flow_m": float|null}],
     "images": [{"topic": ..., "format": ..., "size": [w, h]}],
     "tf": [{"stamp_ns": ..., "parent": ..., "child": ..., "t": [x, y, z]}],
     "provenance": {...} | null, "input_sha256": "..." | null}

Run: $(scripts/pyenv.sh) scripts/check_outputs.py OUT.mcap [INPUT.mcap]
"""
import hashlib
import io
import json
import math
import sys

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image

DTYPES = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 8: "<f8"}


def cloud(msg):
    """The points of a PointCloud2 as a numpy structured array (any layout)."""
    dtype = np.dtype(
        {
            "names": [f.name for f in msg.fields],
            "formats": [DTYPES[f.datatype] for f in msg.fields],
            "offsets": [f.offset for f in msg.fields],
            "itemsize": msg.point_step,
        }
    )
    assert not msg.is_bigendian
    assert msg.row_step * msg.height == len(msg.data), "row_step × height ≠ data"
    return np.frombuffer(bytes(msg.data), dtype=dtype, count=msg.width * msg.height)


def main():
    out_path = sys.argv[1]
    input_path = sys.argv[2] if len(sys.argv) > 2 else None
    result = {"topics": {}, "points": [], "images": [], "tf": [], "provenance": None}
    decoder = DecoderFactory()
    with open(out_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            t = result["topics"].setdefault(
                channel.topic, {"schema": schema.name, "messages": 0, "decode_errors": 0}
            )
            t["messages"] += 1
            try:
                msg = decoder.decoder_for(channel.message_encoding, schema)(message.data)
            except Exception as e:  # noqa: BLE001 - counted and reported
                t["decode_errors"] += 1
                t.setdefault("first_error", str(e))
                continue
            if schema.name == "sensor_msgs/msg/PointCloud2":
                p = cloud(msg)
                xyz = np.stack([p["x"], p["y"], p["z"]], axis=1)
                flow = np.stack([p["scene_flow_x"], p["scene_flow_y"], p["scene_flow_z"]], axis=1)
                known = np.all(np.isfinite(flow), axis=1)
                lengths = np.linalg.norm(flow[known], axis=1)
                result["points"].append(
                    {
                        "n": int(len(p)),
                        "fields": [f.name for f in msg.fields],
                        "frame_id": msg.header.frame_id,
                        "finite_xyz": bool(np.all(np.isfinite(xyz))),
                        "min_z": float(xyz[:, 2].min()) if len(p) else None,
                        "rigid": {str(k): int(v) for k, v in zip(*np.unique(p["rigid"], return_counts=True))},
                        "flow_known": int(known.sum()),
                        "max_flow_m": float(lengths.max()) if lengths.size else None,
                    }
                )
            elif schema.name == "sensor_msgs/msg/CompressedImage":
                img = Image.open(io.BytesIO(bytes(msg.data)))
                img.load()
                result["images"].append(
                    {"topic": channel.topic, "format": msg.format, "size": list(img.size), "mode": img.mode}
                )
            elif schema.name == "tf2_msgs/msg/TFMessage":
                for tr in msg.transforms:
                    v = tr.transform.translation
                    q = tr.transform.rotation
                    result["tf"].append(
                        {
                            "stamp_ns": tr.header.stamp.sec * 1_000_000_000 + tr.header.stamp.nanosec,
                            "parent": tr.header.frame_id,
                            "child": tr.child_frame_id,
                            "t": [v.x, v.y, v.z],
                            "q_norm": math.sqrt(q.x**2 + q.y**2 + q.z**2 + q.w**2),
                        }
                    )
        for m in reader.iter_metadata():
            if m.name == "rigidflow":
                result["provenance"] = dict(m.metadata)
        result["metadata_records"] = len(summary.metadata_indexes) if summary else None
    if input_path:
        h = hashlib.sha256()
        with open(input_path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        result["input_sha256"] = h.hexdigest()
    json.dump(result, sys.stdout, indent=1, sort_keys=True)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
