"""Input ablations of the Rigidity-Transform Network (RTN) on real RGB-D frames.

Why does the RTN call real static scenes "moving"? This script modifies the network's
input on real data (TUM RGB-D fr1/rpy, fr1 static excerpt, the Joint-VO-SF dynamic pairs),
re-imports each variant with `rigidflow import tum`, runs the network's raw mask
(`process --no-rigidity-check --no-depth-guide --rigid-probability 0.5`) and scores the
rigid fraction per pair (and the jvosf moving/static boxes). It also measures motion size
against the ground-truth rotation, the DIS flow's forward-backward error and the
|optical - ego| flow residual on real vs synthetic data, and the RTN's own pose.

Usage:
    python scripts/ablate_real.py --rigidflow PATH/TO/rigidflow \
        [--data ../shared/data] [--work target/ablations] [--frames 60] \
        [--threads 2] [--sections all|stats,motion,depth,colour,blur,res,derotate,synth,flow,pose] [--force]

Writes WORK/results.json (every number) and prints markdown tables. Intermediate
folders/logs go to WORK/ (a few GB for all sections); finished ablations are cached in
results.json and skipped unless --force. Needs numpy, Pillow, mcap, mcap-ros2-support
(`scripts/requirements.txt`).
"""
import argparse
import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
from PIL import Image
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

FR1 = (517.3, 516.5, 318.6, 255.3)          # rigidflow's TUM fr1 defaults
JVOSF = (527.4, 527.4, 319.5, 239.5)
JVOSF_SCENES = ("two_people_moving", "opening_door", "robot")
RAW = ["--no-rigidity-check", "--no-depth-guide", "--rigid-probability", "0.5"]

# ----------------------------------------------------------------------------- I/O


def read_list(path):
    out = []
    for line in open(path):
        if line.startswith("#") or not line.strip():
            continue
        f = line.split()
        out.append((float(f[0]), f[1]))
    return out


def associate(rgb, depth, max_dt=0.02):
    pairs = []
    for t, f in rgb:
        j = min(range(len(depth)), key=lambda k: abs(depth[k][0] - t))
        if abs(depth[j][0] - t) <= max_dt:
            pairs.append((t, f, depth[j][0], depth[j][1]))
    return pairs


def load_tum(src, frames=None):
    """Associated frames of a TUM folder: list of (t_rgb, rgb uint8 HxWx3, t_depth, depth uint16)."""
    pairs = associate(read_list(os.path.join(src, "rgb.txt")), read_list(os.path.join(src, "depth.txt")))
    if frames:
        pairs = pairs[:frames]
    out = []
    for tr, fr, td, fd in pairs:
        rgb = np.asarray(Image.open(os.path.join(src, fr)).convert("RGB"))
        dep = np.asarray(Image.open(os.path.join(src, fd))).astype(np.uint16)
        out.append((tr, rgb, td, dep))
    return out


def write_tum(dst, frames, gt_src=None):
    """frames: list of (t, rgb uint8, depth uint16 /5000); colour and depth share a stamp."""
    if os.path.exists(dst):
        shutil.rmtree(dst)
    os.makedirs(os.path.join(dst, "rgb"))
    os.makedirs(os.path.join(dst, "depth"))
    with open(os.path.join(dst, "rgb.txt"), "w") as fr, open(os.path.join(dst, "depth.txt"), "w") as fd:
        fr.write("# color images\n# timestamp filename\n")
        fd.write("# depth maps\n# timestamp filename\n")
        for t, rgb, dep in frames:
            name = f"{t:.6f}.png"
            Image.fromarray(np.ascontiguousarray(rgb.astype(np.uint8))).save(os.path.join(dst, "rgb", name), compress_level=1)
            Image.fromarray(np.ascontiguousarray(dep.astype(np.uint16))).save(os.path.join(dst, "depth", name), compress_level=1)
            fr.write(f"{t:.6f} rgb/{name}\n")
            fd.write(f"{t:.6f} depth/{name}\n")
    if gt_src and os.path.exists(gt_src):
        shutil.copy(gt_src, os.path.join(dst, "groundtruth.txt"))


def image(m):
    dt = {"32FC1": ("<f4", 1), "32FC2": ("<f4", 2), "mono8": ("u1", 1), "16UC1": ("<u2", 1), "rgb8": ("u1", 3)}
    t, c = dt[m.encoding]
    a = np.frombuffer(bytes(m.data), dtype=t).reshape(m.height, m.width, c)
    return a[..., 0] if c == 1 else a


def stamp(h):
    return h.stamp.sec * 10**9 + h.stamp.nanosec


def read_topics(path, topics):
    """{topic: [(stamp_ns, decoded message)]} in log order."""
    out = {t: [] for t in topics}
    with open(path, "rb") as f:
        for _, ch, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=topics):
            out[ch.topic].append((stamp(m.header) if hasattr(m, "header") else 0, m))
    return out


def quat_R(x, y, z, w):
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rot_deg(R):
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2))))


def read_gt(path):
    gt = []
    for line in open(path):
        if line.startswith("#") or not line.strip():
            continue
        f = [float(v) for v in line.split()]
        M = np.eye(4)
        M[:3, :3] = quat_R(*f[4:8])
        M[:3, 3] = f[1:4]
        gt.append((f[0], M))
    return gt


def gt_pose(gt, t):
    return min(gt, key=lambda g: abs(g[0] - t))[1]


def gt_rel(gt, t0, t1):
    """cam1_from_cam0 of the ground truth (nearest stamps)."""
    return np.linalg.inv(gt_pose(gt, t1)) @ gt_pose(gt, t0)

# ----------------------------------------------------------------------------- running


