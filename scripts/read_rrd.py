#!/usr/bin/env python3
"""Independent reader of a rigidflow Rerun recording (.rrd), for tests/viz.rs.

Reads the file with the Rerun Python SDK of the same version as the crate
(rerun-sdk==0.36.3, `rerun.experimental.RrdReader`), never with rigidflow's code, and
prints one JSON document on stdout:

    {
      "rerun_sdk": "0.36.3",
      "recordings": [{"application_id": ..., "recording_id": ...}],
      "blueprints": <number of blueprint stores>,
      "blueprint": {                   # the last blueprint store
        "views": [{"class": "3D", "name": ..., "origin": ..., "contents": [...],
                   "eye": {"position": [...], "look_target": [...], ...} or None}, ...],
        "time_panel": {"TimePanelBlueprint:timeline": ..., ...}
      },
      "entities": {
        "/world/camera": {
          "static": [<row>, ...],      # rows logged without a time
          "rows": [<row>, ...]         # rows on the timelines, sorted by (frame, log_time)
        }, ...
      }
    }

Each row has "frame" and "log_time" (ints, or null) and one entry per component column
("Archetype:field") present in that row, summarised so that a test can compare it with
the MCAP it came from: scalars as floats (NaN as null), segmentation images as a class histogram,
point/arrow batches as counts (and class histograms; arrows with their longest and
median length in metres, line strips with their point count), pinhole matrices, translations and
quaternions as float lists, image formats as {width, height, ...}, media types as text.

Usage: read_rrd.py RECORDING.rrd
"""

import json
import sys
from collections import Counter

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.experimental as rrx


def summarise(name, value):
    """A JSON-able summary of one component cell (a list of component instances)."""
    items = value.values
    if name.endswith(":buffer"):
        # One blob per image: the pixel bytes.
        blob = np.asarray(items[0].values.to_numpy(zero_copy_only=False), dtype=np.uint8)
        if name.startswith("SegmentationImage"):
            counts = Counter(blob.tolist())
            return {"bytes": int(blob.size), "classes": {str(k): v for k, v in sorted(counts.items())}}
        if name.startswith("DepthImage"):
            depth = blob.view(np.float32)
            valid = depth[np.isfinite(depth) & (depth > 0)]
            return {
                "bytes": int(blob.size),
                "valid": int(valid.size),
                "mean_m": float(valid.mean()) if valid.size else None,
            }
        return {"bytes": int(blob.size)}
    if name.endswith(":blob"):
        blob = items[0].values.to_numpy(zero_copy_only=False)
        return {"bytes": int(blob.size), "jpeg": bool(blob.size > 2 and blob[0] == 0xFF and blob[1] == 0xD8)}
    if name.endswith(":class_ids"):
        ids = items.to_numpy(zero_copy_only=False).tolist()
        return {"n": len(ids), "classes": {str(k): v for k, v in sorted(Counter(ids).items())}}
    if name == "Arrows3D:vectors":
        v = np.asarray(items.to_pylist(), dtype=np.float64).reshape(-1, 3)
        lengths = np.linalg.norm(v, axis=1)
        return {
            "n": int(len(lengths)),
            "max_m": float(lengths.max()) if lengths.size else None,
            "median_m": float(np.median(lengths)) if lengths.size else None,
        }
    if name == "LineStrips3D:strips":
        strips = items.to_pylist()
        return {"n": len(strips), "points": [len(s) for s in strips]}
    if name == "Scalars:scalars":
        return [float(x) for x in items.to_pylist()]
    if name.endswith(":format"):
        return items.to_pylist()[0]
    if name.endswith(":media_type") or name.endswith(":meter"):
        return items.to_pylist()[0]
    if name in (
        "Pinhole:image_from_camera",
        "Pinhole:resolution",
        "Pinhole:image_plane_distance",
        "Transform3D:translation",
        "Transform3D:quaternion",
    ):
        return items.to_pylist()[0]
    if name == "AnnotationContext:context":
        return [
            {"id": c["class_id"], "label": c["class_description"]["info"]["label"]}
            for c in items.to_pylist()[0]
        ]
    # Anything else (positions, vectors, view coordinates, ...): the instance count.
    return {"n": len(items)}


def finite_or_none(value):
    """JSON has no NaN: non-finite floats become null (recursively)."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_or_none(v) for v in value]
    return value


def blueprint_summary(reader):
    """The views (class, name, origin, contents query) and the time panel of the last
    blueprint store, as the viewer would read them."""
    stores = reader.blueprints()
    if not stores:
        return None
    views, contents, eyes, time_panel = {}, {}, {}, {}
    for chunk in reader.stream(store=stores[-1]):
        batch = chunk.to_record_batch()
        cols = {n: batch.column(n).to_pylist() for n in batch.schema.names if ":" in n}
        last = {n: v[-1] for n, v in cols.items() if v}
        path = chunk.entity_path
        if path.startswith("/view/") and path.endswith("/ViewContents"):
            contents[path[: -len("/ViewContents")]] = last.get("ViewContents:query")
        elif path.startswith("/view/") and path.endswith("/EyeControls3D"):
            eyes[path[: -len("/EyeControls3D")]] = {k.split(":", 1)[1]: v for k, v in last.items()}
        elif path.startswith("/view/") and "ViewBlueprint:class_identifier" in last:
            views[path] = {
                "class": last["ViewBlueprint:class_identifier"],
                "name": last.get("ViewBlueprint:display_name"),
                "origin": last.get("ViewBlueprint:space_origin"),
            }
        elif path == "/time_panel":
            time_panel.update(last)
    for path, view in views.items():
        view["contents"] = contents.get(path)
        view["eye"] = eyes.get(path)
    return {"views": sorted(views.values(), key=lambda v: (v["class"], v["name"] or "")), "time_panel": time_panel}


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    reader = rrx.RrdReader(sys.argv[1])
    entities = {}
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        timelines = [n for n in ("frame", "log_time") if n in names]
        columns = {n: batch.column(n) for n in names}
        ints = {n: columns[n].cast(pa.int64()).to_pylist() for n in timelines}
        entry = entities.setdefault(chunk.entity_path, {"static": [], "rows": []})
        for i in range(batch.num_rows):
            row = {"frame": None, "log_time": None}
            for n in timelines:
                row[n] = ints[n][i]
            for n in names:
                if n in timelines or n.startswith("rerun.") or ":" not in n:
                    continue
                cell = columns[n][i]
                if not cell.is_valid:
                    continue
                row[n] = summarise(n, cell)
            (entry["static"] if chunk.is_static else entry["rows"]).append(row)
    for entry in entities.values():
        entry["rows"].sort(key=lambda r: (r["frame"] if r["frame"] is not None else -1, r["log_time"] or 0))
    out = {
        "rerun_sdk": rr.__version__,
        "recordings": [
            {"application_id": s.application_id, "recording_id": s.recording_id} for s in reader.recordings()
        ],
        "blueprints": len(reader.blueprints()),
        "blueprint": blueprint_summary(reader),
        "entities": entities,
    }
    json.dump(finite_or_none(out), sys.stdout, indent=1, sort_keys=True, allow_nan=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
