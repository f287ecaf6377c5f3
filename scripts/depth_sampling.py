"""How often L_depth's inside test misfires just outside a thin-walled mesh (docs/tta.md).

L_depth calls a hand vertex v inside when (v - p) . n_p < 0, with p the nearest of the
object's sampled surface points and n_p its face normal. This draws points 0-2 cm outside
a cylinder-like mesh's outer wall (axis z, outer radius from the mesh's x extent) and
reports the share of them that the sampled test takes for inside, for several sample counts.

    python3 scripts/depth_sampling.py data/objects/cosmetics_pot.obj

Needs numpy only. Seeded; metres throughout.
"""
import sys

import numpy as np


def read_obj(path):
    vertices, faces = [], []
    for line in open(path):
        t = line.split()
        if t and t[0] == "v":
            vertices.append([float(x) for x in t[1:4]])
        elif t and t[0] == "f":
            faces.append([int(x.split("/")[0]) - 1 for x in t[1:4]])
    return np.array(vertices), np.array(faces)


def main(path, counts=(1024, 3000, 10000), probes=20000):
    rng = np.random.default_rng(0)
    v, f = read_obj(path)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    area = np.linalg.norm(n, axis=1) / 2
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    print(f"{path}: material {volume * 1e6:.1f} cm3, surface {area.sum() * 1e4:.1f} cm2, "
          f"box {np.ptp(v, 0) * 100} cm")
    radius, half_height = v[:, 0].max(), v[:, 2].max()
    angle = rng.random(probes) * 2 * np.pi
    r = radius + rng.random(probes) * 0.02
    q = np.stack([r * np.cos(angle), r * np.sin(angle), (rng.random(probes) * 2 - 1) * half_height], 1)
    for count in counts:
        face = rng.choice(len(f), count, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(count)), rng.random(count)
        p = (1 - r1)[:, None] * a[face] + (r1 * (1 - r2))[:, None] * b[face] + (r1 * r2)[:, None] * c[face]
        nearest = ((q[:, None, :] - p[None, :, :]) ** 2).sum(-1).argmin(1)
        inside = np.einsum("ij,ij->i", q - p[nearest], n[face][nearest]) < 0
        print(f"{count:6d} samples: {100 * inside.mean():.1f} % of the points outside judged inside")


if __name__ == "__main__":
    main(sys.argv[1])
