//! `grasptta forward` against the PyTorch fixture, and `grasptta train`: exact resumption,
//! logs, ablation switches and the NaN guard.

use std::path::{Path, PathBuf};
use std::process::Command;

use candle_core::{DType, Tensor};

mod common;

fn grasptta(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_grasptta"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn nets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/nets")
}

fn grasps() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/grasps")
        .to_str()
        .unwrap()
        .to_string()
}

fn tmp(name: &str) -> PathBuf {
    let p = common::scratch("nets").join(name);
    std::fs::remove_dir_all(&p).ok();
    p
}

fn npy(p: &Path) -> Tensor {
    Tensor::read_npy(p).unwrap().to_dtype(DType::F32).unwrap()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar().unwrap()
}

fn ok(out: &std::process::Output) {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn forward_reproduces_pytorch_for_every_fixture_checkpoint() {
    let f = |n: &str| nets().join(n).to_str().unwrap().to_string();
    let out = tmp("forward");
    std::fs::create_dir_all(&out).unwrap();
    let o = |n: &str| out.join(n).to_str().unwrap().to_string();
    // The scale channel is computed from the points, as the fixture did.
    ok(&grasptta(&[
        "forward",
        "cvae",
        "--weights",
        &f("cvae.pth"),
        "--object",
        &f("object.npy"),
        "--z",
        &f("z.npy"),
        "--out",
        &o("cvae.npy"),
    ]));
    let d = max_diff(&npy(&out.join("cvae.npy")), &npy(&nets().join("cvae_sample.npy")));
    assert!(d < 1e-4, "cvae: {d}");
    for variant in ["paper", "reference", "object_only", "global_only"] {
        let w = f(&format!("contactnet_{variant}.pth"));
        let r = o(&format!("{variant}.npy"));
        ok(&grasptta(&[
            "forward",
            "contactnet",
            "--weights",
            &w,
            "--object",
            &f("object.npy"),
            "--hand",
            &f("hand.npy"),
            "--out",
            &r,
        ]));
        let d = max_diff(
            &npy(Path::new(&r)),
            &npy(&nets().join(format!("contact_{variant}.npy"))),
        );
        assert!(d < 1e-4, "{variant}: {d}");
    }
    // Bad input: a clear message, no panic.
    let bad = grasptta(&[
        "forward",
        "contactnet",
        "--weights",
        &f("contactnet_paper.pth"),
        "--object",
        &f("object.npy"),
        "--out",
        &o("x.npy"),
    ]);
    assert!(!bad.status.success());
    let msg = String::from_utf8_lossy(&bad.stderr);
    assert!(msg.contains("needs --hand") && !msg.contains("panicked"), "{msg}");
}

fn train(out: &Path, extra: &[&str]) -> std::process::Output {
    let data = grasps();
    let mut args = vec![
        "train",
        "cvae",
        "--data",
        &data,
        "--out",
        out.to_str().unwrap(),
        "--limit",
        "8",
        "--batch",
        "4",
        "--points",
        "256",
        "--quiet",
    ];
    args.extend_from_slice(extra);
    grasptta(&args)
}

/// Runs `train` with `args` in a scratch folder and checks that it fails with a message
/// containing `wanted`, not a panic.
fn refused(args: &[&str], wanted: &str) {
    let r = train(&tmp("train_refused"), args);
    let msg = String::from_utf8_lossy(&r.stderr);
    assert!(
        !r.status.success() && msg.contains(wanted) && !msg.contains("panicked"),
        "{msg}"
    );
}

/// The `config.json` that a training run wrote into `dir`.
fn run_config(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap()
}

fn tensors(p: &Path) -> std::collections::HashMap<String, Tensor> {
    candle_core::safetensors::load(p, &candle_core::Device::Cpu).unwrap()
}

#[test]
fn a_resumed_run_ends_with_the_weights_of_an_uninterrupted_one() {
    let (straight, resumed) = (tmp("straight"), tmp("resumed"));
    ok(&train(&straight, &["--epochs", "2"]));
    ok(&train(&resumed, &["--epochs", "1"]));
    let epoch1 = tmp("epoch1_outputs");
    std::fs::create_dir_all(&epoch1).unwrap();
    for f in ["weights.safetensors", "config.json"] {
        std::fs::copy(resumed.join(f), epoch1.join(f)).unwrap();
    }
    // Without --resume an existing run is not overwritten.
    let again = train(&resumed, &["--epochs", "2"]);
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("--resume"));
    ok(&train(&resumed, &["--epochs", "2", "--resume"]));
    let (a, b) = (
        tensors(&straight.join("weights.safetensors")),
        tensors(&resumed.join("weights.safetensors")),
    );
    assert_eq!(a.len(), b.len());
    for (k, t) in &a {
        assert_eq!(max_diff(t, &b[k]), 0.0, "{k} differs after resuming");
    }
    // The log has both epochs and every term; the curve and the config are written.
    let log = std::fs::read_to_string(resumed.join("log.csv")).unwrap();
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(lines.len(), 3, "{log}");
    for col in [
        "train_loss",
        "train_l_v",
        "train_l_h",
        "train_l_o",
        "val_loss",
        "val_prior_touch",
        "val_prior_pair_cm",
    ] {
        assert!(lines[0].split(',').any(|c| c == col), "{col} missing: {}", lines[0]);
    }
    assert!(std::fs::metadata(resumed.join("loss.png")).unwrap().len() > 1000);
    let config = run_config(&resumed);
    assert_eq!(config["epochs_done"], 2);
    // Different options are refused on resume.
    let other = train(&resumed, &["--epochs", "3", "--resume", "--lambda-h", "10"]);
    assert!(!other.status.success() && String::from_utf8_lossy(&other.stderr).contains("other options"));
    // Killed after its last checkpoint but before its outputs: they are epoch 1's, and resuming
    // the finished run brings them to the checkpoint's.
    for f in ["weights.safetensors", "config.json"] {
        std::fs::copy(epoch1.join(f), resumed.join(f)).unwrap();
    }
    ok(&train(&resumed, &["--epochs", "2", "--resume"]));
    let b = tensors(&resumed.join("weights.safetensors"));
    for (k, t) in &a {
        assert_eq!(max_diff(t, &b[k]), 0.0, "{k} not restored from the checkpoint");
    }
    let config = run_config(&resumed);
    assert_eq!(config["epochs_done"], 2);
}

