#!/usr/bin/env python3
"""Benchmark rigidflow's DIS optical flow against OpenCV's DISOpticalFlow.

For real images warped by known analytic motions (and, optionally, frame pairs with
ground-truth flow from a synthetic MCAP log), runs OpenCV's DIS and rigidflow's
`flow` command for each preset, single-threaded and with the default thread count, and
prints per preset: endpoint error (EPE) against the true flow and median run time.

    python3 scripts/bench_flow_vs_opencv.py [--rigidflow target/release/rigidflow]
        [--runs 15] [--rounds 3] [--presets ultrafast,fast,medium] [--threads 1,default]
        [--synthetic LOG.mcap] [--keep DIR]

Needs Python 3.11. On first use it creates a virtual environment in
target/flow-bench-venv, installs numpy and opencv-python-headless there (plus mcap,
zstandard and lz4 when --synthetic is given) and re-runs itself inside it.

rigidflow is run as `RIGIDFLOW flow IMG0 IMG1 -o OUT.flo --preset P --bench N`, which must
print `median_ms=<number>` on its own line; its thread count is set with
RAYON_NUM_THREADS. Both tools get the same lossless PNG frames, and both timings include
the grayscale conversion (OpenCV: cvtColor + calc; rigidflow: its whole compute).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import venv
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
VENV = REPO / "target" / "flow-bench-venv"
BASE_PACKAGES = ["numpy", "opencv-python-headless"]
MCAP_PACKAGES = ["mcap", "zstandard", "lz4"]
PRESETS = ("ultrafast", "fast", "medium")


# ----------------------------------------------------------------------------- venv
def venv_python() -> Path:
    return VENV / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def in_venv() -> bool:
    return Path(sys.prefix).resolve() == VENV.resolve()


def missing(python: Path, module: str) -> bool:
    """Whether the venv's `python` cannot import `module` (checked in-process once this
    script runs inside the venv; the venv's python may be a symlink to this one)."""
    if in_venv():
        import importlib.util

        return importlib.util.find_spec(module) is None
    return subprocess.run([str(python), "-c", f"import {module}"],
                          capture_output=True).returncode != 0


def ensure_venv(need_mcap: bool) -> None:
    """Creates the venv and installs what is missing there, then re-executes inside it."""
    python = venv_python()
    if not python.exists():
        print(f"creating {VENV}", file=sys.stderr)
        venv.EnvBuilder(with_pip=True).create(VENV)
    wanted = list(zip(["numpy", "cv2"], BASE_PACKAGES))
    if need_mcap:
        wanted += list(zip(["mcap", "zstandard", "lz4"], MCAP_PACKAGES))
    to_install = [pkg for mod, pkg in wanted if missing(python, mod)]
    if to_install:
        print(f"installing {' '.join(to_install)} into {VENV}", file=sys.stderr)
        subprocess.run([str(python), "-m", "pip", "install", "-q", *to_install], check=True)
    if not in_venv():
        os.execv(str(python), [str(python), str(Path(__file__).resolve()), *sys.argv[1:]])


# ------------------------------------------------------------------- scene building
def forward_motion(np, kind: str, w: int, h: int):
    """The forward map G of a motion: pixel p of frame 0 is at G(p) in frame 1."""
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    if kind == "affine+wave":
        angle, zoom, tx, ty, amp, lam = 1.5, 1.02, 4.5, -2.0, 2.5, 0.35 * max(w, h)
    elif kind == "large":
        angle, zoom, tx, ty, amp, lam = -2.0, 0.98, 22.0, 9.0, 1.5, 0.5 * max(w, h)
    else:
        raise ValueError(kind)
    a = np.deg2rad(angle)
    c, s = np.cos(a), np.sin(a)

    def g(x, y):
        dx, dy = x - cx, y - cy
        gx = cx + zoom * (c * dx - s * dy) + tx + amp * np.sin(2 * np.pi * y / lam + 0.3)
        gy = cy + zoom * (s * dx + c * dy) + ty + amp * np.sin(2 * np.pi * x / lam + 1.1)
        return gx, gy

    return g