class Runner:
    def __init__(self, binary, threads):
        self.bin = binary
        self.threads = threads

    def run(self, *args):
        r = subprocess.run([self.bin, *args], capture_output=True, text=True)
        if r.returncode not in (0, 3):
            raise RuntimeError(f"{' '.join(args)} failed:\n{r.stderr[-2000:]}")
        return r

    def import_tum(self, folder, out, K=None):
        k = []
        if K:
            k = ["--fx", str(K[0]), "--fy", str(K[1]), "--cx", str(K[2]), "--cy", str(K[3])]
        self.run("import", "tum", folder, "-o", out, *k)

    def process(self, log, out, extra):
        self.run("process", log, "-o", out, "--threads", str(self.threads), *extra)


def score_masks(out):
    """Per pair: (t0, t1, rigid fraction, first mask)."""
    d = read_topics(out, ["/rigidflow/rigidity", "/rigidflow/stats"])
    masks = [image(m) for _, m in d["/rigidflow/rigidity"]]
    st = [(stamp(m.header) * 1e-9, (m.stamp_next.sec * 10**9 + m.stamp_next.nanosec) * 1e-9) for _, m in d["/rigidflow/stats"]]
    return st, masks


def box_scores(mask, reg):
    res = {}
    k = mask.shape[1] / 640.0      # boxes are in 640x480 pixels
    for kind in ("moving", "static"):
        tot = hit = 0
        for box in reg[kind]:
            x0, y0, x1, y1 = (int(round(v * k)) for v in box)
            b = mask[y0:y1, x0:x1]
            tot += b.size
            hit += int((b < 128).sum()) if kind == "moving" else int((b >= 128).sum())
        res[kind] = hit / tot
    return res

# ----------------------------------------------------------------------------- image ops


def gauss_kernel(s):
    r = int(math.ceil(3 * s))
    x = np.arange(-r, r + 1)
    k = np.exp(-x * x / (2 * s * s))
    return k / k.sum()


def blur(img, s):
    a = img.astype(np.float64)
    k = gauss_kernel(s)
    r = len(k) // 2
    p = np.pad(a, ((r, r), (0, 0)) + ((0, 0),) * (a.ndim - 2), mode="edge")
    a = sum(k[i] * p[i:i + a.shape[0]] for i in range(len(k)))
    p = np.pad(a, ((0, 0), (r, r)) + ((0, 0),) * (a.ndim - 2), mode="edge")
    return sum(k[i] * p[:, i:i + a.shape[1]] for i in range(len(k)))


def to_u8(a):
    return np.clip(np.rint(a), 0, 255).astype(np.uint8)


