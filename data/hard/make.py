"""Builds data/hard/: real household meshes that are hard to prepare (10 k-40 k triangles, many
parts, open, non-manifold), the benchmark set of `grasptta bench suite` and
`crates/metrics/benches/side_by_side.sh`. Run once; its outputs are committed beside it.

    python3 data/hard/make.py SH3F_DIR

SH3F_DIR: /usr/share/sweethome3d/furniture of the Debian package sweethome3d-furniture 1.8-1
(`apt-get download sweethome3d-furniture && dpkg-deb -x sweethome3d-furniture_1.8-1_all.deb x`).
Meshes are written as binary PLY (a third of the OBJ's size), in metres, centred at their
bounding-box centre, Z up. The parsing, welding and topology are data/objects2/make.py's. numpy only.
"""
import os
import re
import struct
import sys
import zipfile

import numpy as np

OUT = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(OUT, "..", "objects2"))
from make import parse_obj, topology  # noqa: E402

# name -> (catalogue file, catalogue index, licence)
MESHES = {
    "teapot": ("Scopia.sh3f", 123, "CC-BY-3.0"),
    "espresso_kettle": ("BlendSwap-CC-BY.sh3f", 93, "CC-BY-3.0"),
    "alarm_clock": ("BlendSwap-CC-BY.sh3f", 20, "CC-BY-3.0"),
    "sugar_bowl": ("Scopia.sh3f", 122, "CC-BY-3.0"),
    "citrus_squeezer": ("Scopia.sh3f", 184, "CC-BY-3.0"),
    "mobile_phone": ("BlendSwap-CC-BY.sh3f", 49, "CC-BY-3.0"),
    "thermometer": ("BlendSwap-CC-BY.sh3f", 59, "CC-BY-3.0"),
    "creamer": ("Scopia.sh3f", 111, "CC-BY-3.0"),
    "cactus": ("BlendSwap-CC-0.sh3f", 107, "CC0-1.0"),
    "fork": ("BlendSwap-CC-BY.sh3f", 25, "CC-BY-3.0"),
}


def catalogue(z):
    props = z.read("PluginFurnitureCatalog.properties").decode("latin-1")
    cat = {}
    for line in props.splitlines():
        m = re.match(r"(\w+)#(\d+)=(.*)", line)
        if m:
            cat.setdefault(int(m.group(2)), {})[m.group(1)] = m.group(3)
    return cat


def write_ply(path, verts, tris, comment):
    head = (f"ply\nformat binary_little_endian 1.0\ncomment {comment}\nelement vertex {len(verts)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            f"element face {len(tris)}\nproperty list uchar uint vertex_indices\nend_header\n")
    face = np.zeros(len(tris), np.dtype([("n", "u1"), ("i", "<u4", 3)]))
    face["n"] = 3
    face["i"] = tris
    with open(path, "wb") as f:
        f.write(head.encode("ascii"))
        f.write(np.ascontiguousarray(verts, "<f4").tobytes())
        f.write(face.tobytes())


def main():
    sh3f_dir = sys.argv[1]
    rows = []
    for name, (file, i, licence) in MESHES.items():
        z = zipfile.ZipFile(os.path.join(sh3f_dir, file))
        e = catalogue(z)[i]
        verts, tris = parse_obj(z.read(e["model"].lstrip("/")).decode("latin-1"))
        if "modelRotation" in e:
            r = np.array([float(x) for x in e["modelRotation"].split()]).reshape(3, 3)
            verts = verts @ r.T
        # Sweet Home 3D: width along x, height along y (up), depth along z, in centimetres.
        ext = verts.max(0) - verts.min(0)
        want = np.array([float(e["width"]), float(e["height"]), float(e["depth"])]) / 100.0
        per_axis = want / ext
        s = float(np.median(per_axis))
        spread = float(per_axis.max() / per_axis.min() - 1)
        verts = np.stack([verts[:, 0], -verts[:, 2], verts[:, 1]], 1) * s  # Y up -> Z up
        used = np.unique(tris)
        remap = -np.ones(len(verts), np.int64)
        remap[used] = np.arange(len(used))
        verts, tris = verts[used], remap[tris]
        lo, hi = verts.min(0), verts.max(0)
        verts = verts - (lo + hi) / 2
        source = f"deb:sweethome3d-furniture 1.8-1 ({file}:{e['model']}, catalogue '{e['name']}' #{i}, creator {e['creator']})"
        write_ply(os.path.join(OUT, name + ".ply"), verts, tris, f"{name}; {licence}; metres, centred, Z up")
        boundary, nonmanifold, comps = topology(tris)
        d = hi - lo
        note = f"uniform x{s:.6g} to catalogue size (axes agree within {100 * spread:.1f} %); Y-up->Z-up"
        rows.append([name, source, licence, f"{d[0]:.4f}", f"{d[1]:.4f}", f"{d[2]:.4f}", str(len(tris)),
                     "yes" if boundary == 0 and nonmanifold == 0 else "no", str(boundary), str(nonmanifold),
                     str(comps), note])
        print(name, len(tris), "triangles", comps, "parts", boundary, "boundary edges", flush=True)
    head = ["name", "source", "license", "dx", "dy", "dz", "triangles", "watertight", "boundary_edges",
            "nonmanifold_edges", "components", "note"]
    with open(os.path.join(OUT, "manifest.tsv"), "w") as f:
        f.write("\t".join(head) + "\n")
        f.writelines("\t".join(r) + "\n" for r in rows)


if __name__ == "__main__":
    main()