def warp_pair(np, cv2, frame0, kind: str):
    """Frame 1 = frame 0 seen through the motion, and the true forward flow of frame 0."""
    h, w = frame0.shape[:2]
    g = forward_motion(np, kind, w, h)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    gx, gy = g(xs, ys)
    gt = np.dstack([gx - xs, gy - ys]).astype(np.float32)
    # Invert G per frame-1 pixel by fixed-point iteration: p <- p - (G(p) - q).
    px, py = xs.copy(), ys.copy()
    for _ in range(40):
        fx, fy = g(px, py)
        px -= fx - xs
        py -= fy - ys
    frame1 = cv2.remap(frame0, px.astype(np.float32), py.astype(np.float32),
                       interpolation=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT_101)
    return frame1, gt


def valid_mask(np, gt):
    """Pixels of frame 0 whose true position in frame 1 is inside the image."""
    h, w = gt.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    tx, ty = xs + gt[..., 0], ys + gt[..., 1]
    return (tx >= 0) & (ty >= 0) & (tx <= w - 1) & (ty <= h - 1) & np.isfinite(gt).all(axis=2)


def epe(np, flow, gt, mask) -> float:
    d = np.sqrt(((flow - gt) ** 2).sum(axis=2))
    return float(d[mask].mean())


# ------------------------------------------------------------------ synthetic logs
def cdr_reader(buf: bytes):
    """Minimal little-endian CDR reader (after the 4-byte encapsulation header)."""
    import struct

    if buf[1] != 1:
        raise ValueError("only little-endian CDR is supported")
    data = memoryview(buf)[4:]
    pos = 0

    def align(n):
        nonlocal pos
        pos = (pos + n - 1) // n * n

    def u32():
        nonlocal pos
        align(4)
        (v,) = struct.unpack_from("<I", data, pos)
        pos += 4
        return v

    def u8():
        nonlocal pos
        v = data[pos]
        pos += 1
        return v

    def string():
        nonlocal pos
        n = u32()
        s = bytes(data[pos:pos + n]).rstrip(b"\0").decode()
        pos += n
        return s

    def blob():
        nonlocal pos
        n = u32()
        b = bytes(data[pos:pos + n])
        pos += n
        return b

    return u32, u8, string, blob


def decode_image(np, cv2, schema: str, payload: bytes):
    """sensor_msgs/Image or CompressedImage → (stamp_ns, array, encoding)."""
    u32, u8, string, blob = cdr_reader(payload)
    sec, nsec = u32(), u32()
    string()  # frame_id
    stamp = sec * 1_000_000_000 + nsec
    if schema.endswith("CompressedImage"):
        string()  # format
        img = cv2.imdecode(np.frombuffer(blob(), np.uint8), cv2.IMREAD_COLOR)
        return stamp, img, "bgr8"
    height, width = u32(), u32()
    encoding = string()
    u8()  # is_bigendian
    step = u32()
    raw = np.frombuffer(blob(), np.uint8)
    rows = raw[: height * step].reshape(height, step)
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "32FC2": 8}
    if encoding not in channels:
        return stamp, None, encoding
    n = channels[encoding]
    pix = rows[:, : width * n]
    if encoding == "32FC2":
        return stamp, pix.copy().view("<f4").reshape(height, width, 2), encoding
    img = pix.reshape(height, width, n) if n > 1 else pix.reshape(height, width)
    conv = {"rgb8": cv2.COLOR_RGB2BGR, "rgba8": cv2.COLOR_RGBA2BGR,
            "bgra8": cv2.COLOR_BGRA2BGR, "mono8": cv2.COLOR_GRAY2BGR}
    return stamp, (cv2.cvtColor(img, conv[encoding]) if encoding in conv else img.copy()), encoding


