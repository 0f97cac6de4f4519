"""Independent check of a `rigidflow synth` log with Foxglove's Python reader and numpy:
for every pair, the ground-truth flow of static visible pixels must equal the reprojection
of frame t's depth through /gt/camera_motion (C1) and the CameraInfo intrinsics; moving
pixels must differ from it. Prints one JSON line with the figures.

Run: $(scripts/pyenv.sh) scripts/check_synth.py LOG.mcap
"""
import json
import sys

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def stamp(h):
    return h.stamp.sec * 10**9 + h.stamp.nanosec


def image(m):
    dt = {"32FC1": ("<f4", 1), "32FC2": ("<f4", 2), "mono8": ("u1", 1), "16UC1": ("<u2", 1), "rgb8": ("u1", 3)}
    t, c = dt[m.encoding]
    a = np.frombuffer(bytes(m.data), dtype=t).reshape(m.height, m.width, c)
    return a[..., 0] if c == 1 else a


def quat_matrix(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def main():
    by = {}
    with open(sys.argv[1], "rb") as f:
        for schema, channel, message, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if not hasattr(m, "header"):
                continue
            key = stamp(m.header)
            by.setdefault(channel.topic, {})[key] = m
    depth_t = "/camera/aligned_depth_to_color/image_raw"
    info = next(iter(by["/camera/color/camera_info"].values()))
    fx, fy, cx, cy = info.k[0], info.k[4], info.k[2], info.k[5]
    static_err, moving_err, non_rigid = [], [], []
    for s, fm in sorted(by["/gt/optical_flow"].items()):
        flow = image(fm)
        d = image(by[depth_t][s]).astype(np.float64)
        if by[depth_t][s].encoding == "16UC1":
            d = d / 1000.0
        rig = image(by["/gt/rigidity"][s])
        occ = image(by["/gt/occlusion"][s])
        tr = by["/gt/camera_motion"][s].transform
        R = quat_matrix(tr.rotation)
        t = np.array([tr.translation.x, tr.translation.y, tr.translation.z])
        h, w = d.shape
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        X = np.stack([(u - cx) / fx * d, (v - cy) / fy * d, d], axis=-1)
        Y = X @ R.T + t
        with np.errstate(divide="ignore", invalid="ignore"):
            pu = fx * Y[..., 0] / Y[..., 2] + cx
            pv = fy * Y[..., 1] / Y[..., 2] + cy
        err = np.hypot(pu - u - flow[..., 0], pv - v - flow[..., 1])
        ok = (d > 0) & np.isfinite(err)
        static_err.append(err[ok & (rig == 255) & (occ == 0)])
        moving_err.append(err[ok & (rig == 0)])
        non_rigid.append(float((rig == 0).mean()))
    s_all = np.concatenate(static_err)
    m_all = np.concatenate(moving_err) if any(len(m) for m in moving_err) else np.zeros(0)
    print(json.dumps({
        "pairs": len(static_err),
        "static_pixels": int(s_all.size),
        "static_median_px": float(np.median(s_all)),
        "static_p99_px": float(np.percentile(s_all, 99)),
        "moving_pixels": int(m_all.size),
        "moving_median_px": float(np.median(m_all)) if m_all.size else None,
        "non_rigid_mean": float(np.mean(non_rigid)),
    }))


if __name__ == "__main__":
    main()
