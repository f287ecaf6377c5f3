//! The networks against PyTorch: `tests/fixtures/nets/make_fixture.py` (an independent PyTorch
//! implementation of docs/method.md "Networks" with the reference key names, narrow widths) wrote `.pth`
//! checkpoints, inputs and outputs; the Rust networks load the checkpoints and must agree.

use std::path::PathBuf;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use grasptta_contactnet::{ContactNet, Variant};
use grasptta_grasp_cvae::GraspCvae;
use grasptta_pointnet::{Checkpoint, ObjectPoints};
use grasptta_tests::max_abs_diff;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/nets")
        .join(name)
}

fn npy(name: &str) -> Tensor {
    Tensor::read_npy(fixture(name)).unwrap().to_dtype(DType::F32).unwrap()
}

fn object() -> ObjectPoints {
    ObjectPoints::new(npy("object.npy"), npy("scale.npy")).unwrap()
}

#[test]
fn cvae_matches_pytorch_in_eval_and_train_mode() {
    let ckpt = Checkpoint::read(&fixture("cvae.pth")).unwrap();
    let (net, varmap) = GraspCvae::from_checkpoint(&ckpt, &Device::Cpu).unwrap();
    assert_eq!(net.config().latent, 4);
    assert_eq!(net.config().object.widths, [8, 16, 32]);
    let sample = net
        .sample(&object(), &npy("z.npy"))
        .unwrap()
        .to_reference_vector()
        .unwrap();
    let d = max_abs_diff(&sample, &npy("cvae_sample.npy"));
    assert!(d < 1e-4, "eval-mode decoder output differs from PyTorch by {d}");

    let out = net
        .forward_t(&object(), &npy("hand.npy"), &npy("eps.npy"), true)
        .unwrap();
    for (name, t) in [
        ("cvae_train.npy", &out.params),
        ("cvae_mu.npy", &out.mu),
        ("cvae_log_var.npy", &out.log_var),
    ] {
        let d = max_abs_diff(t, &npy(name));
        assert!(d < 1e-4, "train-mode {name} differs from PyTorch by {d}");
    }
    // BatchNorm updated its running statistics as PyTorch's did.
    let data = varmap.data().lock().unwrap();
    let rm = data["obj_encoder.bn3.running_mean"].as_tensor().clone();
    let d = max_abs_diff(&rm, &npy("cvae_train_running_mean.npy"));
    assert!(d < 1e-5, "running mean after one train pass differs by {d}");
}

#[test]
fn every_contactnet_variant_matches_pytorch() {
    let hand = npy("hand.npy");
    for (file, variant) in [
        ("paper", Variant::Paper),
        ("reference", Variant::Reference),
        ("object_only", Variant::ObjectOnly),
        ("global_only", Variant::GlobalOnly),
    ] {
        let ckpt = Checkpoint::read(&fixture(&format!("contactnet_{file}.pth"))).unwrap();
        let (net, _) = ContactNet::from_checkpoint(&ckpt, &Device::Cpu).unwrap();
        assert_eq!(net.config().variant, variant, "variant read from the keys of {file}");
        // The released network's encoders have no STN and read xyz only (docs/method.md, correction).
        let released = variant == Variant::Reference;
        assert_eq!(net.config().object.stn, !released, "{file}: STN detected from the keys");
        assert_eq!(net.config().object.channels, if released { 3 } else { 4 });
        let out = net.forward_t(&object(), Some(&hand), false).unwrap();
        let d = max_abs_diff(&out, &npy(&format!("contact_{file}.npy")));
        assert!(d < 1e-4, "{file}: eval-mode contact map differs from PyTorch by {d}");
        // TTA's path: the object's branch computed once, then only the hand's.
        let branch = net.object_branch(&object()).unwrap();
        let cached = net.contact_map_with(&branch, &hand).unwrap();
        let d = max_abs_diff(cached.values(), &npy(&format!("contact_{file}.npy")));
        assert!(
            d < 1e-4,
            "{file}: the cached object branch's map differs from PyTorch by {d}"
        );
    }
}

