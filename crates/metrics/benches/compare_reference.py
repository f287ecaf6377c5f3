"""Sets `grasptta evaluate --json` results beside `metrics_reference.py --json` results of the
same grasps: per metric the two means, the mean difference and the per-grasp correlation, and the
time per grasp of each (object work included once per object).

    python3 crates/metrics/benches/compare_reference.py OURS.json:REF.json [...] [--seconds S:S ...]

`--seconds` gives our wall time per object (e.g. from `/usr/bin/time`), in the same order.
"""

import argparse
import json
import os

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("pairs", nargs="+")
    ap.add_argument("--seconds", nargs="*", type=float, default=[])
    args = ap.parse_args()
    rows = {"depth_cm": ([], []), "volume_cm3": ([], []), "displacement_cm": ([], [])}
    depth_ours = []
    ref_ms, grasps = 0.0, 0
    for pair in args.pairs:
        ours_path, ref_path = pair.split(":")
        ours = json.load(open(ours_path))
        ref = json.load(open(ref_path))
        by_file = {g["file"]: g for g in ref["grasps"]}
        for g in ours["grasps"]:
            r = by_file[os.path.basename(g["file"])]
            rows["depth_cm"][0].append(g["penetration_depth_cm"])
            rows["depth_cm"][1].append(r["depth_cm"])
            rows["volume_cm3"][0].append(g["penetration_volume_cm3"]["surface"])
            rows["volume_cm3"][1].append(r["volume_cm3"])
            rows["displacement_cm"][0].append(g["simulation_displacement_cm"])
            rows["displacement_cm"][1].append(r["displacement_cm"])
            depth_ours.append(g["penetration_depth_cm"])
        ref_ms += ref["per_grasp_with_object_ms"] * len(ref["grasps"])
        grasps += len(ref["grasps"])
    print(f"{grasps} grasps")
    print("| metric | grasptta | reference | mean difference | correlation |")
    print("|---|---|---|---|---|")
    for name, (a, b) in rows.items():
        a, b = np.array(a), np.array(b)
        corr = np.corrcoef(a, b)[0, 1] if a.std() > 0 and b.std() > 0 else float("nan")
        print(f"| {name} | {a.mean():.2f} | {b.mean():.2f} | {np.mean(a - b):+.2f} | {corr:.2f} |")
    d = np.array(depth_ours)
    a, b = map(np.array, rows["displacement_cm"])
    for lo, hi in [(0.0, 0.5), (0.5, 1.0), (1.0, 100.0)]:
        m = (d >= lo) & (d < hi)
        if m.sum() > 2:
            corr = np.corrcoef(a[m], b[m])[0, 1]
            print(f"depth {lo}-{hi} cm: {m.sum()} grasps, displacement |difference| {np.mean(np.abs(a[m] - b[m])):.2f} cm, correlation {corr:.2f}")
    print(f"reference: {ref_ms / grasps:.0f} ms per grasp")
    if args.seconds:
        ours_ms = 1000.0 * sum(args.seconds) / grasps
        print(f"grasptta: {ours_ms:.0f} ms per grasp ({ref_ms / grasps / ours_ms:.1f}x)")


if __name__ == "__main__":
    main()