def synthetic_pairs(np, cv2, path: Path, max_pairs: int):
    """(name, frame0, frame1, gt) for the first pairs of a log with /gt/optical_flow."""
    from mcap.reader import make_reader

    frames: dict[str, list] = {}
    flows = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema is None or not schema.name.startswith("sensor_msgs/msg/"):
                continue
            if not schema.name.endswith("Image"):
                continue
            topic = channel.topic
            if topic == "/gt/optical_flow":
                stamp, flow, _ = decode_image(np, cv2, schema.name, message.data)
                flows[stamp] = flow
            elif not topic.startswith(("/gt/", "/rigidflow/")):
                stamp, img, enc = decode_image(np, cv2, schema.name, message.data)
                if img is not None and enc != "32FC2" and img.ndim == 3:
                    frames.setdefault(topic, []).append((stamp, img))
    if not frames or not flows:
        raise SystemExit(f"{path}: no colour images or no /gt/optical_flow")
    topic = max(frames, key=lambda t: len(frames[t]))
    seq = sorted(frames[topic], key=lambda x: x[0])
    pairs = []
    for (s0, f0), (_, f1) in zip(seq, seq[1:]):
        if s0 in flows and len(pairs) < max_pairs:
            pairs.append((f"{path.stem}@{s0}", f0, f1, flows[s0].astype(np.float32)))
    if not pairs:
        raise SystemExit(f"{path}: no colour pair has ground-truth flow")
    return pairs


# ---------------------------------------------------------------------- flow runs
def read_flo(np, path: Path):
    raw = path.read_bytes()
    tag = np.frombuffer(raw[:4], "<f4")[0]
    if tag != 202021.25:
        raise ValueError(f"{path}: bad .flo tag {tag}")
    w, h = np.frombuffer(raw[4:12], "<i4")
    return np.frombuffer(raw[12:], "<f4").reshape(h, w, 2)


def run_opencv(np, cv2, img0, img1, preset: str, threads: int | None, runs: int):
    import time

    cv2.setNumThreads(threads if threads is not None else -1)
    code = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
            "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
            "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}[preset]
    dis = cv2.DISOpticalFlow_create(code)

    def once():
        g0 = cv2.cvtColor(img0, cv2.COLOR_BGR2GRAY)
        g1 = cv2.cvtColor(img1, cv2.COLOR_BGR2GRAY)
        return dis.calc(g0, g1, None)

    flow = once()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        flow = once()
        times.append((time.perf_counter() - t) * 1e3)
    return flow, float(np.median(times))


def run_rigidflow(np, exe: Path, p0: Path, p1: Path, out: Path, preset: str,
                  threads: int | None, runs: int):
    env = dict(os.environ)
    env.pop("RAYON_NUM_THREADS", None)
    if threads is not None:
        env["RAYON_NUM_THREADS"] = str(threads)
    cmd = [str(exe), "flow", str(p0), str(p1), "-o", str(out), "--preset", preset,
           "--bench", str(runs)]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stderr}")
    median = [ln for ln in res.stdout.splitlines() if ln.startswith("median_ms=")]
    if not median:
        raise SystemExit(f"{' '.join(cmd)} printed no median_ms= line:\n{res.stdout}")
    return read_flo(np, out), float(median[-1].split("=", 1)[1])


