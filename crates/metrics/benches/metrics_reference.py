"""The reference's grasp metrics, for a side-by-side with `grasptta evaluate` (values and time).

Written here after what the GraspTTA release computes (metric/*.py, gen_diverse_grasp_ho3d.py),
the same operations with the same libraries:
- depth: ray parity along one fixed direction, triangles with |det| < 1e-7 skipped (its
  `batch_mesh_contains_points`, here in numpy), then trimesh's closest point;
- volume: trimesh's `voxelized(0.005)` object surface voxels (origin-anchored), counted where
  `hand.contains` says inside;
- contact: a hand vertex within 5 mm of the object (trimesh's closest point);
- simulation: PyBullet, the hand a fixed concave triangle mesh, the object's V-HACD
  decomposition (PyBullet's built-in `vhacd`; the release calls the V-HACD binary) with mass 1
  kg at its vertex mean, 35 steps of 1/240 s, 150 solver iterations, friction 3, restitution
  0 / 0.5, gravity 9.8 m/s² along --gravity.
Object work (voxels, decomposition) is done once per object and timed separately, as
`grasptta evaluate` does. Needs `pip install trimesh rtree pybullet scipy`.

    python3 crates/metrics/benches/metrics_reference.py OBJECT GRASP_DIR [--gravity 0,0,-1] [--json OUT]

GRASP_DIR holds hand meshes (*.ply, *.obj), e.g. the grasp_*.ply of `grasptta generate`.
"""

import argparse
import glob
import json
import os
import tempfile
import time

import numpy as np
import pybullet as p
import trimesh

PITCH = 0.005
CONTACT = 0.005
DIRECTION = np.array([0.4395064455, 0.617598629942, 0.652231566745])


def ray_parity_inside(points, triangles, tol=1e-7):
    """The release's batch_mesh_contains_points: odd crossings along DIRECTION is inside."""
    v0, v1, v2 = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    pvec = np.cross(DIRECTION, e2)
    det = np.einsum("ij,ij->i", e1, pvec)
    usable = np.abs(det) >= tol
    invdet = 1.0 / (det + 0.1 * tol)
    inside = np.zeros(len(points), dtype=bool)
    for i, o in enumerate(points):
        tvec = o - v0
        u = np.einsum("ij,ij->i", tvec, pvec) * invdet
        qvec = np.cross(tvec, e1)
        v = (qvec @ DIRECTION) * invdet
        t = np.einsum("ij,ij->i", e2, qvec) * invdet
        hits = usable & (u > 0) & (u < 1) & (v > 0) & (u + v < 1) & (t >= tol)
        inside[i] = hits.sum() % 2 == 1
    return inside


def penetration_depth_cm(obj, hand):
    inside = ray_parity_inside(hand.vertices, obj.vertices[obj.faces])
    if not inside.any():
        return 0.0
    _, dist, _ = trimesh.proximity.closest_point(obj, hand.vertices[inside])
    return float(dist.max()) * 100.0


def simulate_cm(hand_path, vhacd_path, centre, gravity):
    p.resetSimulation()
    p.setPhysicsEngineParameter(enableFileCaching=0)
    p.setPhysicsEngineParameter(numSolverIterations=150)
    p.setPhysicsEngineParameter(fixedTimeStep=1.0 / 240.0)
    p.setGravity(*(9.8 * gravity))
    hand_shape = p.createCollisionShape(p.GEOM_MESH, fileName=hand_path, flags=p.GEOM_FORCE_CONCAVE_TRIMESH)
    hand = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=hand_shape)
    p.changeDynamics(hand, -1, lateralFriction=3, restitution=0)
    obj_shape = p.createCollisionShape(p.GEOM_MESH, fileName=vhacd_path)
    obj = p.createMultiBody(baseMass=1, basePosition=centre, baseCollisionShapeIndex=obj_shape)
    p.changeDynamics(obj, -1, lateralFriction=3, restitution=0.5)
    for _ in range(35):
        p.stepSimulation()
    end = np.array(p.getBasePositionAndOrientation(obj)[0])
    return float(np.linalg.norm(end - centre)) * 100.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("object")
    ap.add_argument("grasps")
    ap.add_argument("--gravity", default="0,0,-1")
    ap.add_argument("--json")
    args = ap.parse_args()
    gravity = np.array([float(x) for x in args.gravity.split(",")])
    gravity /= np.linalg.norm(gravity)
    tmp = tempfile.mkdtemp()
    p.connect(p.DIRECT)

    t0 = time.perf_counter()
    obj = trimesh.load(args.object, process=False, force="mesh")
    voxel_points = obj.voxelized(pitch=PITCH).points
    t_voxels = time.perf_counter() - t0
    t0 = time.perf_counter()
    centre = obj.vertices.mean(axis=0)
    centred = os.path.join(tmp, "object.obj")
    trimesh.Trimesh(obj.vertices - centre, obj.faces, process=False).export(centred)
    vhacd_path = os.path.join(tmp, "object_vhacd.obj")
    p.vhacd(centred, vhacd_path, os.path.join(tmp, "vhacd.log"))
    t_decompose = time.perf_counter() - t0

    hands = sorted(glob.glob(os.path.join(args.grasps, "*.ply")) + glob.glob(os.path.join(args.grasps, "*.obj")))
    times = {"volume": [], "depth": [], "contact": [], "simulation": []}
    grasps = []
    for path in hands:
        hand = trimesh.load(path, process=False, force="mesh")
        hand_obj = os.path.join(tmp, "hand.obj")
        hand.export(hand_obj)
        t = time.perf_counter()
        volume = float(hand.contains(voxel_points).sum()) * PITCH**3 * 1e6
        times["volume"].append(time.perf_counter() - t)
        t = time.perf_counter()
        depth = penetration_depth_cm(obj, hand)
        times["depth"].append(time.perf_counter() - t)
        t = time.perf_counter()
        _, dist, _ = trimesh.proximity.closest_point(obj, hand.vertices)
        contact = bool((dist < CONTACT).any())
        times["contact"].append(time.perf_counter() - t)
        t = time.perf_counter()
        displacement = simulate_cm(hand_obj, vhacd_path, centre, gravity)
        times["simulation"].append(time.perf_counter() - t)
        grasps.append(
            {"file": os.path.basename(path), "volume_cm3": volume, "depth_cm": depth, "contact": contact, "displacement_cm": displacement}
        )
    per_grasp = {k: 1000.0 * float(np.mean(v)) for k, v in times.items()}
    result = {
        "object": args.object,
        "triangles": int(len(obj.faces)),
        "object_ms": {"voxels": 1000.0 * t_voxels, "decomposition": 1000.0 * t_decompose},
        "per_grasp_ms": per_grasp,
        "grasps": grasps,
    }
    total = sum(per_grasp.values()) + (1000.0 * (t_voxels + t_decompose)) / max(len(hands), 1)
    result["per_grasp_with_object_ms"] = total
    print(json.dumps(result) if args.json is None else f"{len(hands)} grasps: {total:.0f} ms per grasp with object work")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