#[test]
fn ablation_switches_choose_the_logged_terms() {
    let out = tmp("base_h");
    ok(&train(&out, &["--epochs", "1", "--losses", "base+h", "--lh", "gt"]));
    let header = std::fs::read_to_string(out.join("log.csv"))
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .to_string();
    assert!(
        header.contains("train_l_h") && !header.contains("train_l_o"),
        "{header}"
    );
    let config = std::fs::read_to_string(out.join("config.json")).unwrap();
    assert!(
        config.contains("\"lh_gt\": true") && config.contains("\"losses\": \"base+h\""),
        "{config}"
    );
}

#[test]
fn a_diverging_run_stops_with_a_clear_message() {
    let out = tmp("nan");
    let r = train(&out, &["--epochs", "3", "--lr", "1e30"]);
    assert!(!r.status.success());
    let msg = String::from_utf8_lossy(&r.stderr);
    assert!(
        msg.contains("not finite") && msg.contains("--lr") && !msg.contains("panicked"),
        "{msg}"
    );
}

#[test]
fn a_run_started_from_weights_begins_where_they_ended_and_records_its_frame() {
    let (first, second) = (tmp("init_first"), tmp("init_second"));
    ok(&train(&first, &["--epochs", "1"]));
    let weights = first.join("weights.safetensors");
    // A learning rate too small to move anything: the second run ends with the first's weights.
    ok(&train(
        &second,
        &["--epochs", "1", "--lr", "1e-30", "--init", weights.to_str().unwrap()],
    ));
    let (a, b) = (tensors(&weights), tensors(&second.join("weights.safetensors")));
    for (k, t) in &a {
        // BatchNorm's running statistics keep moving; the trained weights do not.
        if !k.contains("running") {
            assert!(
                max_diff(t, &b[k]) < 1e-6,
                "{k} differs from the weights it started from"
            );
        }
    }
    // Both record the canonical frame (the default), which generate reads back.
    let ckpt = grasptta_pointnet::Checkpoint::read(&weights).unwrap();
    assert_eq!(
        grasptta_pointnet::ObjectFrame::of_checkpoint(&ckpt).unwrap(),
        grasptta_pointnet::ObjectFrame::Canonical
    );
    // Weights of the other frame are refused as a start.
    let third = tmp("init_third");
    let r = train(
        &third,
        &[
            "--epochs",
            "1",
            "--frame",
            "centred",
            "--init",
            weights.to_str().unwrap(),
        ],
    );
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("--frame"));
}

#[test]
fn prior_codes_come_from_weights_that_carry_them_and_need_the_prior_terms() {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../grasptta/weights/cvae.safetensors");
    let shipped = shipped.to_str().unwrap();
    let first = tmp("prior_codes_first");
    ok(&train(&first, &["--epochs", "1"]));
    let bare = first.join("weights.safetensors");
    refused(
        &[
            "--epochs",
            "1",
            "--lambda-prior",
            "1",
            "--prior-codes",
            bare.to_str().unwrap(),
        ],
        "no posterior codes",
    );
    refused(&["--epochs", "1", "--prior-codes", shipped], "--lambda-prior");
    let run = tmp("prior_codes_run");
    ok(&train(
        &run,
        &["--epochs", "1", "--lambda-prior", "1", "--prior-codes", shipped],
    ));
    let config = run_config(&run);
    assert_eq!(config["options"]["prior_codes"], shipped, "{config}");
}