#[test]
fn contactnet_training_pass_and_gradients_match_pytorch() {
    let (out, varmap) = train_pass("paper");
    assert_gradients_match(
        &out,
        &varmap,
        &[
            ("conv1.weight", "grad_paper_conv1.npy"),
            ("feat_o.conv1.weight", "grad_paper_feat_o_conv1.npy"),
        ],
    );
}

/// A train-mode pass of the fixture ContactNet `variant`, its output checked against PyTorch's
/// within 1e-4; the output and the network's variables.
fn train_pass(variant: &str) -> (Tensor, VarMap) {
    let ckpt = Checkpoint::read(&fixture(&format!("contactnet_{variant}.pth"))).unwrap();
    let (net, varmap) = ContactNet::from_checkpoint(&ckpt, &Device::Cpu).unwrap();
    let out = net.forward_t(&object(), Some(&npy("hand.npy")), true).unwrap();
    let d = max_abs_diff(&out, &npy(&format!("contact_{variant}_train.npy")));
    assert!(d < 1e-4, "{variant}: train-mode output differs by {d}");
    (out, varmap)
}

/// The gradients of Σ out·weights (the fixture's weights) for the named variables equal
/// PyTorch's, within 1e-4 relative to their largest entry.
fn assert_gradients_match(out: &Tensor, varmap: &VarMap, pairs: &[(&str, &str)]) {
    let loss = (out * npy("grad_weights.npy")).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    let data = varmap.data().lock().unwrap();
    for &(key, file) in pairs {
        let var: &Var = &data[key];
        let g = grads.get(var.as_tensor()).expect("gradient");
        let g = if g.rank() == 3 {
            g.squeeze(2).unwrap()
        } else {
            g.clone()
        };
        let want = npy(file);
        let scale = want.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        let d = max_abs_diff(&g, &want);
        assert!(
            d < 1e-4 * f64::from(scale.max(1.0)),
            "gradient of {key} differs from PyTorch by {d} (scale {scale})"
        );
    }
}

#[test]
fn a_file_that_is_not_a_checkpoint_or_of_the_other_network_is_refused() {
    // A safetensors file that is not one: a clear error naming the file.
    let err = Checkpoint::read(&fixture("object.npy")).unwrap_err().to_string();
    assert!(err.contains("object.npy"), "{err}");
    // The CVAE checkpoint is not a ContactNet.
    let ckpt = Checkpoint::read(&fixture("cvae.pth")).unwrap();
    let err = match ContactNet::from_checkpoint(&ckpt, &Device::Cpu) {
        Ok(_) => panic!("a GraspCVAE checkpoint loaded as a ContactNet"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("not a ContactNet"), "{err}");
}

#[test]
fn a_state_dict_under_another_key_is_read_or_refused_never_zeroed() {
    match Checkpoint::read(&fixture("cvae_other_key.pth")) {
        Ok(ckpt) => {
            // If the reader finds the tensors, they must be the real weights.
            let good = Checkpoint::read(&fixture("cvae.pth")).unwrap();
            let key = "obj_encoder.conv1.weight";
            let t = ckpt
                .tensors
                .get(key)
                .or_else(|| ckpt.tensors.get(&format!("model.{key}")));
            let t = t.expect("weights found under their names");
            assert_eq!(max_abs_diff(t, &good.tensors[key]), 0.0);
        }
        Err(e) => assert!(
            e.to_string().contains("zero") || e.to_string().contains("cvae_other_key"),
            "{e}"
        ),
    }
}

#[test]
fn the_reference_fuse_layer_trains_and_differentiates_as_pytorch_does() {
    let (out, varmap) = train_pass("reference");
    let rv = varmap.data().lock().unwrap()["bnfuse.running_var"].as_tensor().clone();
    let d = max_abs_diff(&rv, &npy("contact_reference_train_bnfuse_var.npy"));
    assert!(d < 1e-4, "bnfuse running variance differs by {d}");
    assert_gradients_match(
        &out,
        &varmap,
        &[
            ("convfuse.weight", "grad_reference_convfuse.npy"),
            ("bnfuse.weight", "grad_reference_bnfuse.npy"),
            ("feat_h.conv1.weight", "grad_reference_feat_h_conv1.npy"),
        ],
    );
}
