//! What both trainers share: the grasp batch, Adam, the learning-rate schedule and training
//! checkpoints that resume exactly.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Result, Tensor, Var};
use candle_nn::VarMap;

use crate::checkpoint::{CheckpointError, OPTIMIZER_PREFIX};

/// A batch of ground-truth grasps (metres, each grasp in its object's frame).
#[derive(Debug, Clone)]
pub struct GraspBatch {
    /// Object surface points, [B, N, 3].
    pub object: Tensor,
    /// Object bounding-box diagonals, `[B]`, metres.
    pub scale: Tensor,
    /// Ground-truth hand vertices, [B, 778, 3].
    pub hand: Tensor,
    /// Ground-truth MANO parameters in the reference's 61-D layout, [B, 61].
    pub params: Tensor,
    /// Ground-truth pseudo contact map of the object points, [B, N].
    pub contact: Tensor,
    /// Object surface samples with their outward unit normals, when the set's meshes gave them:
    /// the first M stored points, M ≥ N or not (the networks never read them; the GraspCVAE's
    /// prior depth term tests hand vertices against them).
    pub surface: Option<SurfaceSamples>,
}

/// Object surface points and the outward unit normals of the triangles they lie on, [B, M, 3]
/// each, metres, in the batch's frame.
#[derive(Debug, Clone)]
pub struct SurfaceSamples {
    /// The points, [B, M, 3].
    pub points: Tensor,
    /// Their normals, [B, M, 3].
    pub normals: Tensor,
}

impl GraspBatch {
    /// Batch size B.
    pub fn len(&self) -> usize {
        self.object.dims()[0]
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The object points with their scales.
    pub fn object_points(&self) -> Result<crate::ObjectPoints> {
        crate::ObjectPoints::new(self.object.clone(), self.scale.clone())
    }
}

/// The paper's learning-rate schedule: `lr` halved at each epoch of `halve_at` (0-based epochs
/// from which the halving applies).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Schedule {
    /// Number of epochs.
    pub epochs: usize,
    /// Initial learning rate.
    pub lr: f64,
    /// Epochs at which the rate halves.
    pub halve_at: Vec<usize>,
}

impl Schedule {
    /// The learning rate during `epoch`.
    pub fn lr_at(&self, epoch: usize) -> f64 {
        let halvings = self.halve_at.iter().filter(|&&e| epoch >= e).count();
        self.lr * 0.5f64.powi(halvings as i32)
    }
}

/// Adam as `torch.optim.Adam` (β = 0.9, 0.999; ε = 1e-8; no weight decay) over named
/// variables, with its moments kept so that a run resumes exactly.
pub struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Steps taken.
    pub step: u64,
    /// Learning rate of the next step.
    pub lr: f64,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

impl Adam {
    /// Adam over the variables of `varmap` whose names `trainable` accepts (BatchNorm running
    /// statistics are never trained).
    pub fn new(varmap: &VarMap, lr: f64, trainable: impl Fn(&str) -> bool) -> Result<Self> {
        let data = varmap.data().lock().expect("VarMap lock");
        let mut vars: Vec<(String, Var)> = data
            .iter()
            .filter(|(k, _)| !is_buffer(k) && trainable(k))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        let m = vars.iter().map(|(_, v)| zeros(v)).collect::<Result<Vec<_>>>()?;
        let v = vars.iter().map(|(_, v)| zeros(v)).collect::<Result<Vec<_>>>()?;
        Ok(Adam {
            vars,
            m,
            v,
            step: 0,
            lr,
        })
    }

    /// One update from the gradients of `loss`.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step += 1;
        let t = self.step as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            self.m[i] = ((&self.m[i] * BETA1)? + (g * (1.0 - BETA1))?)?;
            self.v[i] = ((&self.v[i] * BETA2)? + (g.sqr()? * (1.0 - BETA2))?)?;
            let denom = ((&self.v[i] / c2)?.sqrt()? + EPS)?;
            let update = ((&self.m[i] / c1)? / denom)?;
            var.set(&(var.as_tensor() - (update * self.lr)?)?)?;
        }
        Ok(())
    }

    /// The moments as named tensors (`adam.m.<var>`, `adam.v.<var>`).
    fn moments(&self) -> Vec<(String, Tensor)> {
        self.vars
            .iter()
            .zip(self.m.iter().zip(&self.v))
            .flat_map(|((name, _), (m, v))| {
                [
                    (format!("{OPTIMIZER_PREFIX}m.{name}"), m.clone()),
                    (format!("{OPTIMIZER_PREFIX}v.{name}"), v.clone()),
                ]
            })
            .collect()
    }
}

