"""Writes samples/tum_fr1_160x120.mcap with Foxglove's Python MCAP writer
(mcap + mcap-ros2-support), from the TUM RGB-D freiburg1 excerpt in ../shared/data:
five colour frames (rgb8) and five depth frames (16UC1 mm) at their own TUM stamps,
downscaled 4x to 160x120, with CameraInfo. It is rigidflow's built-in sample and the
fixture that proves rigidflow reads a log another writer made.

Run: $(scripts/pyenv.sh) scripts/make_sample.py [TUM_DIR] [OUT]
"""
import sys
from pathlib import Path

import numpy as np
from PIL import Image
from mcap_ros2.writer import Writer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros2msg import definition  # noqa: E402

root = Path(__file__).resolve().parent.parent
tum = Path(sys.argv[1]) if len(sys.argv) > 1 else root.parent / "shared" / "data" / "tum-fr1-static"
out = Path(sys.argv[2]) if len(sys.argv) > 2 else root / "samples" / "tum_fr1_160x120.mcap"
S = 4  # downscale factor
FX, FY, CX, CY = 517.3 / S, 516.5 / S, (318.6 + 0.5) / S - 0.5, (255.3 + 0.5) / S - 0.5


def listing(name):
    for line in (tum / name).read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            stamp, f = line.split()
            sec, frac = stamp.split(".")
            yield int(sec) * 10**9 + int(frac.ljust(9, "0")[:9]), tum / f


def header(ns):
    return {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "camera_color_optical_frame"}


items = [(ns, "c", p) for ns, p in listing("rgb.txt")] + [(ns, "d", p) for ns, p in listing("depth.txt")]
items.sort()
with open(out, "wb") as f:
    w = Writer(f)
    image = w.register_msgdef("sensor_msgs/msg/Image", definition("sensor_msgs/msg/Image"))
    info = w.register_msgdef("sensor_msgs/msg/CameraInfo", definition("sensor_msgs/msg/CameraInfo"))
    for ns, kind, path in items:
        if kind == "c":
            rgb = Image.open(path).convert("RGB").resize((640 // S, 480 // S), Image.BOX)
            a = np.asarray(rgb, dtype=np.uint8)
            w.write_message("/camera/color/image_raw", image, {
                "header": header(ns), "height": a.shape[0], "width": a.shape[1], "encoding": "rgb8",
                "is_bigendian": 0, "step": a.shape[1] * 3, "data": a.tobytes()}, log_time=ns, publish_time=ns)
            w.write_message("/camera/color/camera_info", info, {
                "header": header(ns), "height": a.shape[0], "width": a.shape[1], "distortion_model": "plumb_bob",
                "d": [0.0] * 5, "k": [FX, 0, CX, 0, FY, CY, 0, 0, 1], "r": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                "p": [FX, 0, CX, 0, 0, FY, CY, 0, 0, 0, 1, 0], "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}},
                log_time=ns, publish_time=ns)
        else:
            d = np.asarray(Image.open(path), dtype=np.uint16)[S // 2::S, S // 2::S]  # nearest, no mixing
            mm = np.round(d.astype(np.float64) / 5.0).astype("<u2")  # TUM: 5000 per metre
            w.write_message("/camera/aligned_depth_to_color/image_raw", image, {
                "header": header(ns), "height": mm.shape[0], "width": mm.shape[1], "encoding": "16UC1",
                "is_bigendian": 0, "step": mm.shape[1] * 2, "data": mm.tobytes()}, log_time=ns, publish_time=ns)
    w.finish()
print(f"wrote {out} ({out.stat().st_size} bytes)")
