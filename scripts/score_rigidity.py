"""Independent scorer of rigidflow's output masks: reads /rigidflow/rigidity (mono8,
>= 128 rigid) with Foxglove's MCAP reader and prints, as JSON, each pair's rigid
fraction and, with --regions, the share of each pair's pixels inside the scene's
coarse boxes called as the box says (`moving` boxes moving, `static` boxes rigid).

Run: $(scripts/pyenv.sh) scripts/score_rigidity.py OUT.mcap [--regions REGIONS.json SCENE]
(REGIONS.json as ../shared/data/jvosf-dynamic/regions.json: {scene: {"moving": [[x0, y0,
x1, y1], ...], "static": [...]}}, boxes in pixels of frame t, x1/y1 exclusive.)
"""
import argparse
import json

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def box_share(mask, boxes, moving):
    inside = hit = 0
    for x0, y0, x1, y1 in boxes:
        b = mask[y0:y1, x0:x1]
        inside += b.size
        hit += int((b < 128).sum() if moving else (b >= 128).sum())
    return hit / inside if inside else None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("output")
    ap.add_argument("--regions", nargs=2, metavar=("REGIONS_JSON", "SCENE"))
    args = ap.parse_args()
    regions = None
    if args.regions:
        with open(args.regions[0]) as f:
            regions = json.load(f)[args.regions[1]]
    report = {"rigid": [], "moving_box": [], "static_box": []}
    with open(args.output, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/rigidflow/rigidity"]):
            mask = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width)
            report["rigid"].append(float((mask >= 128).mean()))
            if regions:
                report["moving_box"].append(box_share(mask, regions["moving"], True))
                report["static_box"].append(box_share(mask, regions["static"], False))
    report["pairs"] = len(report["rigid"])
    print(json.dumps(report))


if __name__ == "__main__":
    main()
