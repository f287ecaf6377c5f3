"""How often the prior depth term's sampled inside test misfires next to a set's training objects.

Training's prior depth term (docs/training.md) calls a hand vertex v inside when
(v - p) . n_p < 0, with p the nearest of the object's N sampled surface points and n_p the
normal of the face it lies on. TTA's L_depth used the same test until it was found to misfire
next to thin walls and edges (docs/tta.md). This measures the same misfire on the objects of a
grasp set: per object it draws probe points 0.5 mm - 2 cm off the surface along the outward
face normal, keeps those outside the mesh by its exact winding number, and reports the share
the sampled test takes for inside, per family.

    python3 scripts/prior_depth_sampling.py data/grasps [--split train] [--points 1024]

With --hands the probes are instead the vertices of generated hands: RUN is a `generate` or
`table4` mode folder (RUN/<object>/object.ply and grasp_*.ply, both in the mesh's frame), and
per family it reports the hand vertices inside the mesh and, of those the sampled test takes
for inside, the share that lie outside: the vertices the term pushes that it should not.

    python3 scripts/prior_depth_sampling.py --hands RUN [RUN ...]

Needs numpy only; reads the set's manifest.json and its binary little-endian PLY objects.
Seeded; metres throughout.
"""
import argparse
import json
import os
from collections import defaultdict

import numpy as np


def read_ply(path):
    """Vertices [V, 3] and triangles [F, 3] of a binary little-endian PLY whose vertices are
    float x, y, z optionally followed by uchar properties (generate's coloured meshes)."""
    with open(path, "rb") as fh:
        header, counts, vertex_props, element = [], {}, [], None
        while True:
            line = fh.readline().decode("ascii").strip()
            header.append(line)
            t = line.split()
            if t[0] == "element":
                element = t[1]
                counts[element] = int(t[2])
            if t[0] == "property" and element == "vertex":
                vertex_props.append(t[1])
            if line == "end_header":
                break
        if "format binary_little_endian 1.0" not in header:
            raise SystemExit(f"{path}: only binary little-endian PLY is read here")
        if "property list uchar uint vertex_indices" not in header:
            raise SystemExit(f"{path}: faces must be 'list uchar uint vertex_indices'")
        if vertex_props[:3] != ["float"] * 3 or any(p != "uchar" for p in vertex_props[3:]):
            raise SystemExit(f"{path}: vertices must be float x, y, z and optional uchar properties")
        stride = 12 + len(vertex_props) - 3
        raw = np.frombuffer(fh.read(stride * counts["vertex"]), dtype=np.uint8).reshape(-1, stride)
        v = raw[:, :12].copy().view("<f4").reshape(-1, 3).astype(np.float64)
        rows = np.frombuffer(fh.read(13 * counts["face"]), dtype=np.uint8).reshape(-1, 13)
        if not (rows[:, 0] == 3).all():
            raise SystemExit(f"{path}: only triangles are read here")
        f = rows[:, 1:].copy().view("<u4").reshape(-1, 3).astype(np.int64)
    return v, f


def winding(q, a, b, c, chunk=512):
    """Generalised winding number of each query point (Van Oosterom-Strackee solid angles)."""
    out = np.empty(len(q))
    for s in range(0, len(q), chunk):
        x = q[s : s + chunk, None, :]
        ra, rb, rc = a[None] - x, b[None] - x, c[None] - x
        la, lb, lc = (np.linalg.norm(r, axis=-1) for r in (ra, rb, rc))
        det = np.einsum("pti,pti->pt", ra, np.cross(rb, rc))
        den = (la * lb * lc + np.einsum("pti,pti->pt", ra, rb) * lc
               + np.einsum("pti,pti->pt", rb, rc) * la + np.einsum("pti,pti->pt", rc, ra) * lb)
        out[s : s + chunk] = np.arctan2(det, den).sum(1) / (2 * np.pi)
    return out


def surface_samples(rng, a, b, c, area, count):
    face = rng.choice(len(a), count, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(count)), rng.random(count)
    p = (1 - r1)[:, None] * a[face] + (r1 * (1 - r2))[:, None] * b[face] + (r1 * r2)[:, None] * c[face]
    return p, face


