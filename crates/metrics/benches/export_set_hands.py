"""Writes the hands of a grasp set (`grasptta synth` output) as OBJ meshes beside their objects,
for `side_by_side.sh`: OUT/<object name>/grasp_NNN.obj, in the frame of SET/objects/<name>.obj.

    python3 crates/metrics/benches/export_set_hands.py SET OUT [HAND=crates/mano/data/procedural_right.safetensors]
"""

import glob
import json
import os
import struct
import sys

import numpy as np

DTYPES = {"F32": np.float32, "F64": np.float64, "U32": np.uint32, "I64": np.int64, "U8": np.uint8}


def read_safetensors(path):
    data = open(path, "rb").read()
    n = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8 : 8 + n])
    out = {}
    for name, t in header.items():
        if name == "__metadata__":
            continue
        a, b = t["data_offsets"]
        out[name] = np.frombuffer(data[8 + n + a : 8 + n + b], dtype=DTYPES[t["dtype"]]).reshape(t["shape"])
    return out


def main():
    set_dir, out = sys.argv[1], sys.argv[2]
    hand = sys.argv[3] if len(sys.argv) > 3 else "crates/mano/data/procedural_right.safetensors"
    faces = read_safetensors(hand)["f"]
    manifest = json.load(open(os.path.join(set_dir, "manifest.json")))
    names = [os.path.splitext(os.path.basename(o["path"]))[0] for o in manifest["objects"]]
    counts = {}
    for shard in sorted(glob.glob(os.path.join(set_dir, "*.safetensors"))):
        t = read_safetensors(shard)
        for oid, verts in zip(t["object_id"], t["hand_vertices"]):
            name = names[int(oid)]
            k = counts.get(name, 0)
            counts[name] = k + 1
            os.makedirs(os.path.join(out, name), exist_ok=True)
            with open(os.path.join(out, name, f"grasp_{k:03d}.obj"), "w") as f:
                f.writelines(f"v {x:.7g} {y:.7g} {z:.7g}\n" for x, y, z in verts)
                f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)
    print(f"{sum(counts.values())} hands of {len(counts)} objects in {out}")


if __name__ == "__main__":
    main()