def _fill(d, valid):
    """Invalid pixels take the value of the 2x2-block mean of valid ones at the finest
    pyramid level where their block has any (nearest-valid-neighbour-like, O(pixels))."""
    if valid.all() or not valid.any():
        return d
    h, w = d.shape
    H, W = h + h % 2, w + w % 2
    dp = np.zeros((H, W))
    vp = np.zeros((H, W), bool)
    dp[:h, :w] = np.where(valid, d, 0)
    vp[:h, :w] = valid
    s = dp.reshape(H // 2, 2, W // 2, 2).sum((1, 3))
    n = vp.reshape(H // 2, 2, W // 2, 2).sum((1, 3))
    dc = _fill(np.where(n > 0, s / np.maximum(n, 1), 0), n > 0)
    up = np.repeat(np.repeat(dc, 2, 0), 2, 1)[:h, :w]
    return np.where(valid, d, up)


def fill_depth(dep, far=None):
    """Fill invalid (0) depth from the nearest valid depth (pyramid fill); `far` (raw units)
    only if a frame has no valid depth at all."""
    d = dep.astype(np.float64)
    valid = d > 0
    if not valid.any() and far is not None:
        d[:] = far
    d = _fill(d, valid)
    return np.clip(np.rint(d), 0, 65535).astype(np.uint16)


SYNTH_STATS = {}  # filled by synth_colour_stats: mean/std per channel (0-255)


def colour_to_synth(seq_stats):
    def f(rgb, dep, i):
        a = rgb.astype(np.float64)
        m, s = seq_stats
        a = (a - m) / s * SYNTH_STATS["std"] + SYNTH_STATS["mean"]
        return to_u8(a), dep
    return f


def transforms():
    """name -> (per-frame transform(rgb, depth, index) or None, dict of options)."""
    def grey(rgb, dep, i):
        y = rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
        return to_u8(np.repeat(y[..., None], 3, axis=2)), dep

    def gamma(g):
        return lambda rgb, dep, i: (to_u8(255 * (rgb / 255.0) ** g), dep)

    def gblur(s):
        return lambda rgb, dep, i: (to_u8(blur(rgb, s)), dep)

    def sharpen(rgb, dep, i):
        return to_u8(rgb + 1.0 * (rgb - blur(rgb, 1.0))), dep

    def depth_scale(k):
        return lambda rgb, dep, i: (rgb, np.clip(np.rint(dep * k), 0, 65535).astype(np.uint16))

    return {
        "baseline": (None, {}),
        # motion size
        "identical pairs (i,i)": (None, {"identical": True}),
        "stride 2": (None, {"stride": 2}),
        "stride 4": (None, {"stride": 4}),
        # depth
        "depth holes filled (dilation)": (lambda rgb, dep, i: (rgb, fill_depth(dep, far=50000)), {}),
        "invalid depth -> 10 m": (lambda rgb, dep, i: (rgb, np.where(dep == 0, 50000, dep).astype(np.uint16)), {}),
        "depth x2 (scene scaled)": (depth_scale(2.0), {}),
        "depth x0.5 (scene scaled)": (depth_scale(0.5), {}),
        "depth x4 (scene scaled)": (depth_scale(4.0), {}),
        # colour
        "colour -> synth mean/std": ("colour_to_synth", {}),
        "greyscale": (grey, {}),
        "gamma 0.5 (brighter)": (gamma(0.5), {}),
        "gamma 2.0 (darker)": (gamma(2.0), {}),
        "exposure equalised (frame mean)": ("equalise", {}),
        # blur
        "blur sigma 1": (gblur(1.0), {}),
        "blur sigma 2": (gblur(2.0), {}),
        "sharpen (unsharp 1.0)": (sharpen, {}),
        # resolution
        "downscaled to 320x240": ("downscale", {}),
        # causal motion test: frame t+1 warped by the ground-truth rotation (rpy only)
        "rpy: GT rotation removed from frame t+1": ("derotate", {"derotate": 1.0}),
        "rpy: half the GT rotation removed": ("derotate", {"derotate": 0.5}),
        "rpy: GT rotation removed + depth x4": ("derotate", {"derotate": 1.0, "depth_scale": 4.0}),
        # combos
        "holes filled + colour->synth": ("fill+colour", {}),
    }


SECTIONS = {
    "motion": ["baseline", "identical pairs (i,i)", "stride 2", "stride 4"],
    "depth": ["depth holes filled (dilation)", "invalid depth -> 10 m", "depth x2 (scene scaled)", "depth x0.5 (scene scaled)", "depth x4 (scene scaled)"],
    "colour": ["colour -> synth mean/std", "greyscale", "gamma 0.5 (brighter)", "gamma 2.0 (darker)", "exposure equalised (frame mean)"],
    "blur": ["blur sigma 1", "blur sigma 2", "sharpen (unsharp 1.0)"],
    "res": ["downscaled to 320x240", "holes filled + colour->synth"],
    "derotate": ["rpy: GT rotation removed from frame t+1", "rpy: half the GT rotation removed", "rpy: GT rotation removed + depth x4"],
}


def axis_angle_power(R, f):
    """R^f (rotation about the same axis by f times the angle)."""
    a = math.radians(rot_deg(R))
    if a < 1e-9:
        return np.eye(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * math.sin(a))
    Kx = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    b = f * a
    return np.eye(3) + math.sin(b) * Kx + (1 - math.cos(b)) * Kx @ Kx


def derotate(rgb1, dep1, R, K):
    """Frame t+1 seen from a virtual camera at its own position with R removed
    (R = rotation part of cam1_from_cam0): colour bilinear, depth nearest and re-projected."""
    h, w = dep1.shape
    fx, fy, cx, cy = K
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    r = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
    q = r @ R.T
    x1 = fx * q[..., 0] / q[..., 2] + cx
    y1 = fy * q[..., 1] / q[..., 2] + cy
    inside = (x1 >= 0) & (x1 <= w - 1) & (y1 >= 0) & (y1 <= h - 1)
    col = bilinear(rgb1.astype(np.float64), np.clip(x1, 0, w - 1), np.clip(y1, 0, h - 1))
    col[~inside] = 0
    xi = np.clip(np.rint(x1).astype(int), 0, w - 1)
    yi = np.clip(np.rint(y1).astype(int), 0, h - 1)
    d1 = dep1[yi, xi].astype(np.float64)
    d = np.where(inside & (d1 > 0), d1 / q[..., 2], 0)
    return to_u8(col), np.clip(np.rint(d), 0, 65535).astype(np.uint16), inside


def build_variant(name, frames, K, gt=None):
    """Apply the named ablation to loaded frames: returns ([(t, rgb, depth)], K)."""
    fn, opt = transforms()[name]
    stride = opt.get("stride", 1)
    fr = frames[::stride]
    out = []
    if fn == "derotate":
        # f0, w1, f1, w2, ...: the pairs (f_i, w_{i+1}) are the derotated ones (even pairs)
        for i in range(len(fr) - 1):
            t0, rgb0, _, dep0 = fr[i]
            t1, rgb1, _, dep1 = fr[i + 1]
            R = gt_rel(gt, t0, t1)[:3, :3]
            c, d, _ = derotate(rgb1, dep1, axis_angle_power(R, opt["derotate"]), K)
            k = opt.get("depth_scale", 1.0)
            sc = lambda x: np.clip(np.rint(x * k), 0, 65535).astype(np.uint16)
            out.append((t0, rgb0, sc(dep0)))
            out.append((t0 + 0.010, c, sc(d)))
        return out, K
    if opt.get("identical"):
        # every frame twice (stamps 10 ms apart): pairs alternate (i,i) and (i,i+1)
        for t, rgb, _, dep in fr:
            out.append((t, rgb, dep))
            out.append((t + 0.010, rgb, dep))
        return out, K
    allrgb = np.stack([f[1] for f in fr]).astype(np.float64)
    seq = (allrgb.reshape(-1, 3).mean(0), allrgb.reshape(-1, 3).std(0))
    ref_mean = allrgb[0].reshape(-1, 3).mean(0)
    for i, (t, rgb, _, dep) in enumerate(fr):
        if fn is None:
            pass
        elif fn == "colour_to_synth":
            rgb, dep = colour_to_synth(seq)(rgb, dep, i)
        elif fn == "fill+colour":
            rgb, dep = colour_to_synth(seq)(rgb, dep, i)
            dep = fill_depth(dep, far=50000)
        elif fn == "equalise":
            m = rgb.reshape(-1, 3).mean(0)
            rgb = to_u8(rgb * (ref_mean / np.maximum(m, 1e-6)))
        elif fn == "downscale":
            h, w = rgb.shape[:2]
            rgb = np.asarray(Image.fromarray(rgb).resize((w // 2, h // 2), Image.BOX))
            dep = dep[::2, ::2]
        else:
            rgb, dep = fn(rgb, dep, i)
        out.append((t, rgb, dep))
    if fn == "downscale":
        K = (K[0] / 2, K[1] / 2, (K[2] + 0.5) / 2 - 0.5, (K[3] + 0.5) / 2 - 0.5)
    return out, K


def run_ablation(R, name, data, work, frames_n, gts):
    res = {}
    datasets = [("rpy", os.path.join(data, "tum-fr1-rpy"), FR1, frames_n),
                ("tumstatic", os.path.join(data, "tum-fr1-static"), FR1, None)]
    datasets += [(s, os.path.join(data, "jvosf-dynamic", s), JVOSF, None) for s in JVOSF_SCENES]
    regions = json.load(open(os.path.join(data, "jvosf-dynamic", "regions.json")))
    fn, opt = transforms()[name]
    slug = "".join(c if c.isalnum() else "_" for c in name)
    for key, src, K, n in datasets:
        if (key in JVOSF_SCENES and opt.get("stride", 1) > 1) or ("derotate" in opt and key not in gts):
            continue
        frames = load_tum(src, n)
        fr, K2 = build_variant(name, frames, K, gts.get(key))
        folder = os.path.join(work, "tum", f"{key}__{slug}")
        write_tum(folder, fr, os.path.join(src, "groundtruth.txt"))
        log = os.path.join(work, "logs", f"{key}__{slug}.mcap")
        out = os.path.join(work, "out", f"{key}__{slug}.raw.mcap")
        R.import_tum(folder, log, K2)
        R.process(log, out, RAW)
        st, masks = score_masks(out)
        rig = [float((m >= 128).mean()) for m in masks]
        if opt.get("identical") or "derotate" in opt:
            rig = rig[0::2]       # the (i, i) or (i, derotated i+1) pairs
            st = st[0::2]
            masks = masks[0::2]
        r = {"rigid": rig, "mean": float(np.mean(rig)), "min": float(np.min(rig))}
        if "derotate" in opt:
            true = [rot_deg(gt_rel(gts[key], frames[i][0], frames[i + 1][0])[:3, :3]) for i in range(len(rig))]
            r["rot_deg"] = [(1 - opt["derotate"]) * a for a in true]
            r["true_rot_deg"] = true
            # rigid fraction over the pixels the warped frame still covers
            ins = []
            for i, m in enumerate(masks):
                R = gt_rel(gts[key], frames[i][0], frames[i + 1][0])[:3, :3]
                inside = derotate(frames[i + 1][1], frames[i + 1][3], axis_angle_power(R, opt["derotate"]), K)[2]
                ins.append(float((m[inside] >= 128).mean()))
            r["rigid_inside"] = ins
            r["mean_inside"] = float(np.mean(ins))
        elif key in gts:
            r["rot_deg"] = [rot_deg(gt_rel(gts[key], a, b)[:3, :3]) for a, b in st]
            r["trans_mm"] = [1000 * float(np.linalg.norm(gt_rel(gts[key], a, b)[:3, 3])) for a, b in st]
        if key in JVOSF_SCENES:
            r.update(box_scores(masks[0], regions[key]))
        if key == "rpy" and name == "baseline":
            # false-moving rate at invalid vs valid depth pixels (frame t of each pair)
            dep = [f[3] for f in frames]
            inv_m, val_m = [], []
            for m, d in zip(masks, dep):
                inv_m.append(float((m[d == 0] < 128).mean()) if (d == 0).any() else float("nan"))
                val_m.append(float((m[d > 0] < 128).mean()))
            r["moving_at_invalid_depth"] = float(np.nanmean(inv_m))
            r["moving_at_valid_depth"] = float(np.mean(val_m))
        res[key] = r
        shutil.rmtree(folder)
        os.remove(log)
        if name not in ("baseline",):
            os.remove(out)
    return res

# ----------------------------------------------------------------------------- synth


def synth_log(R, work, preset, seed, frames=16, w=320, h=240, extra=()):
    tag = f"synth_{preset}_{seed}_{w}x{h}" + "".join(e.strip("-").replace(" ", "") for e in extra)
    path = os.path.join(work, "logs", tag + ".mcap")
    if not os.path.exists(path):
        R.run("synth", "--preset", preset, "--seed", str(seed), "--frames", str(frames),
              "--width", str(w), "--height", str(h), "-o", path, *extra)
    return path


def synth_frames(path):
    d = read_topics(path, ["/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw",
                           "/gt/rigidity", "/gt/camera_motion", "/camera/color/camera_info"])
    col = [(s, image(m)) for s, m in d["/camera/color/image_raw"]]
    dep = {s: image(m) for s, m in d["/camera/aligned_depth_to_color/image_raw"]}
    rig = {s: image(m) for s, m in d["/gt/rigidity"]}
    mot = {}
    for s, m in d["/gt/camera_motion"]:
        tr = m.transform
        M = np.eye(4)
        M[:3, :3] = quat_R(tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w)
        M[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
        mot[s] = M
    k = d["/camera/color/camera_info"][0][1].k
    return col, dep, rig, mot, (k[0], k[4], k[2], k[5])


def synth_colour_stats(R, work):
    px = []
    for preset in ("low", "mid", "high"):
        col = synth_frames(synth_log(R, work, preset, 5))[0]
        px.append(np.stack([c for _, c in col]).reshape(-1, 3).astype(np.float64))
    px = np.concatenate(px)
    SYNTH_STATS["mean"] = px.mean(0)
    SYNTH_STATS["std"] = px.std(0)


def synth_raw_static_recall(R, work, path, tag):
    """Network raw mask on a synth log: rigid fraction over the ground-truth static pixels."""
    out = os.path.join(work, "out", tag + ".raw.mcap")
    R.process(path, out, RAW)
    st, masks = score_masks(out)
    col, dep, rig, mot, K = synth_frames(path)
    res = {"static_rigid": [], "rot_deg": [], "gt_rigid_frac": []}
    for (t0, _), m in zip(st, masks):
        s = int(round(t0 * 1e9))
        s = min(rig, key=lambda k: abs(k - s))
        g = rig[s] >= 128
        res["static_rigid"].append(float((m[g] >= 128).mean()))
        res["gt_rigid_frac"].append(float(g.mean()))
        sm = min(mot, key=lambda k: abs(k - s))
        res["rot_deg"].append(rot_deg(mot[sm][:3, :3]))
    os.remove(out)
    res["mean"] = float(np.mean(res["static_rigid"]))
    res["min"] = float(np.min(res["static_rigid"]))
    return res


def synth_section(R, work, data):
    """Raw mask on synth (static-pixel recall): clean, structured-light noise, TUM holes
    transplanted, larger motion (lower fps), 640x480."""
    out = {}
    rpy = load_tum(os.path.join(data, "tum-fr1-rpy"), 16)
    for label, extra, w, h in [("synth low 320x240", (), 320, 240),
                               ("synth low 640x480", (), 640, 480),
                               ("synth low --depth-noise", ("--depth-noise",), 320, 240),
                               ("synth low fps 15 (2x motion)", ("--fps", "15"), 320, 240),
                               ("synth low fps 7.5 (4x motion)", ("--fps", "7.5"), 320, 240),
                               ("synth low fps 3 (10x motion)", ("--fps", "3"), 320, 240)]:
        vals = []
        for seed in (5, 6):
            p = synth_log(R, work, "low", seed, 16, w, h, extra)
            vals.append(synth_raw_static_recall(R, work, p, f"s{seed}_{len(out)}"))
        out[label] = merge(vals)
    # TUM hole masks (and import round trip) on synth frames
    for label, holes in [("synth low via TUM import (control)", False), ("synth low + TUM fr1 hole masks", True)]:
        vals = []
        for seed in (5, 6):
            p = synth_log(R, work, "low", seed)
            col, dep, rig, mot, K = synth_frames(p)
            fr = []
            for i, (s, c) in enumerate(col):
                d = dep[s].astype(np.float64)
                if holes:
                    hole = np.asarray(Image.fromarray((rpy[i][3] == 0).astype(np.uint8) * 255).resize((c.shape[1], c.shape[0]), Image.NEAREST)) > 0
                    d = np.where(hole, 0, d)
                fr.append((s * 1e-9, c, np.clip(np.rint(d * 5000), 0, 65535).astype(np.uint16)))
            folder = os.path.join(work, "tum", f"synthexp_{seed}_{holes}")
            write_tum(folder, fr)
            log = os.path.join(work, "logs", f"synthexp_{seed}_{holes}.mcap")
            R.import_tum(folder, log, K)
            shutil.rmtree(folder)
            # score against the original log's ground truth
            o = os.path.join(work, "out", f"synthexp_{seed}_{holes}.raw.mcap")
            R.process(log, o, RAW)
            st, masks = score_masks(o)
            ss = []
            for (t0, _), m in zip(st, masks):
                s = min(rig, key=lambda k: abs(k - int(round(t0 * 1e9))))
                ss.append(float((m[rig[s] >= 128] >= 128).mean()))
            vals.append({"static_rigid": ss, "mean": float(np.mean(ss)), "min": float(np.min(ss))})
            os.remove(o)
            os.remove(log)
        out[label] = merge(vals)
    return out


def merge(vals):
    m = {k: sum((v[k] for v in vals), []) for k in vals[0] if isinstance(vals[0][k], list)}
    m["mean"] = float(np.mean(m["static_rigid"]))
    m["min"] = float(np.min(m["static_rigid"]))
    return m

# ----------------------------------------------------------------------------- flow


def read_flo(p):
    with open(p, "rb") as f:
        assert f.read(4) == b"PIEH"
        w, h = np.frombuffer(f.read(8), "<i4")
        return np.frombuffer(f.read(), "<f4").reshape(h, w, 2)


def bilinear(img, x, y):
    h, w = img.shape[:2]
    x0 = np.clip(np.floor(x).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, h - 2)
    ax = (x - x0)[..., None]
    ay = (y - y0)[..., None]
    return ((1 - ay) * ((1 - ax) * img[y0, x0] + ax * img[y0, x0 + 1]) +
            ay * ((1 - ax) * img[y0 + 1, x0] + ax * img[y0 + 1, x0 + 1]))


def fb_error(fw, bw):
    h, w = fw.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y = u + fw[..., 0], v + fw[..., 1]
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    e = np.linalg.norm(fw + bilinear(bw, x, y), axis=2)
    return e[inside]


def dist(e):
    e = np.asarray(e)
    return {"median": float(np.median(e)), "p90": float(np.percentile(e, 90)),
            ">0.75px": float((e > 0.75).mean()), ">2px": float((e > 2).mean()), "n": int(e.size)}


def flow_section(R, work, data, n_pairs=30):
    res = {}
    tmp = os.path.join(work, "flowtmp")
    os.makedirs(tmp, exist_ok=True)

    def fb(pairs, preset):
        errs = []
        for a, b in pairs:
            pa, pb = os.path.join(tmp, "a.png"), os.path.join(tmp, "b.png")
            Image.fromarray(a).save(pa)
            Image.fromarray(b).save(pb)
            R.run("flow", pa, pb, "-o", os.path.join(tmp, "f.flo"), "--backward", os.path.join(tmp, "b.flo"), "--preset", preset)
            errs.append(fb_error(read_flo(os.path.join(tmp, "f.flo")), read_flo(os.path.join(tmp, "b.flo"))))
        return dist(np.concatenate(errs))

    rpy = load_tum(os.path.join(data, "tum-fr1-rpy"), n_pairs + 1)
    real = [(rpy[i][1], rpy[i + 1][1]) for i in range(n_pairs)]
    syn = []
    for seed in (5, 6):
        col = synth_frames(synth_log(R, work, "low", seed, 16, 640, 480))[0]
        syn += [(col[i][1], col[i + 1][1]) for i in range(len(col) - 1)]
    for preset in ("fast", "medium"):
        res[f"FB error, TUM rpy 640x480, {preset}"] = fb(real, preset)
        res[f"FB error, synth low 640x480, {preset}"] = fb(syn, preset)
    shutil.rmtree(tmp)
    # |optical - ego| with --rigidity none (every pixel treated as rigid)
    def residual(log, static_of=None):
        o = os.path.join(work, "out", "resid.mcap")
        R.process(log, o, ["--rigidity", "none"])
        d = read_topics(o, ["/rigidflow/optical_flow", "/rigidflow/ego_flow"])
        rr = []
        for (s, fo), (_, fe) in zip(d["/rigidflow/optical_flow"], d["/rigidflow/ego_flow"]):
            r = np.linalg.norm(image(fo) - image(fe), axis=2)
            ok = np.isfinite(r)
            if static_of is not None:
                g = static_of[min(static_of, key=lambda k: abs(k - s))] >= 128
                ok &= g
            rr.append(r[ok])
        os.remove(o)
        return dist(np.concatenate(rr))
    rpy_log = os.path.join(work, "logs", "rpy_resid.mcap")
    write_tum(os.path.join(work, "tum", "rpy_resid"), [(f[0], f[1], f[3]) for f in load_tum(os.path.join(data, "tum-fr1-rpy"), n_pairs + 1)])
    R.import_tum(os.path.join(work, "tum", "rpy_resid"), rpy_log, FR1)
    shutil.rmtree(os.path.join(work, "tum", "rpy_resid"))
    res["|OF-ego| refine-only, TUM rpy (all finite px)"] = residual(rpy_log)
    res["|OF-ego| refine-only, TUM fr1 static"] = residual(os.path.join(work, "logs", "tumstatic_src.mcap"))
    for w, h in ((320, 240), (640, 480)):
        rr = []
        p = synth_log(R, work, "low", 5, 16, w, h)
        res[f"|OF-ego| refine-only, synth low {w}x{h} (gt static px)"] = residual(p, synth_frames(p)[2])
    return res

# ----------------------------------------------------------------------------- pose


def pose_section(R, work, data, n):
    gt = read_gt(os.path.join(data, "tum-fr1-rpy", "groundtruth.txt"))
    fr = load_tum(os.path.join(data, "tum-fr1-rpy"), n)
    logs = {}
    for k in (1, 4):
        logs[k] = os.path.join(work, "logs", f"rpy_pose_{k}.mcap")
        folder = os.path.join(work, "tum", "rpy_pose")
        write_tum(folder, [(f[0], f[1], np.clip(f[3].astype(np.float64) * k, 0, 65535).astype(np.uint16)) for f in fr])
        R.import_tum(folder, logs[k], FR1)
        shutil.rmtree(folder)
    res = {}
    for label, extra, k in (("RTN pose (--pose rtn)", ["--pose", "rtn"], 1), ("RTN pose, depth x4", ["--pose", "rtn"], 4),
                            ("default (refine + alignment)", [], 1), ("refine only (--rigidity none)", ["--rigidity", "none"], 1)):
        log = logs[k]
        o = os.path.join(work, "out", "pose.mcap")
        R.process(log, o, extra)
        d = read_topics(o, ["/rigidflow/camera_motion", "/rigidflow/stats", "/rigidflow/rigidity"])
        et, er, rt, rp = [], [], [], []
        for (_, cm), (_, s) in zip(d["/rigidflow/camera_motion"], d["/rigidflow/stats"]):
            tr = cm.transform
            M = np.eye(4)
            M[:3, :3] = quat_R(tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w)
            M[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
            T = gt_rel(gt, stamp(s.header) * 1e-9, (s.stamp_next.sec * 10**9 + s.stamp_next.nanosec) * 1e-9)
            E = np.linalg.inv(T) @ M
            if k != 1:
                E = np.linalg.inv(T) @ np.diag([1, 1, 1, 1.0]) @ M
                E[:3, 3] = T[:3, 3] - M[:3, 3] / k    # translation of the scaled scene, back to metres
            et.append(1000 * float(np.linalg.norm(E[:3, 3])))
            er.append(rot_deg(E[:3, :3]))
            rt.append(rot_deg(T[:3, :3]))
            rp.append(rot_deg(M[:3, :3]))
        rig = [float((image(m) >= 128).mean()) for _, m in d["/rigidflow/rigidity"]]
        res[label] = {"rpe_t_mm": float(np.mean(et)), "rpe_r_deg": float(np.mean(er)),
                      "true_rot_deg_mean": float(np.mean(rt)), "pred_rot_deg_mean": float(np.mean(rp)),
                      "pred_over_true_rot": float(np.median(np.array(rp) / np.maximum(rt, 1e-9))),
                      "rigid_mean": float(np.mean(rig)), "per_pair_true_rot": rt, "per_pair_pred_rot": rp}
        os.remove(o)
    for log in logs.values():
        os.remove(log)
    # synth: RTN's rotation vs truth
    vals_t, vals_p = [], []
    for seed in (5, 6):
        p = synth_log(R, work, "low", seed)
        o = os.path.join(work, "out", "pose_s.mcap")
        R.process(p, o, ["--pose", "rtn"])
        mot = synth_frames(p)[3]
        d = read_topics(o, ["/rigidflow/camera_motion"])
        for s, cm in d["/rigidflow/camera_motion"]:
            tr = cm.transform
            vals_p.append(rot_deg(quat_R(tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w)))
            vals_t.append(rot_deg(mot[min(mot, key=lambda k: abs(k - s))][:3, :3]))
        os.remove(o)
    res["synth low RTN pose"] = {"true_rot_deg_mean": float(np.mean(vals_t)), "pred_rot_deg_mean": float(np.mean(vals_p)),
                                 "pred_over_true_rot": float(np.median(np.array(vals_p) / np.maximum(vals_t, 1e-9)))}
    return res

# ----------------------------------------------------------------------------- stats


def data_stats(R, work, data, n):
    rpy = load_tum(os.path.join(data, "tum-fr1-rpy"), n)
    st = load_tum(os.path.join(data, "tum-fr1-static"))
    res = {}
    for key, fr in (("TUM rpy", rpy), ("TUM fr1 static", st)):
        px = np.stack([f[1] for f in fr]).reshape(-1, 3).astype(np.float64)
        dep = np.stack([f[3] for f in fr]).astype(np.float64) / 5000
        means = np.stack([f[1].reshape(-1, 3).mean(0) for f in fr])
        res[key] = {"rgb_mean": px.mean(0).tolist(), "rgb_std": px.std(0).tolist(),
                    "invalid_depth_frac": float((dep == 0).mean()),
                    "depth_median_m": float(np.median(dep[dep > 0])), "depth_p10_p90_m": np.percentile(dep[dep > 0], [10, 90]).tolist(),
                    "mean_abs_dmean_consecutive": float(np.abs(np.diff(means.mean(1))).mean())}
    for s in JVOSF_SCENES:
        fr = load_tum(os.path.join(data, "jvosf-dynamic", s))
        res[f"jvosf {s}"] = {"invalid_depth_frac": float(np.mean([(f[3] == 0).mean() for f in fr]))}
    for label, extra in (("synth low/mid/high", ()), ("synth low --depth-noise", ("--depth-noise",))):
        px, dd, means = [], [], []
        for preset in (("low", "mid", "high") if not extra else ("low",)):
            col, dep, *_ = synth_frames(synth_log(R, work, preset, 5, extra=extra))
            px.append(np.stack([c for _, c in col]).reshape(-1, 3).astype(np.float64))
            dd.append(np.stack(list(dep.values())).astype(np.float64))
            means += [c.reshape(-1, 3).mean() for _, c in col]
        px = np.concatenate(px)
        dd = np.concatenate([d.ravel() for d in dd])
        mv, stt = [], []
        for preset in (("low", "mid", "high") if not extra else ("low",)):
            _, dep, rig, *_ = synth_frames(synth_log(R, work, preset, 5, extra=extra))
            for s_, g in rig.items():
                d = dep[min(dep, key=lambda q: abs(q - s_))]
                mv.append(d[(g < 128) & (d > 0)])
                stt.append(d[(g >= 128) & (d > 0)])
        res[label + " moving px"] = {"depth_median_m": float(np.median(np.concatenate(mv)))}
        res[label + " static px"] = {"depth_median_m": float(np.median(np.concatenate(stt)))}
        res[label] = {"rgb_mean": px.mean(0).tolist(), "rgb_std": px.std(0).tolist(),
                      "invalid_depth_frac": float((dd <= 0).mean()), "depth_median_m": float(np.median(dd[dd > 0])),
                      "depth_p10_p90_m": np.percentile(dd[dd > 0], [10, 90]).tolist(),
                      "mean_abs_dmean_consecutive": float(np.abs(np.diff(means)).mean())}
    return res

# ----------------------------------------------------------------------------- report


def fmt(x, p=3):
    return "—" if x is None else f"{x:.{p}f}"


def report(res):
    lines = ["| ablation | rpy mean | rpy worst | fr1-static mean | jvosf static box (people/door/robot) | jvosf moving box |",
             "| --- | --- | --- | --- | --- | --- |"]
    for name, r in res.get("ablations", {}).items():
        if "rpy" not in r or "tumstatic" not in r:
            lines.append(f"| {name} | {fmt(r['rpy']['mean'])} | {fmt(r['rpy']['min'])} | — | — | — |")
            continue
        st = "/".join(fmt(r[s]["static"], 2) for s in JVOSF_SCENES if s in r) or "—"
        mv = "/".join(fmt(r[s]["moving"], 2) for s in JVOSF_SCENES if s in r) or "—"
        lines.append(f"| {name} | {fmt(r['rpy']['mean'])} | {fmt(r['rpy']['min'])} | {fmt(r['tumstatic']['mean'])} | {st} | {mv} |")
    if "synth" in res:
        lines += ["", "| synth log (raw mask) | static-pixel rigid mean | worst |", "| --- | --- | --- |"]
        for k, v in res["synth"].items():
            lines.append(f"| {k} | {fmt(v['mean'])} | {fmt(v['min'])} |")
    # motion-size bins over rpy pairs of strides 1, 2, 4
    rot, rig = [], []
    for name in ("baseline", "stride 2", "stride 4"):
        r = res.get("ablations", {}).get(name)
        if r and "rot_deg" in r["rpy"]:
            rot += r["rpy"]["rot_deg"]
            rig += r["rpy"]["rigid"]
    if rot:
        rot, rig = np.array(rot), np.array(rig)
        lines += ["", "| true rotation per pair (°) | pairs | raw rigid mean | min |", "| --- | --- | --- | --- |"]
        for lo, hi in ((0, 1), (1, 2), (2, 3), (3, 4), (4, 6), (6, 9), (9, 20)):
            sel = (rot >= lo) & (rot < hi)
            if sel.any():
                lines.append(f"| {lo}-{hi} | {int(sel.sum())} | {rig[sel].mean():.3f} | {rig[sel].min():.3f} |")
        rk = lambda a: np.argsort(np.argsort(a))
        lines.append(f"\nPearson r(rot, rigid) = {np.corrcoef(rot, rig)[0, 1]:.2f}, Spearman = {np.corrcoef(rk(rot), rk(rig))[0, 1]:.2f} (n = {len(rot)})")
        res["motion_bins_corr"] = {"pearson": float(np.corrcoef(rot, rig)[0, 1]), "spearman": float(np.corrcoef(rk(rot), rk(rig))[0, 1])}
    if "synth" in res:
        rot = np.concatenate([res["synth"][k]["rot_deg"] for k in res["synth"] if "rot_deg" in res["synth"][k]])
        rig = np.concatenate([res["synth"][k]["static_rigid"] for k in res["synth"] if "rot_deg" in res["synth"][k]])
        lines += ["", "| synth true rotation per pair (°) | pairs | static-pixel rigid mean |", "| --- | --- | --- |"]
        for lo, hi in ((0, 1), (1, 2), (2, 3), (3, 4), (4, 6), (6, 9), (9, 20)):
            sel = (rot >= lo) & (rot < hi)
            if sel.any():
                lines.append(f"| {lo}-{hi} | {int(sel.sum())} | {rig[sel].mean():.3f} |")
    if "flow" in res:
        lines += ["", "| flow error | median px | p90 px | >0.75 px | >2 px |", "| --- | --- | --- | --- | --- |"]
        for k, v in res["flow"].items():
            lines.append(f"| {k} | {v['median']:.3f} | {v['p90']:.3f} | {v['>0.75px']:.3f} | {v['>2px']:.3f} |")
    if "pose" in res:
        lines += ["", "| pose on rpy | RPE t mm | RPE r ° | true rot ° | predicted rot ° | median pred/true |", "| --- | --- | --- | --- | --- | --- |"]
        for k, v in res["pose"].items():
            lines.append(f"| {k} | {fmt(v.get('rpe_t_mm'), 1) if 'rpe_t_mm' in v else '—'} | {fmt(v.get('rpe_r_deg'), 2) if 'rpe_r_deg' in v else '—'} | "
                         f"{v['true_rot_deg_mean']:.2f} | {v['pred_rot_deg_mean']:.2f} | {v['pred_over_true_rot']:.2f} |")
    if "stats" in res:
        lines += ["", "| data | RGB mean | RGB std | invalid depth | depth median (p10-p90) m | mean |Δ frame mean| |", "| --- | --- | --- | --- | --- | --- |"]
        for k, v in res["stats"].items():
            if "rgb_mean" in v:
                lines.append(f"| {k} | {' '.join(f'{x:.0f}' for x in v['rgb_mean'])} | {' '.join(f'{x:.0f}' for x in v['rgb_std'])} | "
                             f"{v['invalid_depth_frac']:.3f} | {v['depth_median_m']:.2f} ({v['depth_p10_p90_m'][0]:.2f}-{v['depth_p10_p90_m'][1]:.2f}) | {v['mean_abs_dmean_consecutive']:.2f} |")
            elif "invalid_depth_frac" in v:
                lines.append(f"| {k} | | | {v['invalid_depth_frac']:.3f} | | |")
            else:
                lines.append(f"| {k} | | | | {v['depth_median_m']:.2f} | |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rigidflow", required=True)
    ap.add_argument("--data", default=os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data"))
    ap.add_argument("--work", default=os.path.join(os.path.dirname(__file__), "..", "target", "ablations"))
    ap.add_argument("--frames", type=int, default=60, help="TUM rpy frames used")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sections", default="all")
    ap.add_argument("--force", action="store_true")
    a = ap.parse_args()
    for d in ("tum", "logs", "out"):
        os.makedirs(os.path.join(a.work, d), exist_ok=True)
    R = Runner(a.rigidflow, a.threads)
    rpath = os.path.join(a.work, "results.json")
    res = json.load(open(rpath)) if os.path.exists(rpath) and not a.force else {}
    secs = set(a.sections.split(",")) if a.sections != "all" else set(SECTIONS) | {"synth", "flow", "pose", "stats"}
    gts = {"rpy": read_gt(os.path.join(a.data, "tum-fr1-rpy", "groundtruth.txt"))}
    synth_colour_stats(R, a.work)

    def save():
        json.dump(res, open(rpath, "w"), indent=1)
    if "stats" in secs and "stats" not in res:
        res["stats"] = data_stats(R, a.work, a.data, a.frames)
        save()
    for sec, names in SECTIONS.items():
        if sec not in secs:
            continue
        for name in names:
            if name in res.get("ablations", {}):
                continue
            print(f"[ablation] {name}", file=sys.stderr, flush=True)
            res.setdefault("ablations", {})[name] = run_ablation(R, name, a.data, a.work, a.frames, gts)
            save()
    if "synth" in secs and "synth" not in res:
        res["synth"] = synth_section(R, a.work, a.data)
        save()
    if "flow" in secs and "flow" not in res:
        ts = os.path.join(a.work, "logs", "tumstatic_src.mcap")
        R.import_tum(os.path.join(a.data, "tum-fr1-static"), ts, FR1)
        res["flow"] = flow_section(R, a.work, a.data)
        save()
    if "pose" in secs and "pose" not in res:
        res["pose"] = pose_section(R, a.work, a.data, a.frames)
        save()
    print(report(res))
    save()


if __name__ == "__main__":
    main()