/// Re-initialises the dense layers of `varmap` from `seed` as PyTorch does (weights and biases
/// U(−1/√fan_in, 1/√fan_in)); BatchNorm parameters and statistics keep their constant
/// initial values. candle's own initialisation is not seedable on the CPU, and the same seed
/// must give the same run.
pub fn seeded_init(varmap: &VarMap, seed: u64) -> Result<()> {
    use rand::{Rng, SeedableRng};
    let data = varmap.data().lock().expect("VarMap lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for name in names {
        let Some(layer) = name.strip_suffix(".weight").or_else(|| name.strip_suffix(".bias")) else {
            continue;
        };
        let Some(weight) = data.get(&format!("{layer}.weight")) else {
            continue;
        };
        let dims = weight.dims();
        if dims.len() < 2 {
            continue; // BatchNorm
        }
        let fan_in: usize = dims[1..].iter().product();
        let bound = 1.0 / (fan_in as f64).sqrt();
        let var = &data[name];
        let values: Vec<f32> = (0..var.elem_count())
            .map(|_| rng.random_range(-bound..bound) as f32)
            .collect();
        var.set(&Tensor::from_vec(values, var.dims(), var.device())?.to_dtype(var.dtype())?)?;
    }
    Ok(())
}

/// Whether the variable `name` is state the optimiser leaves alone: BatchNorm's running
/// statistics and a GraspCVAE hand encoder's vertex template.
pub fn is_buffer(name: &str) -> bool {
    name.ends_with("running_mean") || name.ends_with("running_var") || name.ends_with("vertex_template")
}

/// Writes a training checkpoint to `path` atomically: the network's variables, Adam's moments
/// and `state` (JSON, e.g. the epoch and the options) in the safetensors metadata, as one file
/// so that weights, optimiser and state always agree.
pub fn save_training_checkpoint(
    path: &Path,
    varmap: &VarMap,
    adam: &Adam,
    state: &str,
) -> std::result::Result<(), CheckpointError> {
    let mut tensors: Vec<(String, Tensor)> = {
        let data = varmap.data().lock().expect("VarMap lock");
        data.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect()
    };
    tensors.extend(adam.moments());
    let cpu: Vec<(String, Tensor)> = tensors
        .into_iter()
        .map(|(k, t)| Ok((k, t.to_device(&Device::Cpu)?.to_dtype(DType::F32)?.contiguous()?)))
        .collect::<Result<_>>()?;
    let mut meta = HashMap::new();
    meta.insert("grasptta_training_state".to_string(), state.to_string());
    meta.insert("adam_step".to_string(), adam.step.to_string());
    let bytes = safetensors::serialize(cpu.iter().map(|(k, t)| (k.as_str(), t)), Some(meta)).map_err(|e| {
        CheckpointError::Read {
            file: path.to_path_buf(),
            reason: e.to_string(),
        }
    })?;
    crate::checkpoint::write_atomic(path, &bytes)
}

