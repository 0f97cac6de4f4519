"""Independent reader for rigidflow's tests: decodes an MCAP log with Foxglove's Python
reader (mcap + mcap-ros2-support, which parses the ros2msg schema text in the file) and
writes, into OUT_DIR, summary.json (per topic: schema, count, and for each message its
decoded scalar fields) and, for every Image/CompressedImage message, its pixel bytes as
<topic>_<index>.bin (topic slashes become '_').

Run: $(scripts/pyenv.sh) scripts/read_with_python.py LOG.mcap OUT_DIR
"""
import json
import math
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def plain(value, depth=0):
    """Decoded ROS message -> JSON-able, with byte arrays left out (written separately)."""
    if depth > 8:
        return None
    if isinstance(value, (bytes, bytearray, memoryview)):
        return {"bytes": len(value)}
    if isinstance(value, float) and not math.isfinite(value):
        # JSON has no NaN or infinity; a field that is not a number reads as null.
        return None
    if isinstance(value, (int, float, str, bool)) or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return [plain(v, depth + 1) for v in value]
    slots = getattr(value, "__slots__", None)
    if slots:
        return {k: plain(getattr(value, k), depth + 1) for k in slots}
    return str(value)


def main():
    log, out = Path(sys.argv[1]), Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    topics = {}
    with open(log, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            t = topics.setdefault(channel.topic, {"schema": schema.name, "encoding": schema.encoding,
                                                  "message_encoding": channel.message_encoding,
                                                  "messages": []})
            idx = len(t["messages"])
            entry = {"log_time": message.log_time, "fields": plain(decoded)}
            if schema.name in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
                name = channel.topic.strip("/").replace("/", "_") + f"_{idx}.bin"
                (out / name).write_bytes(bytes(decoded.data))
                entry["data_file"] = name
            t["messages"].append(entry)
        # The file's own summary section (statistics and chunk index); None when the file
        # has none (a writer that did not finish).
        index = reader.get_summary()
        indexed = None if index is None else {
            "message_count": index.statistics.message_count if index.statistics else None,
            "chunk_indexes": len(index.chunk_indexes),
        }
    summary = {"profile": header.profile, "library": header.library, "topics": topics,
               "summary": indexed}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps({k: len(v["messages"]) for k, v in topics.items()}))


if __name__ == "__main__":
    main()
