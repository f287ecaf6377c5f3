"""Where generated hands overlap their objects: through thin parts, or at the surface.

The penetration depth of docs/metrics.md is the deepest hand vertex inside the object, so it
can never exceed half the thickness of the part it is in: a ring's tube or a mug's wall that
passes right through a finger reads as shallow. This measures the overlap from the object's
side: per grasp, the share of the object's surface samples that lie inside the hand (its exact
winding number) and the 90th percentile of their distance to the nearest hand vertex (an upper
bound on their depth in the hand, cm). A part that passes through the hand has samples about
a finger's half-thickness (about 1 cm) or more inside it; a hand resting into a solid has them
a few millimetres in. For a mesh of several parts (a mug and its handle) it also prints the
share of the inside samples on the smallest part (nan for one part).

    python3 scripts/thin_parts.py OUT/none [--grasps 10] [--points 3000]

OUT/none is one mode's folder of `grasptta table4` (or a `generate` output folder): one folder
per object with object.ply, grasp_NNN.ply and grasps.json. Needs numpy only. Seeded; metres in,
the printed lengths in cm.
"""
import argparse
import json
import os
import warnings

import numpy as np

from training_grasps import parts
from prior_depth_sampling import read_ply, surface_samples, winding


def overlap(obj_dir, grasps, points):
    v, f = read_ply(os.path.join(obj_dir, "object.ply"))
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1) / 2
    p, face = surface_samples(np.random.default_rng(0), a, b, c, area, points)
    label = parts(len(v), f)[f[face, 0]]
    ids, counts = np.unique(label, return_counts=True)
    smallest = label == ids[counts.argmin()] if len(ids) > 1 else None
    report = json.load(open(os.path.join(obj_dir, "grasps.json")))["grasps"]
    rows = []
    for g in report[:grasps]:
        hv, hf = read_ply(os.path.join(obj_dir, os.path.basename(g["file"])))
        mask = winding(p, hv[hf[:, 0]], hv[hf[:, 1]], hv[hf[:, 2]]) > 0.5
        inside = p[mask]
        on_part = smallest[mask].mean() if smallest is not None and mask.any() else np.nan
        if len(inside):
            to_vertex = np.sqrt(((inside[:, None, :] - hv[None]) ** 2).sum(-1).min(1))
            p90 = 100 * np.percentile(to_vertex, 90)
        else:
            p90 = 0.0
        rows.append((len(inside) / points, p90, g["penetration_depth_cm"], g["penetration_volume_cm3"]["surface"], on_part))
    return np.array(rows)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("folder")
    ap.add_argument("--grasps", type=int, default=10)
    ap.add_argument("--points", type=int, default=3000)
    args = ap.parse_args()
    print(f"{'object':24s} {'volume cm3':>10s} {'hand depth cm':>13s} {'object inside %':>15s} {'its depth in hand, p90 cm':>25s} {'of it on the smallest part %':>28s}")
    for name in sorted(os.listdir(args.folder)):
        d = os.path.join(args.folder, name)
        if not os.path.isfile(os.path.join(d, "object.ply")):
            continue
        with warnings.catch_warnings():  # nan for a one-part mesh
            warnings.simplefilter("ignore", RuntimeWarning)
            r = np.nanmean(overlap(d, args.grasps, args.points), 0)
        print(f"{name[:24]:24s} {r[3]:10.2f} {r[2]:13.2f} {100 * r[0]:15.1f} {r[1]:25.2f} {100 * r[4]:28.1f}")


if __name__ == "__main__":
    main()
