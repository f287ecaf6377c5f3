"""Reference-style timing of the grasp metrics, for a side-by-side with `grasptta evaluate`.

The pipeline the GraspTTA reference uses, written here from its description (SPEC "Metrics"):
trimesh voxels and ray-based inside tests for the penetration volume and depth, k-d trees
(scipy) for the contact statistics, and PyBullet with its built-in V-HACD for the simulation
displacement (the object decomposed per grasp, as the reference does; the time with the
object's voxels and decomposition cached per object is printed too). Needs `pip install trimesh rtree pybullet scipy`.

    cargo run --release -p grasptta-metrics --example grasp_set -- /tmp/gs 100
    python3 crates/metrics/benches/metrics_reference.py /tmp/gs [N]
"""

import glob
import os
import sys
import tempfile
import time

import numpy as np
import pybullet as p
import trimesh
from scipy.spatial import cKDTree

PITCH = 0.005
CONTACT = 0.005


def object_voxels(obj):
    return obj.voxelized(pitch=PITCH).points  # object surface voxels (trimesh's default)


def penetration_volume(voxel_points, hand):
    return hand.contains(voxel_points).sum() * PITCH**3 * 1e6


def penetration_depth(obj, hand):
    inside = obj.contains(hand.vertices)
    if not inside.any():
        return 0.0
    _, dist, _ = trimesh.proximity.closest_point(obj, hand.vertices[inside])
    return dist.max() * 100.0


def contact(obj_points, obj_tree, hand):
    d_obj, _ = cKDTree(hand.vertices).query(obj_points)
    d_hand, _ = obj_tree.query(hand.vertices)
    return (d_obj < CONTACT).mean() * 100.0, (d_hand < CONTACT).mean() * 100.0


def simulate(hand_path, obj_vhacd_path, obj_centre):
    p.resetSimulation()
    p.setPhysicsEngineParameter(fixedTimeStep=1.0 / 240.0, numSolverIterations=150)
    p.setGravity(0, 0, -9.8)
    hand_shape = p.createCollisionShape(p.GEOM_MESH, fileName=hand_path, flags=p.GEOM_FORCE_CONCAVE_TRIMESH)
    hand = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=hand_shape)
    p.changeDynamics(hand, -1, lateralFriction=3, restitution=0)
    obj_shape = p.createCollisionShape(p.GEOM_MESH, fileName=obj_vhacd_path)
    # Bullet puts a mesh body's centre of mass at its frame's origin: the object is centred.
    obj = p.createMultiBody(baseMass=1, baseCollisionShapeIndex=obj_shape, basePosition=obj_centre)
    p.changeDynamics(obj, -1, lateralFriction=3, restitution=0.5)
    start = np.array(p.getBasePositionAndOrientation(obj)[0])
    for _ in range(35):
        p.stepSimulation()
    end = np.array(p.getBasePositionAndOrientation(obj)[0])
    return np.linalg.norm(end - start) * 100.0


def main():
    root = sys.argv[1]
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 20
    obj = trimesh.load(os.path.join(root, "object.obj"), process=False)
    obj_points = obj.sample(3000)
    obj_tree = cKDTree(obj_points)
    obj_centre = obj.vertices.mean(axis=0)
    centred_path = os.path.join(tempfile.mkdtemp(), "object_centred.obj")
    trimesh.Trimesh(obj.vertices - obj_centre, obj.faces, process=False).export(centred_path)
    hands = sorted(glob.glob(os.path.join(root, "grasps", "*.obj")))[:n]
    p.connect(p.DIRECT)
    tmp = tempfile.mkdtemp()
    vhacd_path = os.path.join(tmp, "object_vhacd.obj")
    times = {"voxelization": [], "volume": [], "depth": [], "contact": [], "decomposition": [], "simulation": []}
    values = {"volume": [], "depth": [], "displacement": [], "object_contact": []}
    for path in hands:
        hand = trimesh.load(path, process=False)
        t = time.perf_counter()
        voxel_points = object_voxels(obj)
        times["voxelization"].append(time.perf_counter() - t)
        t = time.perf_counter()
        values["volume"].append(penetration_volume(voxel_points, hand))
        times["volume"].append(time.perf_counter() - t)
        t = time.perf_counter()
        values["depth"].append(penetration_depth(obj, hand))
        times["depth"].append(time.perf_counter() - t)
        t = time.perf_counter()
        values["object_contact"].append(contact(obj_points, obj_tree, hand)[0])
        times["contact"].append(time.perf_counter() - t)
        t = time.perf_counter()
        p.vhacd(centred_path, vhacd_path, os.path.join(tmp, "vhacd.log"))
        times["decomposition"].append(time.perf_counter() - t)
        t = time.perf_counter()
        values["displacement"].append(simulate(path, vhacd_path, obj_centre.tolist()))
        times["simulation"].append(time.perf_counter() - t)
    ms = {k: 1000.0 * np.mean(v) for k, v in times.items()}
    total = sum(ms.values())
    print(f"{len(hands)} grasps, {len(obj.faces)}-triangle object, per grasp (ms):")
    for k, v in ms.items():
        print(f"  {k:14s} {v:8.1f}")
    cached = total - ms["decomposition"] - ms["voxelization"]
    print(f"  {'total':14s} {total:8.1f}   (voxels and decomposition cached per object: {cached:.1f})")
    for k, v in values.items():
        print(f"  mean {k}: {np.mean(v):.2f} ± {np.std(v):.2f}")


if __name__ == "__main__":
    main()