# ------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rigidflow", type=Path, default=REPO / "target/release/rigidflow",
                    help="the rigidflow binary (default: target/release/rigidflow)")
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data",
                    help="the shared data folder (default: ../shared/data)")
    ap.add_argument("--images", default="redwood-static/color/00000.jpg,"
                    "sintel-market_5/frame_0011.png",
                    help="comma-separated images under --data to warp")
    ap.add_argument("--motions", default="affine+wave,large",
                    help="comma-separated motions: affine+wave, large")
    ap.add_argument("--synthetic", type=Path, action="append", default=[],
                    help="MCAP log with colour images and /gt/optical_flow (repeatable)")
    ap.add_argument("--synthetic-pairs", type=int, default=3)
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--threads", default="1,default",
                    help="comma-separated thread counts; 'default' = each tool's default")
    ap.add_argument("--runs", type=int, default=15, help="timed runs per round")
    ap.add_argument("--rounds", type=int, default=3,
                    help="alternating rounds per measurement (times: median over rounds)")
    ap.add_argument("--keep", type=Path, help="keep frames and .flo files in this folder")
    args = ap.parse_args()

    ensure_venv(need_mcap=bool(args.synthetic))
    import cv2
    import numpy as np

    presets = [p.strip() for p in args.presets.split(",") if p.strip()]
    for p in presets:
        if p not in PRESETS:
            raise SystemExit(f"unknown preset {p}")
    threads = [None if t.strip() == "default" else int(t) for t in args.threads.split(",")]
    if not args.rigidflow.exists():
        raise SystemExit(f"{args.rigidflow} not found (build it, or pass --rigidflow PATH)")

    scenes = []
    for rel in [s for s in args.images.split(",") if s]:
        img = cv2.imread(str(args.data / rel), cv2.IMREAD_COLOR)
        if img is None:
            raise SystemExit(f"cannot read {args.data / rel}")
        for kind in [m for m in args.motions.split(",") if m]:
            f1, gt = warp_pair(np, cv2, img, kind)
            scenes.append((f"{Path(rel).parent.parent.name or Path(rel).stem}/{kind}", img, f1, gt))
    for log in args.synthetic:
        scenes += synthetic_pairs(np, cv2, log, args.synthetic_pairs)

    work = args.keep or Path(tempfile.mkdtemp(prefix="flow-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"OpenCV {cv2.__version__} (default threads {cv2.getNumThreads()}), "
          f"rigidflow {args.rigidflow}, {args.rounds} rounds x {args.runs} timed runs, "
          f"frames in {work}")
    for si, (name, f0, f1, gt) in enumerate(scenes):
        p0, p1 = work / f"scene{si}_0.png", work / f"scene{si}_1.png"
        cv2.imwrite(str(p0), f0)
        cv2.imwrite(str(p1), f1)
        mask = valid_mask(np, gt)
        h, w = f0.shape[:2]
        mag = float(np.sqrt((gt ** 2).sum(axis=2))[mask].mean())
        print(f"\n== {name}: {w}x{h}, mean |flow| {mag:.2f} px, "
              f"{100 * mask.mean():.1f}% pixels scored ==")
        print(f"{'preset':<10}{'threads':>8}{'EPE cv':>9}{'EPE rf':>9}{'dEPE':>8}"
              f"{'ms cv':>9}{'ms rf':>9}{'rf/cv':>7}{'|rf-cv|':>9}")
        for preset in presets:
            for t in threads:
                # Alternate the two tools so load from other processes hits both alike.
                cv_ms, rf_ms = [], []
                for _ in range(args.rounds):
                    flow_cv, ms = run_opencv(np, cv2, f0, f1, preset, t, args.runs)
                    cv_ms.append(ms)
                    out = work / f"scene{si}_{preset}_{t or 'default'}.flo"
                    flow_rf, ms = run_rigidflow(np, args.rigidflow, p0, p1, out, preset, t,
                                                args.runs)
                    rf_ms.append(ms)
                ms_cv, ms_rf = float(np.median(cv_ms)), float(np.median(rf_ms))
                e_cv, e_rf = epe(np, flow_cv, gt, mask), epe(np, flow_rf, gt, mask)
                agree = float(np.sqrt(((flow_rf - flow_cv) ** 2).sum(axis=2)).mean())
                print(f"{preset:<10}{(t or 'default'):>8}{e_cv:>9.3f}{e_rf:>9.3f}"
                      f"{100 * (e_rf - e_cv) / e_cv:>7.1f}%{ms_cv:>9.2f}{ms_rf:>9.2f}"
                      f"{ms_rf / ms_cv:>7.2f}{agree:>9.3f}", flush=True)
    print("\nEPE: mean endpoint error (px) over pixels whose true target is inside the "
          "frame; dEPE: rigidflow vs OpenCV; ms: median time per pair (median over rounds "
          "of the per-round medians); rf/cv: time ratio; "
          "|rf-cv|: mean distance between the two flows (px).")


if __name__ == "__main__":
    main()