/// Reads a training checkpoint written by [`save_training_checkpoint`] back into `varmap` and
/// `adam` (which must have been built for the same network); returns the saved state JSON.
pub fn load_training_checkpoint(
    path: &Path,
    varmap: &VarMap,
    adam: &mut Adam,
) -> std::result::Result<String, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| CheckpointError::Read {
        file: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let bad = |reason: String| CheckpointError::Read {
        file: path.to_path_buf(),
        reason,
    };
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let state = meta
        .get("grasptta_training_state")
        .cloned()
        .ok_or_else(|| bad("not a training checkpoint (no training state in its metadata)".into()))?;
    let ckpt = crate::checkpoint::Checkpoint::read(path)?;
    ckpt.load_into(varmap)?;
    let moments = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
    for (i, (name, var)) in adam.vars.iter().enumerate() {
        let get = |k: String| -> std::result::Result<Tensor, CheckpointError> {
            let t = moments.get(&k).ok_or_else(|| bad(format!("no optimiser moment {k}")))?;
            Ok(t.to_dtype(var.dtype())?.to_device(var.device())?)
        };
        adam.m[i] = get(format!("{OPTIMIZER_PREFIX}m.{name}"))?;
        adam.v[i] = get(format!("{OPTIMIZER_PREFIX}v.{name}"))?;
    }
    adam.step = meta.get("adam_step").and_then(|s| s.parse().ok()).unwrap_or(0);
    Ok(state)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};

    #[test]
    fn adam_equals_candles_adamw_without_weight_decay() {
        // candle's AdamW with weight_decay 0 is torch.optim.Adam (checked against PyTorch, STACK.md).
        let dev = Device::Cpu;
        let x0 = Tensor::new(&[0.3f64, -1.2, 2.0], &dev).unwrap();
        let loss = |x: &Tensor| (x.sqr().unwrap().sum_all().unwrap() + x.sin().unwrap().sum_all().unwrap()).unwrap();
        let vm = VarMap::new();
        let a = vm.get(3, "x", candle_nn::Init::Const(0.0), DType::F64, &dev).unwrap();
        let var_a = vm.all_vars()[0].clone();
        var_a.set(&x0).unwrap();
        let mut ours = Adam::new(&vm, 0.05, |_| true).unwrap();
        let var_b = Var::from_tensor(&x0).unwrap();
        let mut theirs = AdamW::new(
            vec![var_b.clone()],
            ParamsAdamW {
                lr: 0.05,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
        .unwrap();
        for _ in 0..20 {
            ours.backward_step(&loss(&a)).unwrap();
            theirs.backward_step(&loss(var_b.as_tensor())).unwrap();
        }
        let d = (var_a.as_tensor() - var_b.as_tensor())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap();
        assert!(d.to_scalar::<f64>().unwrap() < 1e-12);
    }

    #[test]
    fn schedule_halves_at_the_given_epochs() {
        let s = Schedule {
            epochs: 100,
            lr: 1e-4,
            halve_at: vec![30, 60, 80, 90],
        };
        assert_eq!(s.lr_at(0), 1e-4);
        assert_eq!(s.lr_at(29), 1e-4);
        assert_eq!(s.lr_at(30), 5e-5);
        assert_eq!(s.lr_at(95), 1e-4 / 16.0);
    }

    #[test]
    fn a_training_checkpoint_resumes_the_same_trajectory() {
        let dev = Device::Cpu;
        let make = || {
            let vm = VarMap::new();
            vm.get(4, "w", candle_nn::Init::Const(0.5), DType::F32, &dev).unwrap();
            vm
        };
        let loss = |vm: &VarMap| {
            let w = vm.all_vars()[0].as_tensor().clone();
            (w.sqr().unwrap() * 3.0).unwrap().exp().unwrap().sum_all().unwrap()
        };
        let (full, mut adam_full) = {
            let vm = make();
            let a = Adam::new(&vm, 0.01, |_| true).unwrap();
            (vm, a)
        };
        let dir = std::env::temp_dir().join(format!("grasptta-resume-{}", std::process::id()));
        let path = dir.join("checkpoint.safetensors");
        for i in 0..10 {
            adam_full.backward_step(&loss(&full)).unwrap();
            if i == 4 {
                save_training_checkpoint(&path, &full, &adam_full, "{\"epoch\":5}").unwrap();
            }
        }
        let resumed = make();
        let mut adam = Adam::new(&resumed, 0.01, |_| true).unwrap();
        let state = load_training_checkpoint(&path, &resumed, &mut adam).unwrap();
        assert_eq!(state, "{\"epoch\":5}");
        for _ in 5..10 {
            adam.backward_step(&loss(&resumed)).unwrap();
        }
        let d = (full.all_vars()[0].as_tensor() - resumed.all_vars()[0].as_tensor())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap();
        assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0);
        std::fs::remove_dir_all(dir).ok();
    }
}
