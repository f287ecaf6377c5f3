//! A seeded fuzz harness on stable Rust: every file parser and every `--config` schema driven
//! with mutations of real inputs (the fixtures and bundled data), each run caught with
//! `catch_unwind`. An input may be refused — that is the point — but nothing may panic, and the
//! process runs under an address-space limit, so an allocation sized from a lying header aborts
//! the test instead of passing unnoticed.
//!
//! `cargo test --test fuzz` is the quick run (a few hundred inputs per target). The campaign is
//! the same test with more inputs per target and another seed (docs/reliability.md):
//! `GRASPTTA_FUZZ_INPUTS=20000 GRASPTTA_FUZZ_SEED=1 cargo test --release --test fuzz -- --nocapture`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

fn read(path: &str) -> Vec<u8> {
    std::fs::read(repo(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// Numbers that break size arithmetic, written where the seed had digits.
const EXTREME_TEXT: [&str; 10] = [
    "0",
    "-1",
    "4294967296",
    "18446744073709551616",
    "99999999999999999999999",
    "1e30",
    "-1e308",
    "nan",
    "inf",
    "2147483648",
];

/// Integers that break size arithmetic, written over binary fields.
const EXTREME_BINARY: [u64; 6] = [0, u64::MAX, 0x7fff_ffff, 0x8000_0000, 0xffff_ffff, 1 << 40];

/// One to four random mutations of `seed`: bit flips, special bytes, truncation, deletion,
/// insertion, duplication, extreme numbers over digits (text) or over 4/8-byte fields (binary).
/// Half the positions fall in the first 4 KiB, where headers are.
fn mutate(rng: &mut ChaCha8Rng, seed: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        if b.is_empty() {
            b.push(rng.random());
            continue;
        }
        let span = if rng.random_bool(0.5) {
            b.len().min(4096)
        } else {
            b.len()
        };
        let at = rng.random_range(0..span);
        match rng.random_range(0..8) {
            0 => b[at] ^= 1 << rng.random_range(0..8),
            1 => b[at] = [0u8, 0xff, 0x7f, 0x80, b'-', b'9', b'\n', b'('][rng.random_range(0..8)],
            2 => b.truncate(at),
            3 => {
                let n = rng.random_range(1..=64).min(b.len() - at);
                b.drain(at..at + n);
            }
            4 => {
                let bytes: Vec<u8> = (0..rng.random_range(1..=64)).map(|_| rng.random()).collect();
                b.splice(at..at, bytes);
            }
            5 => {
                let n = rng.random_range(1..=4096).min(b.len() - at);
                let chunk = b[at..at + n].to_vec();
                let to = rng.random_range(0..=b.len());
                b.splice(to..to, chunk);
            }
            6 => {
                // The run of digits at or after `at`, replaced by an extreme number.
                if let Some(start) = b[at..].iter().position(u8::is_ascii_digit).map(|p| at + p) {
                    let end = b[start..]
                        .iter()
                        .position(|c| !c.is_ascii_digit() && *c != b'.')
                        .map_or(b.len(), |p| start + p);
                    let text = EXTREME_TEXT[rng.random_range(0..EXTREME_TEXT.len())];
                    b.splice(start..end, text.bytes());
                }
            }
            _ => {
                let v = EXTREME_BINARY[rng.random_range(0..EXTREME_BINARY.len())];
                let width = if rng.random_bool(0.5) { 4 } else { 8 };
                let end = (at + width).min(b.len());
                b[at..end].copy_from_slice(&v.to_le_bytes()[..end - at]);
            }
        }
    }
    b
}

/// A parser under test: a name, the file name its inputs are written to (the extension picks
/// the format), its seeds, and the call (an `Err` is a refusal, which is fine).
struct Target {
    name: &'static str,
    file: &'static str,
    seeds: Vec<Vec<u8>>,
    inputs: u64,
    run: fn(&Path) -> Result<(), String>,
}

fn mesh_seeds() -> (Vec<u8>, Vec<u8>, Vec<u8>, Vec<u8>) {
    let obj = read("tests/fixtures/objects/lemon.obj");
    let dir = std::env::temp_dir().join(format!("grasptta-fuzz-seeds-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let lemon = grasptta_geometry::io::read_mesh(&repo("tests/fixtures/objects/lemon.obj")).unwrap();
    let ply = dir.join("lemon.ply");
    grasptta_geometry::io::write_mesh(&ply, &lemon, None).unwrap();
    let mut off = format!("OFF\n{} {} 0\n", lemon.vertices.len(), lemon.triangles.len());
    for v in &lemon.vertices {
        off += &format!("{} {} {}\n", v[0], v[1], v[2]);
    }
    for t in &lemon.triangles {
        off += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    // Binary STL: header, count, then per triangle a normal, three corners and 2 attribute bytes.
    let mut stl = vec![0u8; 80];
    stl.extend_from_slice(&(lemon.triangles.len() as u32).to_le_bytes());
    for t in &lemon.triangles {
        stl.extend_from_slice(&[0u8; 12]);
        for &i in t {
            for c in lemon.vertices[i as usize] {
                stl.extend_from_slice(&c.to_le_bytes());
            }
        }
        stl.extend_from_slice(&[0, 0]);
    }
    let ply = std::fs::read(&ply).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    (obj, ply, off.into_bytes(), stl)
}

/// A parser's result as a target reports it: `Err` with the message is a refusal.
fn refusal<T, E: std::fmt::Display>(result: Result<T, E>) -> Result<(), String> {
    result.map(|_| ()).map_err(|e| e.to_string())
}

/// A settings file parsed as `T` (then the caller runs its `check`).
fn settings<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    serde_json::from_str(&text).map_err(|e| e.to_string())
}

fn targets(scale: u64) -> Vec<Target> {
    let (obj, ply, off, stl) = mesh_seeds();
    let mesh: fn(&Path) -> Result<(), String> = |p| refusal(grasptta_geometry::io::read_mesh(p));
    let config_seeds = |v: serde_json::Value| vec![serde_json::to_vec_pretty(&v).unwrap()];
    vec![
        Target { name: "OBJ", file: "m.obj", seeds: vec![obj], inputs: 40 * scale, run: mesh },
        Target { name: "PLY", file: "m.ply", seeds: vec![ply], inputs: 40 * scale, run: mesh },
        Target { name: "OFF", file: "m.off", seeds: vec![off], inputs: 40 * scale, run: mesh },
        Target { name: "STL", file: "m.stl", seeds: vec![stl], inputs: 40 * scale, run: mesh },
        Target {
            name: "MANO pickle",
            file: "MANO_RIGHT.pkl",
            seeds: vec![read("tests/fixtures/mano/fake_MANO_RIGHT.pkl")],
            inputs: 10 * scale,
            run: |p| {
                refusal(grasptta_mano::import::import_pickle(p, None))
            },
        },
        Target {
            name: "hand file",
            file: "hand.safetensors",
            seeds: vec![read("crates/mano/data/procedural_right.safetensors")],
            inputs: 10 * scale,
            run: |p| refusal(grasptta_mano::format::load(p)),
        },
        Target {
            name: "reference .pth",
            file: "net.pth",
            seeds: vec![read("tests/fixtures/nets/cvae.pth"), read("tests/fixtures/nets/contactnet_paper.pth")],
            inputs: 20 * scale,
            run: |p| {
                refusal(grasptta_pointnet::Checkpoint::read(p))
            },
        },
        Target {
            name: "grasp shard",
            file: "train-00000.safetensors",
            seeds: vec![read("data/grasps/test-00000.safetensors")],
            inputs: 10 * scale,
            run: |p| {
                refusal(grasptta_dataset::shards::read_shard(p))
            },
        },
        Target {
            name: "grasp-set manifest",
            file: "set/manifest.json",
            seeds: vec![read("data/grasps/manifest.json")],
            inputs: 40 * scale,
            run: |p| {
                let root = p.parent().unwrap();
                let set = grasptta_dataset::shards::GraspSet::open(root).map_err(|e| e.to_string())?;
                // Every path it hands out must stay inside the set's folder.
                for i in 0..set.manifest.objects.len() as u32 {
                    let path = set.object_path(i).unwrap();
                    assert!(path.starts_with(root), "{} escapes {}", path.display(), root.display());
                }
                Ok(())
            },
        },
        Target {
            name: "MANO parameters JSON",
            file: "params.json",
            seeds: vec![br#"{"betas": [0.5, -1.0], "global_orient": [0.1, 0.2, 0.3], "hand_pose": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], "transl": [0.01, 0.0, -0.02], "pose_space": "pca", "flat_hand_mean": true}"#.to_vec()],
            inputs: 100 * scale,
            run: |p| {
                static MODEL: std::sync::OnceLock<grasptta_mano::ManoModel> = std::sync::OnceLock::new();
                let params = grasptta_mano::params::ParamsFile::read(p).map_err(|e| e.to_string())?;
                let model = MODEL.get_or_init(|| grasptta_mano::format::load_hand(None).unwrap());
                let options = params.layer_options().map_err(|e| e.to_string())?;
                let tensors = params
                    .to_params(model.num_betas, candle_core::DType::F64, &candle_core::Device::Cpu)
                    .map_err(|e| e.to_string())?;
                let layer = grasptta_mano::ManoLayer::new(model, options, candle_core::DType::F64, &candle_core::Device::Cpu)
                    .map_err(|e| e.to_string())?;
                let hand = layer.forward(&tensors).map_err(|e| e.to_string())?;
                // Accepted parameters give a finite hand: no silent NaN mesh.
                let v: Vec<f64> = hand.vertices.flatten_all().unwrap().to_vec1().unwrap();
                assert!(v.iter().all(|x| x.is_finite()), "accepted parameters gave a non-finite hand");
                Ok(())
            },
        },
        Target {
            name: "metrics --config",
            file: "metrics.json",
            seeds: config_seeds(serde_json::to_value(grasptta_metrics::MetricsConfig::default()).unwrap()),
            inputs: 200 * scale,
            run: |p| settings::<grasptta_metrics::MetricsConfig>(p)?.check(),
        },
        Target {
            name: "synth --config",
            file: "synth.json",
            seeds: config_seeds(serde_json::to_value(grasptta_dataset::synth::SynthConfig::default()).unwrap()),
            inputs: 200 * scale,
            run: |p| settings::<grasptta_dataset::synth::SynthConfig>(p)?.check(),
        },
        Target {
            name: "TTA settings",
            file: "tta.json",
            seeds: config_seeds(
                serde_json::to_value(grasptta_tta::TtaConfig::measured(grasptta_tta::Mode::Offline)).unwrap(),
            ),
            inputs: 200 * scale,
            run: |p| settings::<grasptta_tta::TtaConfig>(p)?.check(),
        },
    ]
}

/// Keeps the process's address space under `bytes`, so that an allocation sized from a lying
/// header fails (and aborts the test) instead of being lazily granted.
fn limit_memory(bytes: u64) {
    let limit = libc::rlimit {
        rlim_cur: bytes,
        rlim_max: bytes,
    };
    // SAFETY: setrlimit reads the struct we pass; it has no other effect on memory safety.
    let rc = unsafe { libc::setrlimit(libc::RLIMIT_AS, &limit) };
    assert_eq!(rc, 0, "setrlimit failed");
}

#[test]
fn no_parser_panics_on_mutated_inputs() {
    limit_memory(env_or("GRASPTTA_FUZZ_MEMORY_GB", 6) << 30);
    let scale = env_or("GRASPTTA_FUZZ_INPUTS", 5);
    let mut rng = ChaCha8Rng::seed_from_u64(env_or("GRASPTTA_FUZZ_SEED", 0));
    let limit = std::time::Duration::from_secs(env_or("GRASPTTA_FUZZ_SECONDS", 10));
    let dir = std::env::temp_dir().join(format!("grasptta-fuzz-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // Panics are the finding, counted below; their default report would flood the output.
    std::panic::set_hook(Box::new(|_| {}));
    let mut failures = Vec::new();
    let mut report = Vec::new();
    for target in targets(scale) {
        let (mut refused, mut accepted, mut slowest) = (0u64, 0u64, 0f64);
        let mut example = String::new();
        for i in 0..target.inputs {
            let seed = &target.seeds[i as usize % target.seeds.len()];
            let input = mutate(&mut rng, seed);
            let path = dir
                .join(format!("{}-{i}", target.name.replace(' ', "_")))
                .join(target.file);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, &input).unwrap();
            let start = Instant::now();
            // Each input on its own thread under a time limit: a hang is reported (and its
            // thread left running) instead of stopping the harness.
            let (sender, receiver) = std::sync::mpsc::channel();
            let (run, on_thread) = (target.run, path.clone());
            std::thread::spawn(move || {
                let _ = sender.send(catch_unwind(AssertUnwindSafe(|| run(&on_thread))));
            });
            // A finding: the input is kept beside the temporary folder, named in the report.
            let mut keep = |finding: String| {
                let kept = dir.with_extension(format!("{}-{i}", target.name.replace(' ', "_")));
                std::fs::write(&kept, &input).unwrap();
                failures.push(format!(
                    "{} input {i} (kept at {}): {finding}",
                    target.name,
                    kept.display()
                ));
            };
            let Ok(outcome) = receiver.recv_timeout(limit) else {
                keep(format!("no answer in {limit:?}"));
                continue;
            };
            match outcome {
                Ok(Ok(())) => accepted += 1,
                Ok(Err(e)) => {
                    refused += 1;
                    if example.is_empty() {
                        example = e.chars().take(160).collect();
                    }
                }
                Err(panic) => {
                    let message = panic
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_default();
                    keep(message);
                }
            }
            slowest = slowest.max(start.elapsed().as_secs_f64());
            std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
        }
        report.push(format!(
            "{:<22} {:>6} inputs: {:>6} refused, {:>6} accepted, slowest {:.3} s; e.g. {example}",
            target.name, target.inputs, refused, accepted, slowest
        ));
    }
    let _ = std::panic::take_hook();
    let _ = std::fs::remove_dir_all(&dir);
    println!("{}", report.join("\n"));
    assert!(
        failures.is_empty(),
        "{} panics:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// What campaigns found, kept: each was a panic, each must stay a refusal.
#[test]
fn inputs_the_campaigns_found_are_refused() {
    // Seed 1, 100 inputs per target: candle's pickle reader indexed past a list's end.
    let pth = repo("tests/fixtures/nets/fuzz_found_damaged.pth");
    let Err(e) = grasptta_pointnet::Checkpoint::read(&pth) else {
        panic!("the damaged checkpoint was accepted")
    };
    let e = e.to_string();
    assert!(e.contains("fuzz_found_damaged.pth"), "{e}");
    // The same campaign: ply-rs unwrapped a format version that overflows.
    let dir = std::env::temp_dir().join(format!("grasptta-fuzz-found-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ply = dir.join("version.ply");
    let header = "ply\nformat binary_little_endian 18446744073709551616\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    let mut bytes = header.as_bytes().to_vec();
    bytes.extend_from_slice(&[0u8; 12]);
    std::fs::write(&ply, &bytes).unwrap();
    let e = grasptta_geometry::io::read_mesh(&ply).unwrap_err().to_string();
    assert!(e.contains("version 1.0"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
