"""Builds data/hard/: real household meshes that are hard to prepare (10 k-40 k triangles, many
parts, open, non-manifold), the benchmark set of docs/performance.md and
crates/cli/benches/generate_hard.sh. Run once; its outputs are committed beside it.

    python3 data/hard/make.py SH3F_DIR

SH3F_DIR: /usr/share/sweethome3d/furniture of the Debian package sweethome3d-furniture 1.8-1
(`apt-get download sweethome3d-furniture && dpkg-deb -x sweethome3d-furniture_1.8-1_all.deb x`).
Meshes are written as binary PLY (a third of the OBJ's size), in metres, centred at their
bounding-box centre, Z up. Reading the catalogue, scaling, centring and the manifest's rows are
data/objects2/make.py's. numpy only.
"""
import importlib.util
import os
import sys
import zipfile

import numpy as np

OUT = os.path.dirname(os.path.abspath(__file__))
_spec = importlib.util.spec_from_file_location("objects2_make", os.path.join(OUT, "..", "objects2", "make.py"))
_objects2 = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_objects2)
catalogue, catalogue_mesh = _objects2.catalogue, _objects2.catalogue_mesh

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
        verts, tris, note = catalogue_mesh(z, e)
        verts, tris = _objects2.compact_and_centre(verts, tris)
        source = f"deb:sweethome3d-furniture 1.8-1 ({file}:{e['model']}, catalogue '{e['name']}' #{i}, creator {e['creator']})"
        write_ply(os.path.join(OUT, name + ".ply"), verts, tris, f"{name}; {licence}; metres, centred, Z up")
        rows.append(_objects2.manifest_row(name, verts, tris, source, licence, note))
        print(name, len(tris), "triangles", flush=True)
    _objects2.write_manifest(OUT, rows)


if __name__ == "__main__":
    main()
