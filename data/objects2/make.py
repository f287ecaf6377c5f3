"""Builds data/objects2/: a second set of real household meshes, in metres, centred at their
bounding-box centre, Z up. Run once; its outputs are committed beside it.

    python3 data/objects2/make.py SH3F_DIR ROBOSUITE_WHEEL

SH3F_DIR: /usr/share/sweethome3d/furniture of the Debian package sweethome3d-furniture 1.8-1
(its BlendSwap-CC-0.sh3f, CC0-1.0); ROBOSUITE_WHEEL: robosuite-1.5.2-py3-none-any.whl from
PyPI (MIT). numpy only.
"""
import io
import os
import re
import sys
import zipfile

import numpy as np

OUT = os.path.dirname(os.path.abspath(__file__))

# name -> catalogue index in BlendSwap-CC-0.sh3f
SH3F = {
    "baby_bottle": 23,
    "plastic_cup": 32,
    "text_marker": 54,
    "flacon": 66,
    "phone": 70,
    "beer_mug": 89,
    "cupcake": 142,
    "wood_toy": 175,
}
# name -> (mesh in the wheel, scale of its MuJoCo xml)
ROBOSUITE = {
    "glass_bottle": ("bottle.stl", 1.0),
    "bread_roll": ("bread.stl", 0.8),
    "milk_carton": ("milk.stl", 0.9),
}


def parse_obj(text):
    """Vertices [V, 3] and triangles [T, 3] (polygons fanned) of an OBJ's text."""
    verts, tris = [], []
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx = []
            for p in parts[1:]:
                i = int(p.split("/")[0])
                idx.append(i - 1 if i > 0 else len(verts) + i)
            for k in range(1, len(idx) - 1):
                tris.append([idx[0], idx[k], idx[k + 1]])
    return np.array(verts, float), np.array(tris, np.int64)


def parse_binary_stl(data):
    """Welded vertices and triangles of a binary STL."""
    n = int(np.frombuffer(data, np.uint32, 1, 80)[0])
    rec = np.frombuffer(data, np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), n, 84)
    return weld(rec["v"].reshape(-1, 3).astype(float))


def weld(corners):
    """Shares vertices that coincide to 1e-9 of the mesh's size; drops degenerate triangles."""
    scale = np.abs(corners).max()
    keys = np.round(corners / scale * 1e9).astype(np.int64)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    verts = np.zeros((len(uniq), 3))
    verts[inverse.ravel()] = corners
    tris = inverse.reshape(-1, 3)
    keep = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    return verts, tris[keep]


def topology(tris):
    """Boundary edges, non-manifold edges and connected components."""
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    parent = list(range(tris.max() + 1))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in e:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
    used = np.unique(tris)
    comps = len({find(int(v)) for v in used})
    return int((counts == 1).sum()), int((counts > 2).sum()), comps


def manifest_row(name, verts, tris, source, licence, note):
    """One line of manifest.tsv for a mesh (metres): its size, triangles and topology."""
    boundary, nonmanifold, comps = topology(tris)
    d = verts.max(0) - verts.min(0)
    return [name, source, licence, f"{d[0]:.4f}", f"{d[1]:.4f}", f"{d[2]:.4f}", str(len(tris)),
            "yes" if boundary == 0 and nonmanifold == 0 else "no", str(boundary), str(nonmanifold),
            str(comps), note]


def write_manifest(out, rows):
    """manifest.tsv in folder `out`, one row per mesh."""
    head = ["name", "source", "license", "dx", "dy", "dz", "triangles", "watertight", "boundary_edges",
            "nonmanifold_edges", "components", "note"]
    with open(os.path.join(out, "manifest.tsv"), "w") as f:
        f.write("\t".join(head) + "\n")
        f.writelines("\t".join(r) + "\n" for r in rows)


def compact_and_centre(verts, tris):
    """The used vertices only, centred at their bounding-box centre, and the triangles renumbered."""
    used = np.unique(tris)
    remap = -np.ones(len(verts), np.int64)
    remap[used] = np.arange(len(used))
    verts, tris = verts[used], remap[tris]
    lo, hi = verts.min(0), verts.max(0)
    return verts - (lo + hi) / 2, tris


def write(name, verts, tris, source, licence, note, rows):
    verts, tris = compact_and_centre(verts, tris)
    with open(os.path.join(OUT, name + ".obj"), "w") as f:
        f.write(f"# {name}: {source}; {licence}; metres, centred, Z up\n")
        f.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in verts)
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in tris)
    rows.append(manifest_row(name, verts, tris, source, licence, note))


def catalogue(z):
    """The entries of a Sweet Home 3D furniture catalogue (an open .sh3f zip), by index."""
    props = z.read("PluginFurnitureCatalog.properties").decode("latin-1")
    cat = {}
    for line in props.splitlines():
        m = re.match(r"(\w+)#(\d+)=(.*)", line)
        if m:
            cat.setdefault(int(m.group(2)), {})[m.group(1)] = m.group(3)
    return cat


def catalogue_mesh(z, e):
    """Vertices (metres, Z up), triangles and a note on the scaling of catalogue entry `e`."""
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
    verts = verts * s
    verts = np.stack([verts[:, 0], -verts[:, 2], verts[:, 1]], 1)  # Y up -> Z up
    note = f"uniform x{s:.6g} to catalogue size (axes agree within {100 * spread:.1f} %); Y-up->Z-up"
    if "modelRotation" in e:
        note += "; catalogue modelRotation applied"
    return verts, tris, note


def main():
    sh3f_dir, wheel = sys.argv[1], sys.argv[2]
    rows = []
    z = zipfile.ZipFile(os.path.join(sh3f_dir, "BlendSwap-CC-0.sh3f"))
    cat = catalogue(z)
    for name, i in SH3F.items():
        e = cat[i]
        verts, tris, note = catalogue_mesh(z, e)
        source = (f"deb:sweethome3d-furniture 1.8-1 (BlendSwap-CC-0.sh3f:{e['model']}, catalogue "
                  f"'{e['name']}' #{i}, creator {e['creator']})")
        write(name, verts, tris, source, "CC0-1.0", note, rows)
    w = zipfile.ZipFile(wheel)
    for name, (mesh, scale) in ROBOSUITE.items():
        verts, tris = parse_binary_stl(w.read("robosuite/models/assets/objects/meshes/" + mesh))
        source = f"pypi:robosuite 1.5.2 (models/assets/objects/meshes/{mesh}, xml scale {scale})"
        write(name, verts * scale, tris, source, "MIT (robosuite)", f"native metres x{scale}", rows)
    write_manifest(OUT, rows)


if __name__ == "__main__":
    main()
