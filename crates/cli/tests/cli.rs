//! The `grasptta` binary end to end: import the fixture pickle, pose it from a parameter file,
//! and compare the exported mesh with the independent numpy implementation's vertices.

use std::path::{Path, PathBuf};
use std::process::Command;

fn grasptta(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_grasptta"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/mano")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("grasptta-cli-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn import_then_export_matches_the_numpy_reference() {
    let hand = tmp("fixture_right.safetensors");
    let out = grasptta(&[
        "hand",
        "import",
        fixtures().join("fake_MANO_RIGHT.pkl").to_str().unwrap(),
        "-o",
        hand.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Case "aa", row 3 of the numpy fixture: axis-angle pose with the mean added.
    let cases =
        candle_core::safetensors::load(fixtures().join("lbs_cases.safetensors"), &candle_core::Device::Cpu).unwrap();
    let row = |k: &str| -> Vec<f64> { cases[&format!("aa.{k}")].get(3).unwrap().to_vec1().unwrap() };
    let params = serde_json::json!({
        "betas": row("betas"), "global_orient": row("global_orient"), "hand_pose": row("hand_pose"),
        "transl": row("transl"), "pose_space": "axis_angle", "flat_hand_mean": false,
    });
    let pfile = tmp("params.json");
    std::fs::write(&pfile, params.to_string()).unwrap();
    for ext in ["obj", "ply"] {
        let mesh = tmp(&format!("hand.{ext}"));
        let out = grasptta(&[
            "hand",
            "export",
            "--hand",
            hand.to_str().unwrap(),
            "--params",
            pfile.to_str().unwrap(),
            "--out",
            mesh.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let m = grasptta_geometry::io::read_mesh(&mesh).unwrap();
        let want: Vec<Vec<f64>> = cases["aa.vertices"].get(3).unwrap().to_vec2().unwrap();
        let err = m
            .vertices
            .iter()
            .zip(&want)
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] as f64 - b[k]).abs()))
            .fold(0.0, f64::max);
        assert!(err < 1e-5, "{ext}: exported vertices differ from numpy by {err} m");
    }
}

#[test]
fn bad_inputs_fail_with_a_message_not_a_panic() {
    let out = grasptta(&[
        "hand",
        "import",
        "/nonexistent/MANO_RIGHT.pkl",
        "-o",
        tmp("x.safetensors").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cannot read") && !err.contains("panicked"), "{err}");
    let bad = tmp("bad.json");
    std::fs::write(&bad, r#"{"hand_pose": [1, 2, 3]}"#).unwrap();
    let out = grasptta(&[
        "hand",
        "export",
        "--params",
        bad.to_str().unwrap(),
        "--out",
        tmp("y.obj").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("45 values"), "{err}");
    let out = grasptta(&["hand", "info", fixtures().join("fake_MANO_RIGHT.pkl").to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("not a safetensors file"), "{err}");
}

#[test]
fn default_hand_info_reports_a_closed_778_vertex_hand() {
    let out = grasptta(&["hand", "info", "--json"]);
    assert!(out.status.success());
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["vertices"], 778);
    assert_eq!(info["watertight"], true);
    let len = info["wrist_to_middle_tip_m"].as_f64().unwrap();
    assert!((0.17..0.20).contains(&len));
}

#[test]
fn render_writes_a_png_with_the_hand_in_it() {
    let png = tmp("fist.png");
    let out = grasptta(&[
        "hand",
        "render",
        "--pose",
        "fist",
        "--size",
        "120",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    // fist/pinch are refused for a model whose joint axes are not the procedural hand's.
    let hand = tmp("fixture_for_render.safetensors");
    assert!(grasptta(&[
        "hand",
        "import",
        fixtures().join("fake_MANO_RIGHT.pkl").to_str().unwrap(),
        "-o",
        hand.to_str().unwrap()
    ])
    .status
    .success());
    let out = grasptta(&[
        "hand",
        "render",
        "--hand",
        hand.to_str().unwrap(),
        "--pose",
        "pinch",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("procedural"));
}
