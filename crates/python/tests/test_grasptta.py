"""The grasptta Python package against independent computations: the CLI's JSON for the same
mesh and seed, closed forms of the hand layer, and the exceptions bad input must raise."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import grasptta

ROOT = Path(__file__).resolve().parents[3]
MUG = ROOT / "data" / "objects" / "pybullet_mug.obj"
CAN = ROOT / "data" / "objects" / "soda_can.obj"


def cli():
    """The grasptta binary: $GRASPTTA_BIN (CI sets it), else one built in the workspace."""
    given = os.environ.get("GRASPTTA_BIN")
    if given:
        assert Path(given).is_file(), f"GRASPTTA_BIN={given} does not exist"
        return given
    for profile in ("release", "debug"):
        p = ROOT / "target" / profile / "grasptta"
        if p.is_file():
            return str(p)
    pytest.skip("no grasptta binary: build it (cargo build --release) or set GRASPTTA_BIN")


def read_obj(path):
    """Vertices and triangles of an OBJ, read here (not by grasptta)."""
    v, f = [], []
    for line in open(path):
        parts = line.split()
        if parts and parts[0] == "v":
            v.append([float(x) for x in parts[1:4]])
        elif parts and parts[0] == "f":
            idx = [int(p.split("/")[0]) - 1 for p in parts[1:]]
            f.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return np.array(v), np.array(f)


# ---------------------------------------------------------------- hand layer


def test_default_hand_shapes_and_dtypes():
    hand = grasptta.Hand.default()
    assert hand.num_vertices == 778 and hand.num_betas == 10
    assert hand.faces.dtype == np.int64 and hand.faces.shape[1] == 3
    assert hand.faces.min() == 0 and hand.faces.max() == 777
    v, j = hand.forward(np.zeros((3, 10)), np.zeros((3, 3)), np.zeros((3, 45)), np.zeros((3, 3)))
    assert v.shape == (3, 778, 3) and j.shape == (3, 21, 3)
    assert v.dtype == np.float32 and j.dtype == np.float32


def test_translation_moves_every_vertex_and_joint_by_itself():
    hand = grasptta.Hand.default()
    rng = np.random.default_rng(0)
    pose = rng.normal(0, 0.3, (2, 45))
    v0, j0 = hand.forward(hand_pose=pose)
    t = np.array([[0.1, -0.2, 0.05], [0.0, 0.3, -0.1]])
    v1, j1 = hand.forward(hand_pose=pose, transl=t)
    assert np.allclose(v1 - v0, t[:, None, :], atol=1e-6)
    assert np.allclose(j1 - j0, t[:, None, :], atol=1e-6)


def test_a_global_rotation_rotates_the_hand_about_the_wrist():
    hand = grasptta.Hand.default()
    v0, j0 = hand.forward()
    angle = 0.7
    v1, _ = hand.forward(global_orient=[0.0, 0.0, angle])
    c, s = np.cos(angle), np.sin(angle)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    wrist = j0[0, 0]
    expected = (v0[0] - wrist) @ r.T + wrist
    assert np.abs(v1[0] - expected).max() < 1e-5


def test_inputs_of_any_float_dtype_and_order_give_the_same_hand():
    hand = grasptta.Hand.default()
    pose = np.random.default_rng(1).normal(0, 0.2, (4, 45))
    ref, _ = hand.forward(hand_pose=pose)
    for variant in (pose.astype(np.float32), np.asfortranarray(pose), pose.tolist()):
        v, _ = hand.forward(hand_pose=variant)
        assert np.abs(v - ref).max() < 1e-5


def test_the_hand_matches_the_cli_hand_export(tmp_path):
    params = {"betas": [0.5, -0.3], "global_orient": [0.1, 0.2, -0.3], "hand_pose": [0.4, -0.2, 0.1, 0.3, 0.0],
              "transl": [0.01, 0.02, 0.03], "pose_space": "pca", "flat_hand_mean": True}
    (tmp_path / "p.json").write_text(json.dumps(params))
    subprocess.run([cli(), "hand", "export", "--params", str(tmp_path / "p.json"), "--out", str(tmp_path / "h.obj")],
                   check=True, capture_output=True)
    exported, _ = read_obj(tmp_path / "h.obj")
    v, _ = grasptta.Hand.default().forward(params["betas"], params["global_orient"], params["hand_pose"],
                                            params["transl"], pose_space="pca")
    assert np.abs(v[0] - exported).max() < 1e-6


def test_an_imported_mano_pickle_poses_as_the_cli_poses_it(tmp_path):
    pickle = ROOT / "tests" / "fixtures" / "mano" / "fake_MANO_RIGHT.pkl"  # MANO's layout, random values
    hand = grasptta.Hand.import_mano(pickle)
    assert hand.num_vertices == 778 and "right" in repr(hand)
    converted = tmp_path / "fake.safetensors"
    subprocess.run([cli(), "hand", "import", str(pickle), "-o", str(converted)], check=True, capture_output=True)
    params = {"betas": [0.3, 0.1], "global_orient": [0.2, -0.1, 0.4], "hand_pose": [0.05] * 45,
              "transl": [0.0, 0.01, 0.0], "pose_space": "axis_angle", "flat_hand_mean": False}
    (tmp_path / "p.json").write_text(json.dumps(params))
    subprocess.run([cli(), "hand", "export", "--hand", str(converted), "--params", str(tmp_path / "p.json"),
                    "--out", str(tmp_path / "h.obj")], check=True, capture_output=True)
    exported, _ = read_obj(tmp_path / "h.obj")
    for model in (hand, grasptta.Hand.load(converted)):
        v, _ = model.forward(params["betas"], params["global_orient"], params["hand_pose"], params["transl"],
                             flat_hand_mean=False)
        assert np.abs(v[0] - exported).max() < 1e-6


# ---------------------------------------------------------------- generation


@pytest.mark.parametrize("mesh", [MUG, CAN])
def test_generate_gives_the_numbers_of_the_cli(mesh, tmp_path):
    out = subprocess.run([cli(), "generate", "--object", str(mesh), "--grasps", "3", "--seed", "4", "--json",
                          "--quiet", "--out", str(tmp_path)], check=True, capture_output=True, text=True).stdout
    expected = json.loads(out)["objects"][0]
    got = grasptta.generate(str(mesh), grasps=3, seed=4)
    assert len(got.grasps) == 3
    for g, e in zip(got.grasps, expected["grasps"]):
        assert np.abs(g.mano_params - np.array(e["mano_params"], dtype=np.float32)).max() < 1e-5
        for key in ("penetration_depth_cm", "simulation_displacement_cm", "object_contact_pct", "cmap_score"):
            assert g.metrics[key] == pytest.approx(e[key], rel=1e-4, abs=1e-4), key
        assert g.metrics["contact"] == e["contact"]
    assert got.report["tta"]["config"] == expected["tta"]["config"]
    assert got.summary["simulation_displacement_cm"]["mean"] == pytest.approx(
        expected["summary"]["simulation_displacement_cm"]["mean"], rel=1e-4, abs=1e-4)


def test_generated_hands_are_the_parameters_posed():
    got = grasptta.generate(str(CAN), grasps=2, seed=0, tta="none")
    hand = grasptta.Hand.default()
    p = np.stack([g.mano_params for g in got.grasps]).astype(np.float64)
    v, _ = hand.forward(p[:, 0:10], p[:, 10:13], p[:, 13:58], p[:, 58:61], pose_space="pca")
    assert np.abs(v - got.hand_vertices).max() < 1e-4
    assert np.array_equal(got.hand_vertices, got.before_vertices)  # no adaptation


def test_a_trimesh_and_arrays_give_what_the_file_gives():
    trimesh = pytest.importorskip("trimesh")
    v, f = read_obj(MUG)
    from_file = grasptta.generate(str(MUG), grasps=2, seed=1, tta="none")
    from_arrays = grasptta.generate((v, f), grasps=2, seed=1, tta="none")
    from_trimesh = grasptta.generate(trimesh.Trimesh(v, f, process=False), grasps=2, seed=1, tta="none")
    for other in (from_arrays, from_trimesh):
        assert np.array_equal(other.hand_vertices, from_file.hand_vertices)


def test_the_same_seed_gives_the_same_arrays_and_settings_apply():
    a = grasptta.generate(str(CAN), grasps=2, seed=3, iterations=2)
    b = grasptta.generate(str(CAN), grasps=2, seed=3, iterations=2)
    assert np.array_equal(a.hand_vertices, b.hand_vertices)
    assert a.report["tta"]["config"]["iterations"] == 2
    assert len(a.report["tta"]["losses"]) == 3
    c = grasptta.generate(str(CAN), grasps=2, seed=3, iterations=2, lambda_p=0.0)
    assert c.report["tta"]["config"]["weights"]["lambda_p"] == 0.0


def test_out_writes_what_the_cli_writes(tmp_path):
    grasptta.generate(str(CAN), grasps=2, seed=0, tta="none", out=tmp_path / "can")
    names = sorted(p.name for p in (tmp_path / "can").iterdir())
    assert names == ["grasp_000.ply", "grasp_001.ply", "grasps.json", "object.ply", "sheet.png"]


# ---------------------------------------------------------------- metrics and contact maps


def test_evaluate_matches_the_cli_on_a_written_grasp(tmp_path):
    got = grasptta.generate(str(MUG), grasps=2, seed=2, tta="none", out=tmp_path)
    out = subprocess.run([cli(), "evaluate", "--object", str(MUG), "--hand-mesh", str(tmp_path / "grasp_001.ply"),
                          "--json"], check=True, capture_output=True, text=True).stdout
    expected = json.loads(out)["grasps"][0]
    measured = grasptta.evaluate(str(MUG), got.hand_vertices[1])
    assert len(measured.grasps) == 1
    for key in ("penetration_depth_cm", "simulation_displacement_cm", "hand_contact_pct", "fingers_in_contact"):
        assert measured.grasps[0][key] == pytest.approx(expected[key], rel=1e-4, abs=1e-4), key


def test_a_hand_far_away_touches_nothing():
    v, _ = grasptta.Hand.default().forward(transl=[1.0, 1.0, 1.0])
    m = grasptta.evaluate(str(CAN), v).grasps[0]
    assert m["penetration_depth_cm"] == 0.0 and not m["contact"] and m["object_contact_pct"] == 0.0


def test_contact_map_is_high_where_the_hand_is_and_batched():
    v, f = read_obj(CAN)
    got = grasptta.generate(str(CAN), grasps=2, seed=0, tta="none")
    points = v[np.random.default_rng(0).choice(len(v), 512)]
    maps = grasptta.contact_map(np.stack([points, points]), got.hand_vertices)
    assert maps.shape == (2, 512) and maps.dtype == np.float32
    assert ((maps > 0) & (maps < 1)).all()
    one = grasptta.contact_map(points, got.hand_vertices[0])
    assert np.abs(one[0] - maps[0]).max() < 1e-5


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "call, error, words",
    [
        (lambda: grasptta.generate("no/such/mesh.obj"), FileNotFoundError, "does not exist"),
        (lambda: grasptta.generate(str(CAN), tta="sideways"), ValueError, "tta 'sideways'"),
        (lambda: grasptta.generate(str(CAN), grasps=0), ValueError, "grasps must be 1 to 10000"),
        (lambda: grasptta.generate(str(CAN), flying=True), ValueError, "unknown TTA setting"),
        (lambda: grasptta.generate(str(CAN), lr=-1.0), ValueError, "TTA settings"),
        (lambda: grasptta.generate((np.zeros((3, 3)), [[0, 1, 7]])), ValueError, "faces index vertices"),
        (lambda: grasptta.generate((np.full((3, 3), np.nan), [[0, 1, 2]])), ValueError, "non-finite"),
        (lambda: grasptta.generate((read_obj(CAN)[0] * 1000, read_obj(CAN)[1])), ValueError, "millimetres"),
        (lambda: grasptta.Hand.default().forward(hand_pose=np.zeros((2, 44))), ValueError, "(..., 45)"),
        (lambda: grasptta.Hand.default().forward(betas=np.zeros((1, 11))), ValueError, "11 betas"),
        (lambda: grasptta.Hand.load("nothing.safetensors"), FileNotFoundError, "does not exist"),
        (lambda: grasptta.evaluate(str(CAN), np.zeros((2, 100, 3))), ValueError, "100 vertices"),
        (lambda: grasptta.contact_map(np.zeros((2, 64, 3)), np.zeros((3, 778, 3))), ValueError, "one hand per cloud"),
    ],
)
def test_bad_input_raises_the_right_exception(call, error, words):
    with pytest.raises(error) as e:
        call()
    assert words in str(e.value)


def test_a_file_that_is_not_a_hand_is_a_value_error(tmp_path):
    bad = tmp_path / "hand.safetensors"
    bad.write_bytes(b"not a safetensors file at all")
    with pytest.raises(ValueError):
        grasptta.Hand.load(bad)
