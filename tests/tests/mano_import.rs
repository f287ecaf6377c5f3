//! The pure-Rust MANO pickle import against a fixture written by `fixtures/mano/make_fixture.py`
//! (a Python-2-style pickle with MANO's structure, and the arrays it holds as .npy).

use std::path::{Path, PathBuf};

use candle_core::{DType, Tensor};
use grasptta_mano::import::import_pickle;
use grasptta_mano::model::OfficialRegions;
use grasptta_mano::{format, ManoError, Side};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/mano").join(name)
}

fn npy_f64(name: &str) -> (Vec<usize>, Vec<f64>) {
    let t = Tensor::read_npy(fixture(&format!("arrays/{name}.npy"))).unwrap();
    let dims = t.dims().to_vec();
    (
        dims,
        t.to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap(),
    )
}

#[test]
fn import_reproduces_every_array_exactly() {
    let m = import_pickle(&fixture("fake_MANO_RIGHT.pkl"), None).unwrap();
    assert_eq!(m.side, Side::Right);
    let check = |name: &str, got: &[f64], shape: &[usize]| {
        let (dims, want) = npy_f64(name);
        assert_eq!(dims, shape, "{name} shape");
        assert_eq!(got.len(), want.len(), "{name} length");
        let diff = got.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(diff, 0, "{name}: {diff} values differ");
    };
    check("v_template", &m.v_template, &[778, 3]);
    check("shapedirs", &m.shapedirs, &[778, 3, 10]);
    check("posedirs", &m.posedirs, &[778, 3, 135]);
    check("J_regressor", &m.j_regressor, &[16, 778]);
    check("weights", &m.weights, &[778, 16]);
    check("hands_components", &m.hands_components, &[45, 45]);
    check("hands_mean", &m.hands_mean, &[45]);
    let faces: Vec<f64> = m.faces.iter().flatten().map(|&i| i as f64).collect();
    check("f", &faces, &[1538, 3]);
    let (_, kin) = npy_f64("kintree_table");
    assert_eq!(kin[0], 4294967295.0);
    let parents: Vec<f64> = m.parents.iter().map(|&p| p as f64).collect();
    assert_eq!(&parents[1..], &kin[1..16]);
    assert_eq!(m.parents[0], -1);
    // The official topology gets the published regions.
    let official = OfficialRegions::load();
    assert_eq!(m.regions, official.contact_prior_regions);
    assert_eq!(m.fingertips, [745, 317, 444, 556, 673]);
}

#[test]
fn safetensors_round_trip_is_exact() {
    let m = import_pickle(&fixture("fake_MANO_RIGHT.pkl"), None).unwrap();
    let back = format::from_bytes(&format::to_bytes(&m).unwrap()).unwrap();
    assert_eq!(back, m);
}

#[test]
fn left_hand_flips_the_x_shape_directions() {
    let right = import_pickle(&fixture("fake_MANO_RIGHT.pkl"), None).unwrap();
    let left = import_pickle(&fixture("fake_MANO_RIGHT.pkl"), Some(Side::Left)).unwrap();
    assert_eq!(left.side, Side::Left);
    for i in 0..right.shapedirs.len() {
        let coord = (i / 10) % 3;
        let want = if coord == 0 {
            -right.shapedirs[i]
        } else {
            right.shapedirs[i]
        };
        assert_eq!(left.shapedirs[i], want);
    }
}

fn import_error(path: &Path) -> String {
    let e = import_pickle(path, Some(Side::Right)).unwrap_err();
    e.to_string()
}

#[test]
fn wrong_inputs_get_clear_errors() {
    let dir = std::env::temp_dir().join(format!("grasptta-import-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Not a pickle.
    let p = dir.join("readme.pkl");
    std::fs::write(&p, "# just text\n").unwrap();
    let e = import_error(&p);
    assert!(e.contains("bad pickle") && e.contains("readme.pkl"), "{e}");
    // Truncated at several points.
    let full = std::fs::read(fixture("fake_MANO_RIGHT.pkl")).unwrap();
    for cut in [3, 1000, full.len() / 2, full.len() - 1] {
        let p = dir.join("cut.pkl");
        std::fs::write(&p, &full[..cut]).unwrap();
        let e = import_error(&p);
        assert!(e.contains("truncated") || e.contains("bad pickle"), "cut {cut}: {e}");
    }
    // An SMPL body model.
    let e = import_error(&fixture("fake_SMPL_NEUTRAL.pkl"));
    assert!(e.contains("SMPL body model") && e.contains("6890"), "{e}");
    // A pickle without the keys.
    let e = import_error(&fixture("not_a_model.pkl"));
    assert!(e.contains("missing") && e.contains("hello"), "{e}");
    // No side in the name and none given.
    let e = import_pickle(&fixture("not_a_model.pkl"), None).unwrap_err();
    assert!(
        matches!(e, ManoError::Params(_)) && e.to_string().contains("--side"),
        "{e}"
    );
}