#[test]
fn prior_depth_points_are_recorded_and_refused_beyond_the_stored_points() {
    // The bundled set stores 3000 points per object.
    refused(
        &[
            "--epochs",
            "1",
            "--lambda-prior-depth",
            "1",
            "--prior-depth-points",
            "3001",
        ],
        "fewer than the prior depth term's 3001",
    );
    refused(&["--epochs", "1", "--prior-depth-points", "0"], "at least 1");
    let run = tmp("prior_depth_points_run");
    ok(&train(
        &run,
        &[
            "--epochs",
            "1",
            "--lambda-prior-depth",
            "1",
            "--prior-depth-points",
            "3000",
        ],
    ));
    let config = run_config(&run);
    assert_eq!(config["options"]["objective"]["prior_depth_points"], 3000, "{config}");
}

#[test]
fn canonical_weights_give_grasps_that_move_with_the_object() {
    use grasptta_geometry::frame::RigidMotion;
    use grasptta_geometry::io::{read_mesh, write_mesh};
    // A GraspCVAE trained briefly in the canonical frame (the default).
    let weights = tmp("canonical_weights");
    ok(&train(&weights, &["--epochs", "1"]));
    let dir = tmp("canonical_generate");
    std::fs::create_dir_all(&dir).unwrap();
    let mesh =
        read_mesh(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/objects/lemon.obj")).unwrap();
    // The same object turned by 100° about (1, 2, 3) and moved by 20 cm.
    let axis = [1.0, 2.0, 3.0].map(|a: f64| a / 14f64.sqrt() * 100f64.to_radians());
    let motion = RigidMotion {
        rotation: grasptta_mano::rodrigues::axis_angle_to_matrix(axis),
        translation: [0.2, -0.1, 0.05],
    };
    let moved = grasptta_geometry::Mesh {
        vertices: mesh.vertices.iter().map(|v| motion.apply_f32(*v)).collect(),
        triangles: mesh.triangles.clone(),
    };
    let (a, b) = (dir.join("a.obj"), dir.join("b.obj"));
    write_mesh(&a, &mesh, None).unwrap();
    write_mesh(&b, &moved, None).unwrap();
    let cvae = weights.join("weights.safetensors");
    for (object, out, frames) in [
        (&a, "out_a", "per-grasp"),
        (&b, "out_b", "per-grasp"),
        (&a, "out_fixed", "fixed"),
    ] {
        ok(&grasptta(&[
            "generate",
            "--object",
            object.to_str().unwrap(),
            "--cvae",
            cvae.to_str().unwrap(),
            "--tta",
            "none",
            "--grasps",
            "4",
            "--frames",
            frames,
            "--quiet",
            "--out",
            dir.join(out).to_str().unwrap(),
        ]));
    }
    let names: Vec<String> = (0..4).map(|i| format!("grasp_{i:03}.ply")).collect();
    // Per grasp, the four sign choices of the frame once each: the grasp left unturned is the
    // fixed frame's grasp of the same latent, the turned ones are elsewhere.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("out_a/a/grasps.json")).unwrap()).unwrap();
    let turns: Vec<&str> = report["tta"]["turns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    let mut sorted = turns.clone();
    sorted.sort();
    assert_eq!(sorted, ["none", "x", "y", "z"]);
    for (g, turn) in names.iter().zip(&turns) {
        let (turned, fixed) = (
            read_mesh(&dir.join("out_a/a").join(g)).unwrap(),
            read_mesh(&dir.join("out_fixed/a").join(g)).unwrap(),
        );
        let farthest = turned
            .vertices
            .iter()
            .zip(&fixed.vertices)
            .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>().sqrt())
            .fold(0f32, f32::max);
        match *turn {
            "none" => assert!(farthest < 1e-5, "{g}: {farthest} m from the fixed frame's grasp"),
            _ => assert!(farthest > 5e-3, "{g}, turned {turn}: the fixed frame's grasp"),
        }
    }
    // The grasps of the moved object are the grasps of the object, moved.
    for g in &names {
        let ha = read_mesh(&dir.join("out_a/a").join(g)).unwrap();
        let hb = read_mesh(&dir.join("out_b/b").join(g)).unwrap();
        let worst = ha
            .vertices
            .iter()
            .zip(&hb.vertices)
            .map(|(p, q)| {
                let m = motion.apply_f32(*p);
                (0..3).map(|k| (m[k] - q[k]).powi(2)).sum::<f32>().sqrt()
            })
            .fold(0f32, f32::max);
        assert!(worst < 1e-3, "{g}: a vertex is {worst} m from the moved grasp's");
    }
}
