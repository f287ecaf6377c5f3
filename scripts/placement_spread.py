"""How far apart does the GraspCVAE put its grasps of one object?

Per object, the centroid of each grasp's 778 hand vertices, and the RMS distance of those
centroids from their mean (cm): a prior that ignores its latent puts every hand in one place
and scores about 0, whatever its fingers do. Prints the per-object mean centroid (cm, the
object's frame), the spread and the mean simulation displacement, then the mean spread; for
`generate --frames per-grasp` output also the spread within each of the canonical frame's sign
choices (`tta.turns`), averaged over the turns with two grasps or more.

    python3 scripts/placement_spread.py OUT/none [OUT2/offline ...]
    python3 scripts/placement_spread.py --set set600s3 --split train

OUT/none is one mode's folder of `grasptta table4` (one folder per object with grasp_*.ply
and all.json beside them). With --set, a grasp set's stored hands, per object with at least
two grasps. With --by-turn, also per object the mean displacement and surface penetration
volume of the grasps in each of the canonical frame's sign choices (`tta.turns` of
`generate --frames per-grasp`), before TTA (`tta.before`) and after. Needs numpy.

    python3 scripts/placement_spread.py --by-turn OUT/s0/offline OUT/s1/offline
"""
import argparse
import glob
import json
import os

import numpy as np

from prior_depth_sampling import read_ply
from training_grasps import read_safetensors


def spread_cm(centroids):
    c = np.asarray(centroids)
    return 100.0 * np.sqrt(((c - c.mean(0)) ** 2).sum(1).mean())


def within_turns_cm(centroids, turns):
    """The mean over turns with two grasps or more of the spread of their centroids (None
    without turns)."""
    groups = [[c for c, u in zip(centroids, turns) if u == t] for t in sorted(set(turns))]
    spreads = [spread_cm(g) for g in groups if len(g) >= 2]
    return np.mean(spreads) if spreads else None


def generated(folder):
    rows = []
    for o in json.load(open(os.path.join(folder, "all.json")))["objects"]:
        name = os.path.splitext(os.path.basename(o["object"]))[0]
        c = [read_ply(os.path.join(folder, name, os.path.basename(g["file"])))[0].mean(0) for g in o["grasps"]]
        disp = np.mean([g["simulation_displacement_cm"] for g in o["grasps"]])
        within = within_turns_cm(c, o["tta"].get("turns", []))
        rows.append((name, 100.0 * np.mean(c, 0), spread_cm(c), disp, within))
    return rows


def synthesised(root, split):
    by_object = {}
    for path in sorted(glob.glob(os.path.join(root, f"{split}-*.safetensors"))):
        t = read_safetensors(path, ["object_id", "hand_vertices", "metric.simulation_displacement_cm"])
        for oid, hand, disp in zip(t["object_id"], t["hand_vertices"], t["metric.simulation_displacement_cm"]):
            by_object.setdefault(int(oid), []).append((hand.astype(float).mean(0), float(disp)))
    rows = []
    for oid, grasps in sorted(by_object.items()):
        if len(grasps) >= 2:
            c = [g[0] for g in grasps]
            rows.append((f"object {oid}", 100.0 * np.mean(c, 0), spread_cm(c), np.mean([g[1] for g in grasps]), None))
    return rows


TURNS = ["none", "x", "y", "z"]


def by_turn(folders):
    """Per object and turn, (displacement cm, surface volume cm³) of every grasp of `folders`
    (the same objects at other seeds pool), before TTA and after."""
    pooled = {}
    for folder in folders:
        for o in json.load(open(os.path.join(folder, "all.json")))["objects"]:
            name = os.path.splitext(os.path.basename(o["object"]))[0]
            turns = o["tta"].get("turns", [])
            for stage, grasps in (("before", o["tta"]["before"]), ("after", o["grasps"])):
                for g, turn in zip(grasps, turns):
                    metrics = (g["simulation_displacement_cm"], g["penetration_volume_cm3"]["surface"])
                    pooled.setdefault((stage, name, turn), []).append(metrics)
    for stage in ("before", "after"):
        names = sorted({k[1] for k in pooled if k[0] == stage})
        if not names:
            continue
        print(f"{stage} TTA, per turn {' / '.join(TURNS)}: displacement cm; surface volume cm³")
        for name in names + ["all"]:
            cells = []
            for turn in TURNS:
                keys = [(stage, n, turn) for n in (names if name == "all" else [name])]
                m = np.array([x for k in keys for x in pooled.get(k, [])]).reshape(-1, 2)
                cells.append(m.mean(0) if len(m) else np.full(2, np.nan))
            disp = " / ".join(f"{c[0]:.2f}" for c in cells)
            vol = " / ".join(f"{c[1]:.2f}" for c in cells)
            print(f"   {name:24s} {disp}; {vol}")


def report(label, rows, per_object):
    if per_object:
        for name, centre, spread, disp, within in rows:
            turns = "" if within is None else f" (within a turn {within:.2f})"
            print(f"   {name:24s} centroid {np.round(centre, 1)} cm, spread {spread:.2f} cm{turns}, displacement {disp:.2f} cm")
    within = [r[4] for r in rows if r[4] is not None]
    turns = f", within a turn {np.mean(within):.2f} cm" if within else ""
    print(f"{label}: {len(rows)} objects, spread {np.mean([r[2] for r in rows]):.2f} cm{turns}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="*")
    ap.add_argument("--set")
    ap.add_argument("--split", default="train")
    ap.add_argument("--by-turn", action="store_true")
    args = ap.parse_args()
    if args.by_turn:
        by_turn(args.folders)
        return
    if args.set:
        report(f"{args.set} {args.split}", synthesised(args.set, args.split), per_object=False)
    for folder in args.folders:
        report(folder, generated(folder), per_object=True)


if __name__ == "__main__":
    main()
