"""What a set's training grasps are like per family, and how much those of mugs touch the handle.

Per family: the number of training grasps and their mean surface penetration volume (cm³) and
depth (cm), the set's stored metrics. A synthesised mug is two closed parts, the cup and a tube
handle (docs/data.md); the handle is the part with fewer mesh vertices. Per training grasp of
a mug, the object's stored surface points are labelled by the part of their nearest mesh
vertex, and those within 5 mm of a hand vertex are its contact points. Prints the share of contact points on handles, the handle's
share of the surface points, and how many grasps have 10 or more contact points on it.

    python3 scripts/training_grasps.py SET [--grasps 150]

Reads the set's manifest.json, its train shards (safetensors, parsed here) and PLY objects.
Needs numpy only; metres.
"""
import argparse
import json
import os
import struct

import numpy as np

from prior_depth_sampling import read_ply

DTYPES = {"F32": "<f4", "I64": "<i8"}


def read_safetensors(path, keys):
    with open(path, "rb") as fh:
        n = struct.unpack("<Q", fh.read(8))[0]
        header = json.loads(fh.read(n))
        out = {}
        for k in keys:
            start, end = header[k]["data_offsets"]
            fh.seek(8 + n + start)
            raw = fh.read(end - start)
            out[k] = np.frombuffer(raw, DTYPES[header[k]["dtype"]]).reshape(header[k]["shape"])
    return out


def parts(vertex_count, faces):
    """Connected-component label of every vertex (union-find over the triangles)."""
    parent = np.arange(vertex_count)

    def root(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b, c in faces:
        ra = root(a)
        parent[root(b)] = ra
        parent[root(c)] = ra
    return np.array([root(i) for i in range(vertex_count)])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("set")
    ap.add_argument("--grasps", type=int, default=150)
    args = ap.parse_args()
    manifest = json.load(open(os.path.join(args.set, "manifest.json")))
    contact_on_handle, handle_share, touching = [], [], 0
    by_family, mugs = {}, {}
    keys = ["object_id", "hand_vertices", "object_points"]
    keys += ["metric.penetration_volume_surface_cm3", "metric.penetration_depth_cm"]
    for shard in manifest["shards"]:
        if shard["split"] != "train":
            continue
        d = read_safetensors(os.path.join(args.set, shard["file"]), keys)
        for oid, hand, points, volume, depth in zip(*(d[k] for k in keys)):
            obj = manifest["objects"][oid]
            by_family.setdefault(obj["family"], []).append((volume, depth))
            if obj["family"] != "mug" or len(handle_share) >= args.grasps:
                continue
            if oid not in mugs:  # a mug's mesh and parts, once for all its grasps
                v, f = read_ply(os.path.join(args.set, obj["path"]))
                label = parts(len(v), f)
                ids, counts = np.unique(label, return_counts=True)
                mugs[oid] = (v, label == ids[counts.argmin()]) if len(ids) > 1 else None
            if mugs[oid] is None:
                continue
            v, handle_vertex = mugs[oid]
            p = points.astype(np.float64)
            on_handle = handle_vertex[((p[:, None] - v[None]) ** 2).sum(-1).argmin(1)]
            contact = np.sqrt(((p[:, None] - hand[None].astype(np.float64)) ** 2).sum(-1).min(1)) < 0.005
            handle_share.append(on_handle.mean())
            if contact.any():
                contact_on_handle.append(on_handle[contact].mean())
            touching += int((contact & on_handle).sum() >= 10)
    for family, rows in sorted(by_family.items()):
        volume, depth = np.mean(rows, 0)
        print(f"{family:10s} {len(rows):5d} training grasps: volume {volume:.2f} cm3, depth {depth:.2f} cm")
    print(f"{len(handle_share)} training mug grasps: {100 * np.mean(contact_on_handle):.1f} % of contact points on "
          f"the handle (the handle is {100 * np.mean(handle_share):.1f} % of the surface points); "
          f"{touching} grasps with 10 or more contact points on it")


if __name__ == "__main__":
    main()
