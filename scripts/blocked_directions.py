"""Do the grasps that the simulation shakes loose leave the object free to move?

A hand that touches the object where its outward normal n points along u blocks the object's
motion along u (the simulation's friction is 3, so within the cone n·u > cos(atan 3) = 0.316).
Per grasp this takes 200 random directions u and counts the share that some object surface
point within 2 mm of a hand vertex blocks; then it prints, per set, the mean share, its
correlation with the simulation displacement and the displacement per bin of the share.

    python3 scripts/blocked_directions.py OUT/offline [OUT2/offline ...]
    python3 scripts/blocked_directions.py --set data/grasps --split train

OUT/offline is one mode's folder of `grasptta table4` (one folder per object with object.ply,
grasp_*.ply and grasps.json). With --set, a grasp set's stored hands on its objects' meshes,
with the displacement the synthesiser stored. The surface points are 20,000 area-weighted
samples of the object's mesh with their triangle's normal, turned to face away from the
object's centroid where the mesh winds its triangles the other way (the procedural and
bundled objects wind them outward). Needs numpy and scipy.
"""
import argparse
import glob
import json
import os

import numpy as np
from scipy.spatial import cKDTree

from prior_depth_sampling import read_ply, surface_samples
from training_grasps import read_safetensors

CONE_COS = 0.316
REACH_M = 0.002
BINS = [(0.0, 0.5), (0.5, 0.8), (0.8, 0.95), (0.95, 1.01)]


class Surface:
    """Samples of an object's surface with outward normals, and a tree over them."""

    def __init__(self, path, rng):
        v, f = read_ply(path)
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        cross = np.cross(b - a, c - a)
        area = np.linalg.norm(cross, axis=1) / 2
        self.points, face = surface_samples(rng, a, b, c, area, 20000)
        n = cross[face] / np.linalg.norm(cross[face], axis=1, keepdims=True)
        if (n * (self.points - self.points.mean(0))).sum() < 0:
            n = -n
        self.normals = n
        self.tree = cKDTree(self.points)

    def blocked(self, hand, directions):
        """Share of `directions` that a touch of `hand` (vertices, metres) blocks."""
        d, i = self.tree.query(hand)
        n = self.normals[i[d < REACH_M]]
        return ((n @ directions.T) > CONE_COS).any(0).mean() if len(n) else 0.0


def generated(folder, rng, directions):
    rows = []
    for o in json.load(open(os.path.join(folder, "all.json")))["objects"]:
        name = os.path.splitext(os.path.basename(o["object"]))[0]
        surface = Surface(os.path.join(folder, name, "object.ply"), rng)
        for g in o["grasps"]:
            hand = read_ply(os.path.join(folder, name, os.path.basename(g["file"])))[0]
            rows.append((surface.blocked(hand, directions), g["simulation_displacement_cm"]))
    return np.array(rows)


def synthesised(root, split, rng, directions):
    objects = json.load(open(os.path.join(root, "manifest.json")))["objects"]
    surfaces, rows = {}, []
    keys = ["object_id", "hand_vertices", "metric.simulation_displacement_cm"]
    for path in sorted(glob.glob(os.path.join(root, f"{split}-*.safetensors"))):
        t = read_safetensors(path, keys)
        for oid, hand, disp in zip(t["object_id"], t["hand_vertices"], t["metric.simulation_displacement_cm"]):
            oid = int(oid)
            if oid not in surfaces:
                surfaces[oid] = Surface(os.path.join(root, objects[oid]["path"]), rng)
            rows.append((surfaces[oid].blocked(hand.astype(float), directions), disp))
    return np.array(rows)


def report(label, rows):
    cells = []
    for lo, hi in BINS:
        s = (rows[:, 0] >= lo) & (rows[:, 0] < hi)
        mean = rows[s, 1].mean() if s.any() else float("nan")
        cells.append(f"[{lo:.2f}, {min(hi, 1.0):.2f}]: {s.sum():4d} grasps, {mean:.2f} cm")
    corr = np.corrcoef(rows[:, 0], rows[:, 1])[0, 1]
    print(f"{label}: {len(rows)} grasps, blocked {rows[:, 0].mean():.2f}, correlation {corr:+.2f}")
    print("   " + "; ".join(cells))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="*")
    ap.add_argument("--set")
    ap.add_argument("--split", default="train")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(200, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    if args.set:
        report(f"{args.set} {args.split}", synthesised(args.set, args.split, rng, directions))
    for folder in args.folders:
        report(folder, generated(folder, rng, directions))


if __name__ == "__main__":
    main()
