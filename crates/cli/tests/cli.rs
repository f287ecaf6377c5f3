//! The `grasptta` binary end to end: import the fixture pickle, pose it from a parameter file,
//! and compare the exported mesh with the independent numpy implementation's vertices.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;

fn grasptta(args: &[impl AsRef<std::ffi::OsStr>]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_grasptta"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/mano")
}

fn tmp(name: &str) -> PathBuf {
    common::scratch("cli").join(name)
}

/// A scratch folder `name` holding copies of `files` from the bundled `data/objects`.
fn real_objects(name: &str, files: &[&str]) -> PathBuf {
    let dir = tmp(name);
    std::fs::create_dir_all(&dir).unwrap();
    let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/objects");
    for f in files {
        std::fs::copy(real.join(f), dir.join(f)).unwrap();
    }
    dir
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
fn a_full_disk_is_an_error_not_a_panic() {
    // /dev/full fails every write with ENOSPC: as standard output, and as an output file
    // (which must stay the device: a temporary file renamed over it would replace it).
    let full = Path::new("/dev/full");
    if !full.exists() {
        return;
    }
    let out = Command::new(env!("CARGO_BIN_EXE_grasptta"))
        .args(["hand", "info", "--json"])
        .stdout(std::fs::OpenOptions::new().write(true).open(full).unwrap())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("standard output") && err.contains("No space left") && !err.contains("panicked"),
        "{err}"
    );
    let out = grasptta(&["hand", "render", "--size", "64", "--out", "/dev/full"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("/dev/full") && err.contains("No space left"), "{err}");
    assert!(!std::fs::metadata(full).unwrap().is_file());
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

/// A procedural mug on which parry's exact hulls fail inside the convex decomposition (the 257th
/// object of `synth --objects 1600 --seed 2`): the failure is caught and the hull stands in; the
/// user sees one line, not a panic with a backtrace.
#[test]
fn a_decomposition_that_parry_gives_up_on_is_one_line_not_a_panic() {
    use grasptta_geometry::{io::write_mesh, shapes};
    let dir = tmp("parry");
    std::fs::create_dir_all(&dir).unwrap();
    let mug = dir.join("mug.ply");
    let mesh = grasptta_dataset::objects::generate(grasptta_dataset::objects::Family::Mug, 2 * 1_000_003 + 256);
    write_mesh(&mug, &mesh, None).unwrap();
    let hand = dir.join("ball.obj");
    write_mesh(&hand, &shapes::uv_sphere([0.3, 0.0, 0.0], 0.02, 12, 24), None).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_grasptta"))
        .args([
            "evaluate",
            "--object",
            mug.to_str().unwrap(),
            "--hand-mesh",
            hand.to_str().unwrap(),
        ])
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("note: parry3d gave up on degenerate geometry"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("panicked") && !stderr.contains("backtrace"),
        "{stderr}"
    );
}

#[test]
fn evaluate_reports_closed_form_depth_and_refuses_millimetres() {
    use grasptta_geometry::{io::write_mesh, shapes};
    let dir = tmp("eval");
    let grasps = dir.join("grasps");
    std::fs::create_dir_all(&grasps).unwrap();
    let object = dir.join("box.obj");
    write_mesh(&object, &shapes::cuboid([-0.03, -0.03, -0.06], [0.03, 0.03, 0.0]), None).unwrap();
    // Two "hands": spheres pushed 4 mm and 9 mm into the box's top face.
    for (name, d) in [("a.obj", 0.004f32), ("b.ply", 0.009)] {
        write_mesh(
            &grasps.join(name),
            &shapes::uv_sphere([0.0, 0.0, 0.02 - d], 0.02, 24, 48),
            None,
        )
        .unwrap();
    }
    let out = grasptta(&[
        "evaluate",
        "--object",
        object.to_str().unwrap(),
        "--dir",
        grasps.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let depths: Vec<f64> = report["grasps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["penetration_depth_cm"].as_f64().unwrap())
        .collect();
    assert!(
        (depths[0] - 0.4).abs() < 1e-3 && (depths[1] - 0.9).abs() < 1e-3,
        "{depths:?}"
    );
    assert!((report["summary"]["penetration_depth_cm"]["mean"].as_f64().unwrap() - 0.65).abs() < 1e-3);
    assert!(
        report["grasps"][0]["fingers_in_contact"].is_null(),
        "a sphere has no fingers"
    );
    // The same box in millimetres is refused, naming the file and the scale.
    let mm = dir.join("box_mm.obj");
    write_mesh(&mm, &shapes::cuboid([-30.0, -30.0, -60.0], [30.0, 30.0, 0.0]), None).unwrap();
    let out = grasptta(&[
        "evaluate",
        "--object",
        mm.to_str().unwrap(),
        "--hand-mesh",
        grasps.join("a.obj").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("box_mm.obj") && err.contains("--scale 0.001"),
        "{err}"
    );
    // With --scale it is accepted and gives the same depth.
    let out = grasptta(&[
        "evaluate",
        "--object",
        mm.to_str().unwrap(),
        "--scale",
        "0.001",
        "--hand-mesh",
        grasps.join("a.obj").to_str().unwrap(),
        "--json",
    ]);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!((report["grasps"][0]["penetration_depth_cm"].as_f64().unwrap() - 0.4).abs() < 1e-3);
}

#[test]
fn evaluate_and_report_write_table1_the_csv_and_the_plot() {
    use grasptta_geometry::{io::write_mesh, shapes};
    let dir = tmp("report");
    let object = dir.join("box.obj");
    write_mesh(&object, &shapes::cuboid([-0.03, -0.03, -0.06], [0.03, 0.03, 0.0]), None).unwrap();
    // Set "near": spheres 2, 5 and 8 mm into the top face; set "far": one sphere 2 cm above.
    let mut results = Vec::new();
    for (set, depths) in [("near", vec![0.002f32, 0.005, 0.008]), ("far", vec![-0.02])] {
        let grasps = dir.join(set);
        std::fs::create_dir_all(&grasps).unwrap();
        for (i, d) in depths.iter().enumerate() {
            let sphere = shapes::uv_sphere([0.0, 0.0, 0.02 - d], 0.02, 24, 48);
            write_mesh(&grasps.join(format!("{i}.obj")), &sphere, None).unwrap();
        }
        let json = dir.join(format!("{set}.json"));
        let csv = dir.join(format!("{set}.csv"));
        let out = grasptta(&[
            "evaluate",
            "--object",
            object.to_str().unwrap(),
            "--dir",
            grasps.to_str().unwrap(),
            "--json",
            "--csv",
            csv.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        std::fs::write(&json, &out.stdout).unwrap();
        // The CSV has the JSON's values, one row per grasp.
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        let rows: Vec<Vec<&str>> = text.lines().skip(1).map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), depths.len());
        for (row, g) in rows.iter().zip(report["grasps"].as_array().unwrap()) {
            let depth: f64 = row[1].parse().unwrap();
            assert_eq!(depth, g["penetration_depth_cm"].as_f64().unwrap());
        }
        results.push(json);
    }
    let (table_md, table_csv, plot) = (dir.join("t.md"), dir.join("t.csv"), dir.join("fig9.png"));
    let out = grasptta(&[
        "report",
        results[0].to_str().unwrap(),
        results[1].to_str().unwrap(),
        "--label",
        "Near",
        "--label",
        "Far",
        "--table",
        table_md.to_str().unwrap(),
        "--table",
        table_csv.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let md = std::fs::read_to_string(&table_md).unwrap();
    assert!(md.starts_with("| | | Near | Far |"), "{md}");
    // Depth: the closed-form mean (2 + 5 + 8) / 3 mm = 0.50 cm, and 0 for the far set;
    // contact ratio 100 % and 0 %.
    let csv = std::fs::read_to_string(&table_csv).unwrap();
    assert!(csv.contains("Penetration: Depth (cm) ↓,0.50,0.00"), "{csv}");
    assert!(csv.contains("Contact: Ratio (%) ↑,100.00,0.00"), "{csv}");
    let png = std::fs::read(&plot).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // A bad table name is refused before any work.
    let out = grasptta(&["report", results[0].to_str().unwrap(), "--table", "t.txt"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains(".md or .csv"));
}

#[test]
fn gravity_and_config_override_the_simulation() {
    use grasptta_geometry::{io::write_mesh, shapes};
    let dir = tmp("gravity");
    let object = dir.join("cube.obj");
    let floor = dir.join("floor.obj");
    write_mesh(&object, &shapes::cuboid([-0.02; 3], [0.02; 3]), None).unwrap();
    // A fixed slab 0.5 mm under the cube.
    write_mesh(&floor, &shapes::cuboid([-0.1, -0.1, -0.04], [0.1, 0.1, -0.0205]), None).unwrap();
    let displacement = |extra: &[&str]| -> f64 {
        let mut args = vec![
            "evaluate",
            "--object",
            object.to_str().unwrap(),
            "--hand-mesh",
            floor.to_str().unwrap(),
            "--json",
        ];
        args.extend_from_slice(extra);
        let out = grasptta(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        report["grasps"][0]["simulation_displacement_cm"].as_f64().unwrap()
    };
    // Semi-implicit Euler free fall over n steps of 1/240 s: 9.8 · dt² · n(n + 1)/2.
    let fall = |n: f64| 100.0 * 9.8 / 240f64.powi(2) * n * (n + 1.0) / 2.0;
    assert!(displacement(&[]) < 0.1, "resting on the floor");
    let up = displacement(&["--gravity", "0,0,1"]);
    assert!((up - fall(35.0)).abs() < 0.01, "{up}");
    let longer = displacement(&["--gravity", "0,0,1", "--config", r#"{"simulation": {"steps": 70}}"#]);
    assert!((longer - fall(70.0)).abs() < 0.02, "{longer}");
    let out = grasptta(&[
        "evaluate",
        "--object",
        object.to_str().unwrap(),
        "--hand-mesh",
        floor.to_str().unwrap(),
        "--config",
        r#"{"simulation": {"stpes": 70}}"#,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("stpes"), "{err}");
    let out = grasptta(&[
        "evaluate",
        "--object",
        object.to_str().unwrap(),
        "--hand-mesh",
        floor.to_str().unwrap(),
        "--config",
        r#"{"voxel_pitch_m": 0}"#,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("voxel_pitch_m must be in"),
        "{err}"
    );
}

#[test]
fn shards_of_a_folder_merge_into_the_whole() {
    use grasptta_geometry::{io::write_mesh, shapes};
    let dir = tmp("shards");
    let grasps = dir.join("grasps");
    std::fs::create_dir_all(&grasps).unwrap();
    let object = dir.join("box.obj");
    write_mesh(&object, &shapes::cuboid([-0.03, -0.03, -0.06], [0.03, 0.03, 0.0]), None).unwrap();
    for (i, d) in [0.001f32, 0.002, 0.003, 0.004, 0.005].iter().enumerate() {
        let sphere = shapes::uv_sphere([0.0, 0.0, 0.02 - d], 0.02, 16, 32);
        write_mesh(&grasps.join(format!("{i}.obj")), &sphere, None).unwrap();
    }
    let mut parts = Vec::new();
    for (shard, expect) in [("0/2", 3), ("1/2", 2)] {
        let out = grasptta(&[
            "evaluate",
            "--object",
            object.to_str().unwrap(),
            "--dir",
            grasps.to_str().unwrap(),
            "--shard",
            shard,
            "--json",
        ]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(r["grasps"].as_array().unwrap().len(), expect, "shard {shard}");
        let path = dir.join(format!("part{}.json", parts.len()));
        std::fs::write(&path, &out.stdout).unwrap();
        parts.push(path);
    }
    let merged = dir.join("all.json");
    let out = grasptta(&[
        "merge",
        parts[0].to_str().unwrap(),
        parts[1].to_str().unwrap(),
        "-o",
        merged.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&merged).unwrap()).unwrap();
    let depths: Vec<f64> = r["grasps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["penetration_depth_cm"].as_f64().unwrap())
        .collect();
    // All five, in file order: 1 … 5 mm, mean 0.3 cm.
    assert_eq!(depths.len(), 5);
    for (d, want) in depths.iter().zip([0.1, 0.2, 0.3, 0.4, 0.5]) {
        assert!((d - want).abs() < 1e-3, "{depths:?}");
    }
    assert!((r["summary"]["penetration_depth_cm"]["mean"].as_f64().unwrap() - 0.3).abs() < 1e-3);
    // Parts computed with other settings do not merge.
    let other = dir.join("other.json");
    let out = grasptta(&[
        "evaluate",
        "--object",
        object.to_str().unwrap(),
        "--dir",
        grasps.to_str().unwrap(),
        "--gravity",
        "0,1,0",
        "--json",
    ]);
    std::fs::write(&other, &out.stdout).unwrap();
    let out = grasptta(&[
        "merge",
        parts[0].to_str().unwrap(),
        other.to_str().unwrap(),
        "-o",
        "x.json",
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("other settings"));
    // A part given twice, or two parts that hold the same grasp, would count grasps twice.
    let copy = dir.join("copy.json");
    std::fs::copy(&parts[1], &copy).unwrap();
    for second in [&parts[1], &copy] {
        let out = grasptta(&[
            "merge",
            parts[0].to_str().unwrap(),
            parts[1].to_str().unwrap(),
            second.to_str().unwrap(),
            "-o",
            dir.join("twice.json").to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains("both hold grasp"), "{err}");
        assert!(err.contains(&format!("'{}'", second.display())), "{err}");
    }
    assert!(!dir.join("twice.json").exists());
}

#[test]
fn synth_writes_a_grasp_set_whose_contact_maps_and_scales_check_out() {
    use grasptta_dataset::objects::Split;
    use grasptta_dataset::shards::GraspSet;
    let dir = tmp("synth");
    let _ = std::fs::remove_dir_all(&dir);
    let out = grasptta(&[
        "synth",
        "--objects",
        "3",
        "--grasps-per-object",
        "2",
        "--points",
        "400",
        "--seed",
        "4",
        "--out",
        dir.to_str().unwrap(),
        "--config",
        r#"{"candidates": 6, "iterations": 60}"#,
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // stderr is not a terminal here: progress comes as plain lines, one per chunk of objects.
    assert!(stderr.contains("3/3 objects, "), "no progress line in: {stderr}");
    let set = GraspSet::open(&dir).unwrap();
    assert_eq!(set.manifest.objects.len(), 3);
    assert_eq!(set.manifest.points_per_object, 400);
    let mut grasps = Vec::new();
    for split in [Split::Train, Split::Val, Split::Test, Split::OutOfDomain] {
        grasps.extend(set.read_split(split).unwrap());
    }
    assert!(!grasps.is_empty() && grasps.len() <= 6, "{}", grasps.len());
    for g in &grasps {
        let mesh = grasptta_geometry::io::read_mesh(&set.object_path(g.object_id).unwrap()).unwrap();
        let (lo, hi) = mesh.bounds();
        let diagonal = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum::<f32>().sqrt();
        assert!((g.object_scale - diagonal).abs() < 1e-6);
        // Ω of a few object points from their nearest hand vertex, by brute force.
        for (p, &omega) in g.object_points.iter().zip(&g.contact_map).step_by(37) {
            let d2 = g
                .hand_vertices
                .iter()
                .map(|v| (0..3).map(|k| (v[k] - p[k]).powi(2)).sum::<f32>())
                .fold(f32::MAX, f32::min);
            let d_cm = 100.0 * (d2 as f64).sqrt();
            let want = 2.0 / (1.0 + (2.0 * d_cm).exp());
            assert!((omega as f64 - want).abs() < 1e-5, "{omega} vs {want}");
        }
        assert!(g.metrics.fingers_in_contact.unwrap() >= 3);
    }
    for file in ["summary.json", "summary.md", "sheet.png"] {
        assert!(dir.join(file).is_file(), "{file}");
    }
}

#[test]
fn synth_shards_merge_into_the_single_run() {
    use grasptta_dataset::objects::Split;
    use grasptta_dataset::shards::GraspSet;
    let dir = tmp("synth_shards");
    let _ = std::fs::remove_dir_all(&dir);
    let run = |out: &Path, shard: Option<&str>| {
        let mut args = vec![
            "synth",
            "--objects",
            "4",
            "--grasps-per-object",
            "2",
            "--points",
            "200",
            "--seed",
            "2",
            "--out",
            out.to_str().unwrap(),
            "--config",
            r#"{"candidates": 4, "iterations": 40}"#,
        ];
        if let Some(s) = shard {
            args.extend(["--shard", s]);
        }
        let o = grasptta(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    run(&dir.join("whole"), None);
    run(&dir.join("part0"), Some("0/2"));
    run(&dir.join("part1"), Some("1/2"));
    let merged = dir.join("merged");
    let o = grasptta(&[
        "merge",
        dir.join("part0").to_str().unwrap(),
        dir.join("part1").to_str().unwrap(),
        "-o",
        merged.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The same grasps of the same objects (by mesh path), in another order.
    let grasps = |root: &Path| {
        let set = GraspSet::open(root).unwrap();
        let mut all: Vec<(String, Vec<u32>)> = [Split::Train, Split::Val, Split::Test, Split::OutOfDomain]
            .iter()
            .flat_map(|&s| set.read_split(s).unwrap())
            .map(|g| {
                let path = set.manifest.objects[g.object_id as usize].path.clone();
                assert!(root.join(&path).is_file(), "{path}");
                (path, g.mano_params.iter().map(|x| x.to_bits()).collect())
            })
            .collect();
        all.sort();
        all
    };
    let whole = grasps(&dir.join("whole"));
    assert!(!whole.is_empty());
    assert_eq!(grasps(&merged), whole);
}

#[test]
fn synth_plans_on_a_folder_of_real_open_and_split_meshes() {
    use grasptta_dataset::objects::Split;
    use grasptta_dataset::shards::GraspSet;
    use grasptta_dataset::synth::Acceptance;
    let dir = tmp("synth_meshes");
    let _ = std::fs::remove_dir_all(&dir);
    let meshes = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/objects");
    let out = grasptta(&[
        "synth",
        "--meshes",
        meshes.to_str().unwrap(),
        "--grasps-per-object",
        "2",
        "--points",
        "200",
        "--out",
        dir.to_str().unwrap(),
        "--config",
        r#"{"candidates": 6, "iterations": 60}"#,
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // stderr is not a terminal here: progress comes as plain lines, one per chunk of objects.
    assert!(stderr.contains("3/3 objects, "), "no progress line in: {stderr}");
    let set = GraspSet::open(&dir).unwrap();
    // The mug (open), the can (separate parts) and the lemon, copied into the set.
    let mut names: Vec<&str> = set.manifest.objects.iter().map(|o| o.path.as_str()).collect();
    names.sort();
    assert_eq!(
        names,
        ["objects/lemon.obj", "objects/pybullet_mug.obj", "objects/soda_can.obj"]
    );
    let grasps: Vec<_> = [Split::Train, Split::Val, Split::Test]
        .iter()
        .flat_map(|&s| set.read_split(s).unwrap())
        .collect();
    assert!(!grasps.is_empty());
    assert!(grasps.iter().all(|g| Acceptance::default().accepts(&g.metrics)));
}

/// The reference-layout MANO layer of the bundled hand.
fn bundled_layer() -> grasptta_mano::ManoLayer {
    let model = grasptta_mano::format::load_hand(None).unwrap();
    grasptta_mano::ManoLayer::new(
        &model,
        grasptta_mano::LayerOptions::reference(),
        candle_core::DType::F32,
        &candle_core::Device::Cpu,
    )
    .unwrap()
}

/// Checks one object's `generate` output: every written hand is what its parameters give, and
/// its metrics are what the metrics crate gives on the written meshes; `before` grasps were
/// measured before adaptation.
fn check_generated(dir: &Path, grasps: usize, iterations: usize, before: usize) -> serde_json::Value {
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("grasps.json")).unwrap()).unwrap();
    let object = grasptta_geometry::io::read_mesh(&dir.join("object.ply")).unwrap();
    let ctx = grasptta_metrics::ObjectContext::new(&object, grasptta_metrics::MetricsConfig::default()).unwrap();
    let layer = bundled_layer();
    let list = report["grasps"].as_array().unwrap();
    assert_eq!(list.len(), grasps);
    for g in list {
        let hand = grasptta_geometry::io::read_mesh(&dir.join(g["file"].as_str().unwrap())).unwrap();
        let p: Vec<f32> = g["mano_params"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        let p = candle_core::Tensor::from_vec(p, (1, 61), &candle_core::Device::Cpu).unwrap();
        let v = layer
            .forward(&grasptta_mano::ManoParams::from_reference_vector(&p).unwrap())
            .unwrap()
            .vertices;
        let v: Vec<Vec<f32>> = v.squeeze(0).unwrap().to_vec2().unwrap();
        for (a, b) in v.iter().zip(&hand.vertices) {
            assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-5), "{a:?} vs {b:?}");
        }
        let m = ctx.evaluate(&hand, None).unwrap();
        let depth = g["penetration_depth_cm"].as_f64().unwrap();
        assert!(
            (depth - m.penetration_depth_cm).abs() < 1e-3,
            "{depth} vs {}",
            m.penetration_depth_cm
        );
    }
    let tta = &report["tta"];
    // The loss at the start and after each step.
    assert_eq!(tta["losses"].as_array().unwrap().len(), iterations + 1);
    assert_eq!(tta["before"].as_array().unwrap().len(), before);
    assert!(dir.join("sheet.png").is_file());
    report
}

#[test]
fn the_demo_adapts_and_measures_grasps_of_two_real_objects() {
    let dir = tmp("demo");
    let out = grasptta(&["demo", "--out", dir.to_str().unwrap(), "--grasps", "3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("| Penetration | Depth (cm) ↓ |") && stdout.contains("TTA (offline)"),
        "{stdout}"
    );
    for name in ["pybullet_mug", "soda_can"] {
        let r = check_generated(&dir.join(name), 3, 10, 3);
        assert_eq!(r["tta"]["config"]["mode"], "offline");
    }
    let all: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("all.json")).unwrap()).unwrap();
    assert_eq!(all["objects"].as_array().unwrap().len(), 2);
    assert_eq!(all["summary"]["grasps"], 6);
    assert!(dir.join("hand_pinch.png").is_file());
}

#[test]
fn generate_skips_bad_objects_says_why_and_its_shards_merge() {
    let objects = real_objects("gen_objects", &["lemon.obj", "soda_can.obj"]);
    let fast = ["--grasps", "2", "--iterations", "2", "--tta-batch", "4", "--quiet"];
    let run = |extra: &[&str], out: &Path| {
        let mut a = vec![
            "generate",
            "--objects",
            objects.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend(fast);
        a.extend(extra);
        grasptta(&a)
    };
    let whole = tmp("gen_whole");
    assert!(run(&["--measure-before"], &whole).status.success());
    check_generated(&whole.join("lemon"), 2, 2, 2);
    let parts: Vec<PathBuf> = (0..2)
        .map(|i| {
            let out = tmp(&format!("gen_part{i}"));
            let shard = format!("{i}/2");
            assert!(run(&["--shard", &shard, "--measure-before"], &out).status.success());
            out.join("all.json")
        })
        .collect();
    let merged = tmp("gen_merged.json");
    let m = grasptta(&[
        "merge",
        parts[0].to_str().unwrap(),
        parts[1].to_str().unwrap(),
        "-o",
        merged.to_str().unwrap(),
    ]);
    assert!(m.status.success(), "{}", String::from_utf8_lossy(&m.stderr));
    let read = |p: &Path| -> serde_json::Value { serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap() };
    let (merged, whole_all) = (read(&merged), read(&whole.join("all.json")));
    // The merged shards are the whole run (to rounding: the metrics sum in parallel).
    fn close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| close(v, w)))
            }
            (serde_json::Value::Number(x), serde_json::Value::Number(y)) => {
                let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                (x - y).abs() <= 1e-9 * (1.0 + x.abs())
            }
            _ => a == b,
        }
    }
    for key in ["summary", "summary_before"] {
        assert!(whole_all[key].is_object(), "{key} missing");
        assert!(
            close(&merged[key], &whole_all[key]),
            "{} vs {}",
            merged[key],
            whole_all[key]
        );
    }
    assert_eq!(merged["objects"].as_array().unwrap().len(), 2);
    // A merged part given twice is refused.
    let twice = grasptta(&[
        "merge",
        parts[0].to_str().unwrap(),
        parts[0].to_str().unwrap(),
        "-o",
        tmp("x.json").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&twice.stderr);
    assert!(!twice.status.success() && err.contains("both hold object"), "{err}");

    // A broken mesh and one in millimetres: reported by name, skipped, the rest still run.
    std::fs::write(objects.join("broken.obj"), "v 0 0 0\nf 1 2 3\n").unwrap();
    let mm = grasptta_geometry::io::read_mesh(&objects.join("lemon.obj")).unwrap();
    let scaled = grasptta_geometry::Mesh {
        vertices: mm.vertices.iter().map(|v| v.map(|c| c * 1000.0)).collect(),
        triangles: mm.triangles.clone(),
    };
    grasptta_geometry::io::write_mesh(&objects.join("lemon_mm.ply"), &scaled, None).unwrap();
    let out_dir = tmp("gen_bad");
    let out = run(&[], &out_dir);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a failed object must fail the run");
    assert!(
        stderr.contains("broken.obj") && stderr.contains("lemon_mm.ply") && stderr.contains("--scale"),
        "{stderr}"
    );
    assert!(stderr.contains("2 of 4 objects failed"), "{stderr}");
    check_generated(&out_dir.join("soda_can"), 2, 2, 0);
    let one = grasptta(&[
        "generate",
        "--object",
        objects.join("lemon.obj").to_str().unwrap(),
        "--tta",
        "sideways",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&one.stderr).contains("--tta 'sideways'"));
}

/// Every value of a JSON document except timings (keys naming seconds or rates), which are
/// the only fields allowed to differ between runs.
fn without_timings(v: &serde_json::Value) -> serde_json::Value {
    match v {
        serde_json::Value::Object(m) => m
            .iter()
            .filter(|(k, _)| !k.contains("second") && !k.contains("time"))
            .map(|(k, v)| (k.clone(), without_timings(v)))
            .collect(),
        serde_json::Value::Array(a) => a.iter().map(without_timings).collect(),
        other => other.clone(),
    }
}

/// The same seed gives the same outputs with one thread and with two (`RAYON_NUM_THREADS`):
/// `synth`, `generate` and `evaluate`, every file byte for byte, JSON up to its timings.
#[test]
fn outputs_do_not_depend_on_the_thread_count() {
    let lemon = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/objects/lemon.obj");
    let lemon = lemon.to_str().unwrap();
    let mut trees = Vec::new();
    for threads in ["1", "2"] {
        let dir = tmp(&format!("threads{threads}"));
        let run = |args: &[&str]| {
            let out = Command::new(env!("CARGO_BIN_EXE_grasptta"))
                .env("RAYON_NUM_THREADS", threads)
                .args(args)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{args:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            out.stdout
        };
        let d = |name: &str| dir.join(name).to_str().unwrap().to_string();
        run(&[
            "synth",
            "--objects",
            "2",
            "--grasps-per-object",
            "2",
            "--seed",
            "3",
            "--out",
            &d("synth"),
        ]);
        run(&[
            "generate",
            "--object",
            lemon,
            "--grasps",
            "3",
            "--seed",
            "1",
            "--tta",
            "offline",
            "--out",
            &d("gen"),
            "--quiet",
        ]);
        let hands = dir.join("hands");
        std::fs::create_dir_all(&hands).unwrap();
        for e in std::fs::read_dir(dir.join("gen/lemon")).unwrap() {
            let e = e.unwrap().path();
            if e.file_name().unwrap().to_string_lossy().starts_with("grasp_") {
                std::fs::copy(&e, hands.join(e.file_name().unwrap())).unwrap();
            }
        }
        let evaluated = run(&["evaluate", "--object", lemon, "--dir", &d("hands"), "--json"]);
        std::fs::write(dir.join("evaluate.json"), evaluated).unwrap();
        trees.push(dir);
    }
    let files = files_under(&trees[0]);
    assert!(files.len() > 10, "{files:?}");
    for f in &files {
        let (a, b) = (
            std::fs::read(trees[0].join(f)).unwrap(),
            std::fs::read(trees[1].join(f)).unwrap(),
        );
        if f.extension().is_some_and(|e| e == "json") {
            // Paths name each run's own folder.
            let parse = |bytes: &[u8], root: &Path| {
                let text = String::from_utf8(bytes.to_vec()).unwrap();
                let text = text.replace(root.to_str().unwrap(), "ROOT");
                without_timings(&serde_json::from_str(&text).unwrap())
            };
            assert_eq!(parse(&a, &trees[0]), parse(&b, &trees[1]), "{}", f.display());
        } else {
            assert!(a == b, "{} differs between 1 and 2 threads", f.display());
        }
    }
}

/// The files under `dir` (every depth), as paths relative to it.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(p) = stack.pop() {
        for e in std::fs::read_dir(&p).unwrap() {
            let e = e.unwrap().path();
            if e.is_dir() {
                stack.push(e)
            } else {
                files.push(e.strip_prefix(dir).unwrap().to_path_buf())
            }
        }
    }
    files
}

/// Files under `dir` by relative path: bytes, JSON without its timings, minus `skip`.
fn tree(dir: &Path, skip: &[&str]) -> std::collections::BTreeMap<String, Vec<u8>> {
    files_under(dir)
        .into_iter()
        .map(|f| f.to_string_lossy().to_string())
        .filter(|name| !skip.contains(&name.as_str()))
        .map(|name| {
            let bytes = std::fs::read(dir.join(&name)).unwrap();
            let bytes = if name.ends_with(".json") {
                let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
                without_timings(&v).to_string().into_bytes()
            } else {
                bytes
            };
            (name, bytes)
        })
        .collect()
}

/// Starts the binary with `args`, kills it with SIGKILL after `delay`; whether it was still
/// running then.
fn killed_after(args: &[String], delay: std::time::Duration) -> bool {
    let mut child = Command::new(env!("CARGO_BIN_EXE_grasptta"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(delay);
    let running = child.try_wait().unwrap().is_none();
    if running {
        child.kill().unwrap();
    }
    child.wait().unwrap();
    running
}

/// A command to kill: its arguments before `--out`, the file that marks its output finished,
/// and the files that hold timings in a form JSON comparison does not strip.
struct Killed {
    name: &'static str,
    args: Vec<String>,
    mark: Option<&'static str>,
    timed: &'static [&'static str],
}

/// `synth`, `generate` and `train` killed with SIGKILL at random moments: what is left is never
/// taken for finished output (a manifest or all.json from an earlier run is gone once the new
/// run starts), and the same command again (`train` with `--resume` once a checkpoint exists)
/// ends with the outputs of an uninterrupted run, with no temporary file left.
#[test]
fn runs_killed_at_random_moments_restart_or_resume_to_the_same_outputs() {
    use rand::{Rng, SeedableRng};
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let objects = real_objects("killed_objects", &["lemon.obj", "cereal_box.obj"]);
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let grasps = root.join("data/grasps");
    let cases: [Killed; 3] = [
        Killed {
            name: "synth",
            args: s(&[
                "synth",
                "--objects",
                "3",
                "--grasps-per-object",
                "2",
                "--seed",
                "3",
                "--per-shard",
                "2",
            ]),
            mark: Some("manifest.json"),
            timed: &[],
        },
        Killed {
            name: "generate",
            args: s(&[
                "generate",
                "--objects",
                objects.to_str().unwrap(),
                "--grasps",
                "3",
                "--seed",
                "1",
                "--tta",
                "offline",
                "--quiet",
            ]),
            mark: Some("all.json"),
            timed: &[],
        },
        Killed {
            name: "train",
            args: s(&[
                "train",
                "cvae",
                "--data",
                grasps.to_str().unwrap(),
                "--limit",
                "8",
                "--batch",
                "4",
                "--points",
                "256",
                "--epochs",
                "8",
                "--quiet",
            ]),
            mark: None,
            // Per-epoch seconds: in the log and the checkpoint's state.
            timed: &["log.csv", "checkpoint.safetensors"],
        },
    ];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(14);
    for Killed {
        name,
        args,
        mark,
        timed,
    } in cases
    {
        let with_out = |dir: &Path| {
            let mut a = args.clone();
            a.extend(["--out".to_string(), dir.to_str().unwrap().to_string()]);
            a
        };
        let straight = tmp(&format!("killed_{name}_straight"));
        std::fs::remove_dir_all(&straight).ok();
        let start = std::time::Instant::now();
        let out = grasptta(&with_out(&straight));
        assert!(out.status.success(), "{name}: {}", String::from_utf8_lossy(&out.stderr));
        let took = start.elapsed();
        let want = tree(&straight, timed);
        for attempt in 0..3 {
            let dir = tmp(&format!("killed_{name}_{attempt}"));
            std::fs::remove_dir_all(&dir).ok();
            if let Some(mark) = mark {
                // An earlier run's finished output, which the killed run starts to replace.
                std::fs::create_dir_all(&dir).unwrap();
                std::fs::copy(straight.join(mark), dir.join(mark)).unwrap();
            }
            let delay = took.mul_f64(rng.random_range(0.2..0.9));
            let killed = killed_after(&with_out(&dir), delay);
            if let (Some(mark), true) = (mark, killed) {
                assert!(!dir.join(mark).exists(), "{name} killed after {delay:?} left a {mark}");
            }
            let mut again = with_out(&dir);
            if name == "train" && dir.join("checkpoint.safetensors").exists() {
                again.push("--resume".into());
            }
            let out = grasptta(&again);
            assert!(
                out.status.success(),
                "{name} after a kill at {delay:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            let got = tree(&dir, timed);
            assert_eq!(
                got.keys().collect::<Vec<_>>(),
                want.keys().collect::<Vec<_>>(),
                "{name} killed after {delay:?} (killed: {killed})"
            );
            for (file, bytes) in &want {
                assert!(&got[file] == bytes, "{name} killed after {delay:?}: {file} differs");
            }
        }
    }
}

/// `table4 --seeds 0,1` runs the table once per seed, each run as `--seed` alone makes it, and
/// its own table holds each column's mean over the two runs and the standard error of that
/// mean, which for two values is half their difference.
#[test]
fn table4_over_seeds_is_the_mean_of_its_seed_runs() {
    let objects = real_objects("t4_objects", &["lemon.obj"]);
    let run = |seed: &[&str], out: &Path| {
        let mut a = vec![
            "table4",
            "--objects",
            objects.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend([
            "--modes",
            "offline",
            "--grasps",
            "2",
            "--iterations",
            "2",
            "--tta-batch",
            "4",
        ]);
        a.extend(seed);
        let o = grasptta(&a);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let (seeds, single) = (tmp("t4_seeds"), tmp("t4_seed1"));
    run(&["--seeds", "0,1"], &seeds);
    run(&["--seed", "1"], &single);
    let read = |p: PathBuf| -> serde_json::Value { serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap() };
    let (s0, s1, alone) = (
        read(seeds.join("s0/table4.json")),
        read(seeds.join("s1/table4.json")),
        read(single.join("table4.json")),
    );
    assert_eq!(s1["rows"], alone["rows"]);
    assert_ne!(s0["rows"], s1["rows"], "two seeds, two draws");
    let over = read(seeds.join("table4.json"));
    let rows = over["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "w/o TTA and TTA-offline");
    for (r, row) in rows.iter().enumerate() {
        assert_eq!(row["label"], s0["rows"][r][0]);
        for name in [
            "penetration_volume_surface_cm3",
            "simulation_displacement_cm",
            "contact_ratio_pct",
        ] {
            let value = |t: &serde_json::Value| {
                let v = &t["rows"][r][1][name];
                v.get("mean").unwrap_or(v).as_f64().unwrap()
            };
            let (a, b) = (value(&s0), value(&s1));
            let column = row["columns"]
                .as_array()
                .unwrap()
                .iter()
                .find(|c| c["name"] == name)
                .unwrap();
            let got = |k: &str| column[k].as_f64().unwrap();
            assert!(
                (got("mean") - (a + b) / 2.0).abs() < 1e-12,
                "{name}: {} vs {a}, {b}",
                got("mean")
            );
            assert!((got("standard_error") - (a - b).abs() / 2.0).abs() < 1e-12, "{name}");
        }
    }
    let table = std::fs::read_to_string(seeds.join("table4.md")).unwrap();
    assert!(table.starts_with("Mean over 2 seeds"), "{table}");
    // --seed and --seeds together are refused, and so is a seed given twice.
    let o = grasptta(&[
        "table4",
        "--objects",
        objects.to_str().unwrap(),
        "--seed",
        "1",
        "--seeds",
        "0,1",
        "--out",
        "x",
    ]);
    assert!(!o.status.success());
    let o = grasptta(&[
        "table4",
        "--objects",
        objects.to_str().unwrap(),
        "--seeds",
        "0,1,0",
        "--out",
        "x",
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("seed 0 is given twice"));
}

/// A suite run with figures (name, ms) on a GEMM of `kernel_ms`, as `bench suite --out` writes.
fn bench_run(path: &Path, figures: &[(&str, f64)], kernel_ms: f64) {
    let figures: Vec<serde_json::Value> = figures
        .iter()
        .map(|&(name, ms)| {
            serde_json::json!({"name": name, "ms": ms, "kernel": "gemm", "kernel_ms": kernel_ms, "ratio": ms / kernel_ms})
        })
        .collect();
    let run = serde_json::json!({"schema": 1, "label": "", "unix_time": 0, "profile": "release", "threads": 2,
        "figures": figures, "seconds": 1.0});
    std::fs::write(path, run.to_string()).unwrap();
}

#[test]
fn bench_check_fails_naming_the_slower_figure_and_plot_draws_the_history() {
    let (baseline, slow, fast_machine, other) = (
        tmp("baseline.json"),
        tmp("slow.json"),
        tmp("fast.json"),
        tmp("other.json"),
    );
    bench_run(&baseline, &[("mano", 2.0), ("generate", 100.0)], 1.0);
    bench_run(&slow, &[("mano", 2.1), ("generate", 140.0)], 1.0);
    // Half the times on a machine whose kernel is twice as fast: the same ratios.
    bench_run(&fast_machine, &[("mano", 1.0), ("generate", 50.0)], 0.5);
    let check = |runs: &[&Path]| {
        let mut args = vec!["bench".to_string(), "check".into()];
        args.extend(runs.iter().map(|p| p.display().to_string()));
        args.extend(["--baseline".into(), baseline.display().to_string()]);
        grasptta(&args)
    };
    let out = check(&[&slow]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("generate: 40 % slower"), "{err}");
    assert!(!err.contains("mano:"), "{err}");
    assert!(check(&[&fast_machine]).status.success());
    // Over the tolerance in one run of two: not a regression.
    assert!(check(&[&slow, &fast_machine]).status.success());
    // On another CPU only gross regressions fail: 40 % passes, 2.5× does not.
    let on = |path: &Path, cpu: &str| {
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        v["cpu"] = cpu.into();
        std::fs::write(path, v.to_string()).unwrap();
    };
    let much_slower = tmp("much_slower.json");
    bench_run(&much_slower, &[("mano", 2.0), ("generate", 250.0)], 1.0);
    on(&baseline, "CPU A");
    on(&slow, "CPU B");
    on(&much_slower, "CPU B");
    let out = check(&[&slow]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
    assert!(String::from_utf8_lossy(&out.stdout).contains("measured on CPU A and this run on CPU B"));
    let out = check(&[&much_slower]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("generate: 150 % slower"));
    on(&slow, "CPU A");
    // A run of another build is refused, not compared.
    let text = std::fs::read_to_string(&slow)
        .unwrap()
        .replace("\"release\"", "\"debug\"");
    std::fs::write(&other, text).unwrap();
    let out = check(&[&other]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("debug build"));

    let history = tmp("history.jsonl");
    let lines: Vec<String> = [&baseline, &slow, &fast_machine]
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    std::fs::write(&history, lines.join("\n") + "\n").unwrap();
    let png = tmp("history.png");
    let out = grasptta(&[
        "bench",
        "plot",
        "--history",
        history.to_str().unwrap(),
        "--baseline",
        baseline.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
}
