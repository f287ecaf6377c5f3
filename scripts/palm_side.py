"""Does it matter for the simulation whether the hand is under or over its object?

The simulation (docs/metrics.md) pulls the object along -z of its own frame with the hand
fixed. Per grasp this takes the unit direction from the hand to the object's centroid and bins
its z component (over 0.5: the object above the hand, resting on it; under -0.5: hanging from
it), then prints the count and the mean simulation displacement per bin and their correlation.

    python3 scripts/palm_side.py OUT/offline [OUT2/offline ...]
    python3 scripts/palm_side.py --set set600s3 --split train

OUT/offline is one mode's folder of `grasptta table4` (one folder per object with object.ply
and grasps.json; the hand is the centre of the wrist and the four finger bases, MANO joints
0, 1, 4, 7, 10). With --set, a grasp set's shards (the hand is its vertices' centroid and the
object its points' centroid; the displacement is the synthesiser's). Needs numpy only.
"""
import argparse
import glob
import json
import os

import numpy as np

from prior_depth_sampling import read_ply
from training_grasps import read_safetensors

BINS = [(-1.0, -0.5), (-0.5, 0.0), (0.0, 0.5), (0.5, 1.0)]
PALM_JOINTS = [0, 1, 4, 7, 10]


def generated(folder):
    """(z of hand → object, displacement cm) of every grasp of a table4 mode folder."""
    rows = []
    for o in json.load(open(os.path.join(folder, "all.json")))["objects"]:
        name = os.path.splitext(os.path.basename(o["object"]))[0]
        centre = read_ply(os.path.join(folder, name, "object.ply"))[0].mean(0)
        for g in o["grasps"]:
            palm = np.asarray(g["joints"])[PALM_JOINTS].mean(0)
            d = centre - palm
            rows.append((d[2] / np.linalg.norm(d), g["simulation_displacement_cm"]))
    return np.array(rows)


def synthesised(root, split):
    """The same for a grasp set's shards of one split."""
    rows = []
    keys = ["object_points", "hand_vertices", "metric.simulation_displacement_cm"]
    for path in sorted(glob.glob(os.path.join(root, f"{split}-*.safetensors"))):
        t = read_safetensors(path, keys)
        d = t["object_points"].mean(1) - t["hand_vertices"].mean(1)
        z = d[:, 2] / np.linalg.norm(d, axis=1)
        rows += list(zip(z, t["metric.simulation_displacement_cm"]))
    return np.array(rows)


def report(label, rows):
    cells = []
    for lo, hi in BINS:
        s = (rows[:, 0] >= lo) & (rows[:, 0] < hi) if hi < 1.0 else rows[:, 0] >= lo
        mean = rows[s, 1].mean() if s.any() else float("nan")
        cells.append(f"[{lo:+.1f}, {hi:+.1f}]: {s.sum():4d} grasps, {mean:.2f} cm")
    corr = np.corrcoef(rows[:, 0], rows[:, 1])[0, 1]
    print(f"{label}: " + " | ".join(cells) + f" | correlation {corr:+.2f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", nargs="*", help="table4 mode folders (OUT/offline)")
    ap.add_argument("--set", help="a grasp set's folder instead")
    ap.add_argument("--split", default="train")
    a = ap.parse_args()
    if a.set:
        report(f"{a.set} {a.split}", synthesised(a.set, a.split))
    for f in a.folders:
        report(f, generated(f))


if __name__ == "__main__":
    main()