def sampled_inside(q, p, pn, chunk=2048):
    """Training's test: each query point q is inside when (q - p) . n_p < 0 for its nearest
    sample p (samples `p` with normals `pn`)."""
    nearest = np.empty(len(q), dtype=np.int64)
    for s in range(0, len(q), chunk):
        nearest[s : s + chunk] = ((q[s : s + chunk, None, :] - p[None]) ** 2).sum(-1).argmin(1)
    return np.einsum("ij,ij->i", q - p[nearest], pn[nearest]) < 0


def misfire(path, rng, points, probes):
    a, b, c, n, area = oriented_faces(*read_ply(path))
    start, face = surface_samples(rng, a, b, c, area, probes)
    q = start + n[face] * (0.0005 + rng.random(probes) * 0.0195)[:, None]
    q = q[winding(q, a, b, c) < 0.5]
    p, face = surface_samples(rng, a, b, c, area, points)
    inside = sampled_inside(q, p, n[face])
    return inside.mean(), len(q)


def oriented_faces(v, f):
    """Triangle corners a, b, c, unit outward normals and areas of a closed mesh, degenerate
    triangles dropped."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    area = np.linalg.norm(n, axis=1) / 2
    keep = area > 0
    a, b, c, n, area = a[keep], b[keep], c[keep], n[keep], area[keep]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # Outward: a closed mesh whose triangles face inward has a negative signed volume.
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        n = -n
    return a, b, c, n, area


def hands_misfire(runs, rng, points):
    """Per family: grasps, hand vertices inside by the winding number, sampled-test insides that
    are outside, and insides the sampled test misses (sums over the grasps)."""
    by_family = defaultdict(lambda: np.zeros(4))
    for run in runs:
        for name in sorted(os.listdir(run)):
            folder = os.path.join(run, name)
            if not os.path.isfile(os.path.join(folder, "object.ply")):
                continue
            a, b, c, n, area = oriented_faces(*read_ply(os.path.join(folder, "object.ply")))
            p, face = surface_samples(rng, a, b, c, area, points)
            family = name.rsplit("_", 1)[0] if name.rsplit("_", 1)[-1].isdigit() else name
            for g in sorted(x for x in os.listdir(folder) if x.startswith("grasp_") and x.endswith(".ply")):
                q, _ = read_ply(os.path.join(folder, g))
                truth = winding(q, a, b, c) > 0.5
                sampled = sampled_inside(q, p, n[face])
                by_family[family] += [1, truth.sum(), (sampled & ~truth).sum(), (~sampled & truth).sum()]
    return by_family


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("set", nargs="?")
    ap.add_argument("--split", default="train")
    ap.add_argument("--points", type=int, default=1024)
    ap.add_argument("--probes", type=int, default=4000)
    ap.add_argument("--hands", nargs="+", metavar="RUN")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    if args.hands:
        print(f"{'family':18s} grasps  inside per grasp  sampled-inside but outside  missed insides")
        for family, (g, truth, false_in, missed) in sorted(hands_misfire(args.hands, rng, args.points).items()):
            flagged = truth - missed + false_in
            share = 100 * false_in / flagged if flagged else 0.0
            print(f"{family:18s} {int(g):5d}  {truth / g:10.1f}  {false_in / g:10.1f} ({share:4.1f} % of flagged)  {missed / g:8.1f}")
        return
    if args.set is None:
        ap.error("give a grasp set, or --hands RUN")
    manifest = json.load(open(os.path.join(args.set, "manifest.json")))
    by_family = defaultdict(list)
    for o in manifest["objects"]:
        if o.get("split") != args.split:
            continue
        share, kept = misfire(os.path.join(args.set, o["path"]), rng, args.points, args.probes)
        by_family[o["family"]].append(share)
        print(f"{o['path']}: {100 * share:.1f} % of {kept} points outside judged inside")
    print(f"\n{args.points} samples, split {args.split}: share of points 0.5 mm - 2 cm outside judged inside")
    everything = []
    for family, shares in sorted(by_family.items()):
        everything += shares
        print(f"{family:10s} {len(shares):3d} objects  mean {100 * np.mean(shares):5.1f} %  max {100 * np.max(shares):5.1f} %")
    print(f"{'all':10s} {len(everything):3d} objects  mean {100 * np.mean(everything):5.1f} %")


if __name__ == "__main__":
    main()
