"""Grasps of a mesh loaded with trimesh: generate 10, save the best as an OBJ, plot the metrics.

    pip install ./crates/python trimesh matplotlib
    python crates/python/examples/generate_mug.py data/objects/pybullet_mug.obj /tmp/mug

"Best" here is the grasp the simulation moves least among those that touch the object.
"""

import sys
from pathlib import Path

import numpy as np
import trimesh

import grasptta

mesh = trimesh.load(sys.argv[1] if len(sys.argv) > 1 else "data/objects/pybullet_mug.obj", force="mesh")
out = Path(sys.argv[2] if len(sys.argv) > 2 else "out/python_example")
result = grasptta.generate(mesh, grasps=10, seed=0, tta="offline", progress=True)
print(result)

touching = [i for i, g in enumerate(result.grasps) if g.metrics["contact"]]
best = min(touching, key=lambda i: result.grasps[i].metrics["simulation_displacement_cm"])
out.mkdir(parents=True, exist_ok=True)
hand = grasptta.Hand.default()
trimesh.Trimesh(result.grasps[best].vertices, hand.faces, process=False).export(out / "best_grasp.obj")
mesh.export(out / "object.obj")
print(f"best: grasp {best}, {result.grasps[best]} -> {out / 'best_grasp.obj'}")

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

volume = [g.metrics["penetration_volume_cm3"]["surface"] for g in result.grasps]
displacement = [g.metrics["simulation_displacement_cm"] for g in result.grasps]
fig, ax = plt.subplots(figsize=(5, 4))
ax.scatter(volume, displacement, c=["tab:red" if i == best else "tab:blue" for i in range(len(volume))])
ax.set_xlabel("penetration volume (cm³)")
ax.set_ylabel("simulation displacement (cm)")
ax.set_title(f"{len(volume)} grasps after offline TTA")
fig.tight_layout()
fig.savefig(out / "metrics.png", dpi=120)
print(f"metrics plot -> {out / 'metrics.png'}")
