//! The two layers every network of the method is built from, in points-major layout
//! (`[.., C]`: channels last, any number of leading axes).

use candle_core::{DType, Result, Tensor, Var};
use candle_nn::{Init, VarBuilder};

/// A dense map y = x·Wᵀ + b over the last axis. It holds PyTorch's `Conv1d(in, out, 1)` (weight
/// `[out, in, 1]`) as well as `Linear(in, out)` (weight `[out, in]`): a 1×1 convolution is a
/// dense map on every point.
#[derive(Debug, Clone)]
pub struct Dense {
    /// [out, in].
    weight: Tensor,
    /// [out].
    bias: Tensor,
}

/// PyTorch's default initialisation of both layers: U(−1/√in, 1/√in) for weight and bias.
fn torch_init(fan_in: usize) -> Init {
    let bound = 1.0 / (fan_in as f64).sqrt();
    Init::Uniform { lo: -bound, up: bound }
}

impl Dense {
    /// A `Conv1d(input, output, kernel_size = 1)` under `vb` (keys `weight` [out, in, 1], `bias`).
    pub fn conv(vb: VarBuilder, input: usize, output: usize) -> Result<Self> {
        let weight = vb.get_with_hints((output, input, 1), "weight", torch_init(input))?;
        let bias = vb.get_with_hints(output, "bias", torch_init(input))?;
        Ok(Dense {
            weight: weight.squeeze(2)?,
            bias,
        })
    }

    /// A `Linear(input, output)` under `vb` (keys `weight` [out, in], `bias`).
    pub fn linear(vb: VarBuilder, input: usize, output: usize) -> Result<Self> {
        let weight = vb.get_with_hints((output, input), "weight", torch_init(input))?;
        let bias = vb.get_with_hints(output, "bias", torch_init(input))?;
        Ok(Dense { weight, bias })
    }

    /// Output width.
    pub fn output(&self) -> usize {
        self.weight.dims()[0]
    }

    /// Weight, [out, in].
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// Bias, `[out]`.
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// y = x·Wᵀ + b for `x` [.., in] → [.., out].
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        linear_map(x, &self.weight, Some(&self.bias))
    }

    /// The dense map followed by `bn`: in training the batch statistics of x·Wᵀ + b are used
    /// (and the running statistics updated); in evaluation the BatchNorm is folded into a
    /// per-channel scale and shift of x·Wᵀ ([`BatchNorm::coefficients`]), which is exact.
    pub fn forward_bn(&self, x: &Tensor, bn: &BatchNorm, train: bool) -> Result<Tensor> {
        self.forward_bn_act(x, bn, train, false)
    }

    /// [`Dense::forward_bn`] followed by a ReLU (fused with the BatchNorm in training).
    pub fn forward_bn_relu(&self, x: &Tensor, bn: &BatchNorm, train: bool) -> Result<Tensor> {
        self.forward_bn_act(x, bn, train, true)
    }

    fn forward_bn_act(&self, x: &Tensor, bn: &BatchNorm, train: bool, relu: bool) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 {
            return self.fused(x, bn, train, relu);
        }
        if train {
            // In training the bias only shifts the batch mean, which BatchNorm removes: it is
            // left out of the product and only added to the running mean (exact; its gradient is 0).
            bn.train_shifted(&linear_map(x, &self.weight, None)?, Some(&self.bias), relu)
        } else {
            let (w, b) = self.folded(bn)?;
            let y = linear_map(x, &w, Some(&b))?;
            if relu {
                y.relu()
            } else {
                Ok(y)
            }
        }
    }

    /// Weight and bias with `bn`'s evaluation form folded in: W' = a·W, b' = c for the
    /// coefficients (a, c) of [`BatchNorm::coefficients`].
    pub fn folded(&self, bn: &BatchNorm) -> Result<(Tensor, Tensor)> {
        let p = bn.coefficients(&self.bias, false)?;
        Ok((self.weight.broadcast_mul(&p.get(0)?.unsqueeze(1)?)?, p.get(1)?))
    }

    /// The CPU form: the whole layer as one fused operation (see `fused::DenseOp`). In
    /// training the bias is left out (BatchNorm removes it) and added to the running mean; in
    /// evaluation BatchNorm is folded into a per-channel scale and shift.
    fn fused(&self, x: &Tensor, bn: &BatchNorm, train: bool, relu: bool) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let input = dims[dims.len() - 1];
        let rows = x.elem_count() / input;
        let flat = x.reshape((rows, input))?.contiguous()?;
        if train && rows < 2 {
            candle_core::bail!("BatchNorm in training needs more than one value per channel, got {dims:?}");
        }
        let op = crate::fused::DenseOp::new(train, relu, bn.eps);
        let stats = op.stats();
        let y = flat.apply_op3(&self.weight, &bn.coefficients(&self.bias, train)?, op)?;
        if train {
            bn.record_batch(stats, &self.bias, rows)?;
        }
        let mut out = dims;
        *out.last_mut().expect("rank ≥ 1") = self.output();
        y.reshape(out)
    }
}

impl Dense {
    /// max over points of [`Dense::forward_bn`] (with a ReLU when `relu`) for `x` [B, N, in] →
    /// [B, out]: the layer that ends a PointNet. On the CPU it is one operation
    /// (`fused::DenseMax`) that never holds the [B, N, out] output in evaluation.
    pub fn forward_bn_max(&self, x: &Tensor, bn: &BatchNorm, train: bool, relu: bool) -> Result<Tensor> {
        if !(x.device().is_cpu() && x.dtype() == DType::F32 && x.rank() == 3) {
            // Other devices: candle's maximum (its gradient goes to every tied maximum).
            return self.forward_bn_act(x, bn, train, relu)?.max(1);
        }
        let (b, n, _) = x.dims3()?;
        if train && b * n < 2 {
            candle_core::bail!("BatchNorm in training needs more than one value per channel, got {b} × {n}");
        }
        let op = crate::fused::DenseMax::new(train, relu, bn.eps);
        let stats = op.stats();
        let y = x
            .contiguous()?
            .apply_op3(&self.weight, &bn.coefficients(&self.bias, train)?, op)?;
        if train {
            bn.record_batch(stats, &self.bias, b * n)?;
        }
        Ok(y)
    }
}

/// x·wᵀ (+ b) over the last axis of `x` [.., in], `w` [out, in], `b` `[out]`.
pub fn linear_map(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    let rows: usize = dims[..dims.len() - 1].iter().product();
    let mut y = x.reshape((rows, dims[dims.len() - 1]))?.matmul(&w.t()?)?;
    if let Some(b) = b {
        y = y.broadcast_add(b)?;
    }
    let mut out = dims;
    *out.last_mut().expect("rank ≥ 1") = w.dims()[0];
    y.reshape(out)
}

/// Batch normalisation over the last axis, as PyTorch's `BatchNorm1d` (eps 1e-5, momentum
/// 0.1): training normalises with the statistics of all leading positions (batch and points)
/// and updates the running mean and unbiased running variance; evaluation uses those.
/// The running statistics are [`Var`]s so that a `VarMap` saves them; they get no gradient.
#[derive(Debug, Clone)]
pub struct BatchNorm {
    weight: Tensor,
    bias: Tensor,
    running_mean: Var,
    running_var: Var,
    eps: f64,
    momentum: f64,
}

impl BatchNorm {
    /// A `BatchNorm1d(channels)` under `vb` (keys `weight`, `bias`, `running_mean`,
    /// `running_var`; PyTorch's `num_batches_tracked` is not used).
    pub fn new(vb: VarBuilder, channels: usize) -> Result<Self> {
        let running_mean = vb.get_with_hints(channels, "running_mean", Init::Const(0.0))?;
        let running_var = vb.get_with_hints(channels, "running_var", Init::Const(1.0))?;
        Ok(BatchNorm {
            weight: vb.get_with_hints(channels, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(channels, "bias", Init::Const(0.0))?,
            running_mean: Var::from_tensor(&running_mean)?,
            running_var: Var::from_tensor(&running_var)?,
            eps: 1e-5,
            momentum: 0.1,
        })
    }

    /// Per-channel scale s = γ/√(σ²_run + ε) and shift t = β − μ_run·s of evaluation mode, `[C]` each.
    pub fn scale_shift(&self) -> Result<(Tensor, Tensor)> {
        let s = (&self.weight / (self.running_var.as_tensor() + self.eps)?.sqrt()?)?;
        let t = (&self.bias - (self.running_mean.as_tensor() * &s)?)?;
        Ok((s, t))
    }

    /// Its ε (added to the variance).
    pub fn eps(&self) -> f64 {
        self.eps
    }

    /// The coefficients p = [a; c] ([2, C]) with which the fused CPU operations apply this
    /// BatchNorm to z = x·Wᵀ of a dense map whose `bias` `[C]` is left out of z: in training
    /// [γ; β] (the operation normalises z with its batch statistics; the bias would only shift
    /// the batch mean, which BatchNorm removes), in evaluation the fold a = s, c = s·b + t.
    pub fn coefficients(&self, bias: &Tensor, train: bool) -> Result<Tensor> {
        if train {
            return Tensor::stack(&[&self.weight, &self.bias], 0);
        }
        let (s, t) = self.scale_shift()?;
        Tensor::stack(&[&s, &((bias * &s)? + t)?], 0)
    }

    /// Moves the running statistics towards the batch statistics a fused training-mode
    /// operation computed over `rows` values per channel; `bias` `[C]` is the dense map's bias
    /// that was left out of them (it shifts the mean).
    pub fn record_batch(&self, stats: crate::fused::StatsHandle, bias: &Tensor, rows: usize) -> Result<()> {
        let (mean, var) = stats.batch_stats().expect("a training-mode forward pass ran");
        let (c, dev) = (mean.len(), bias.device());
        let mean = (Tensor::from_vec(mean, c, dev)? + bias.detach())?;
        self.update_running(&mean, &Tensor::from_vec(var, c, dev)?, rows)
    }

    /// Normalises `x` [.., C]; `train` selects batch statistics (and updates the running ones).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !train {
            let (s, t) = self.scale_shift()?;
            return x.broadcast_mul(&s)?.broadcast_add(&t);
        }
        self.train_shifted(x, None, false)
    }

    /// Training mode on `x` [.., C], followed by a ReLU when `relu`; the running mean records
    /// the batch mean plus `shift` `[C]` (the bias of a preceding dense map left out of `x`).
    pub fn train_shifted(&self, x: &Tensor, shift: Option<&Tensor>, relu: bool) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let c = dims[dims.len() - 1];
        let rows = x.elem_count() / c;
        if rows < 2 {
            candle_core::bail!("BatchNorm in training needs more than one value per channel, got {dims:?}");
        }
        let flat = x.reshape((rows, c))?.contiguous()?;
        let (y, mean, var) = if flat.device().is_cpu() && flat.dtype() == DType::F32 {
            let stats = {
                let (storage, layout) = flat.storage_and_layout();
                let candle_core::Storage::Cpu(candle_core::CpuStorage::F32(v)) = &*storage else {
                    unreachable!("checked CPU f32")
                };
                let (a, b) = layout.contiguous_offsets().expect("contiguous");
                crate::fused::batch_stats(&v[a..b], rows, c, self.eps as f32)
            };
            let dev = flat.device();
            let (mean, var) = (
                Tensor::from_vec(stats.mean.clone(), c, dev)?,
                Tensor::from_vec(stats.var.clone(), c, dev)?,
            );
            let y = flat.apply_op3(&self.weight, &self.bias, crate::fused::BnTrain { stats, relu })?;
            (y, mean, var)
        } else {
            // Other devices: the same with tensor ops. Column sums as one matrix product.
            let ones = Tensor::ones((1, rows), x.dtype(), x.device())?;
            let mean = (ones.matmul(&flat)? / rows as f64)?;
            let centred = flat.broadcast_sub(&mean)?;
            let var = (ones.matmul(&centred.sqr()?)? / rows as f64)?;
            let mut y = centred
                .broadcast_div(&(&var + self.eps)?.sqrt()?)?
                .broadcast_mul(&self.weight)?
                .broadcast_add(&self.bias)?;
            if relu {
                y = y.relu()?;
            }
            (y, mean.detach().squeeze(0)?, var.detach().squeeze(0)?)
        };
        let mean_run = match shift {
            Some(b) => (mean + b.detach())?,
            None => mean,
        };
        self.update_running(&mean_run, &var, rows)?;
        y.reshape(dims)
    }

    /// Moves the running statistics towards a batch's mean and biased variance over `rows` values
    /// (PyTorch's rule: momentum 0.1, the variance made unbiased).
    fn update_running(&self, mean: &Tensor, var: &Tensor, rows: usize) -> Result<()> {
        let m = self.momentum;
        let unbiased = (var * (rows as f64 / (rows as f64 - 1.0)))?;
        self.running_mean
            .set(&((self.running_mean.as_tensor() * (1.0 - m))? + (mean * m)?)?)?;
        self.running_var
            .set(&((self.running_var.as_tensor() * (1.0 - m))? + (unbiased * m)?)?)
    }

    /// Training mode on `x` [B, C, M] over its axis 1 (statistics over B and M), for the
    /// reference ContactNet's `bnfuse` (whose channels are the fused points) on devices
    /// without the fused CPU operation.
    pub fn train_axis1(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, m) = x.dims3()?;
        let rows = (b * m) as f64;
        let mean = (x.sum_keepdim(2)?.sum_keepdim(0)? / rows)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = (centred.sqr()?.sum_keepdim(2)?.sum_keepdim(0)? / rows)?;
        self.update_running(&mean.detach().flatten_all()?, &var.detach().flatten_all()?, b * m)?;
        centred
            .broadcast_div(&(var + self.eps)?.sqrt()?)?
            .broadcast_mul(&self.weight.reshape((1, c, 1))?)?
            .broadcast_add(&self.bias.reshape((1, c, 1))?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::VarMap;

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    #[test]
    fn batch_norm_trains_with_batch_statistics_and_evaluates_with_running_ones() {
        let vm = VarMap::new();
        let bn = BatchNorm::new(VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu), 2).unwrap();
        let x = Tensor::new(&[[1f32, -2.0], [3.0, 0.0], [5.0, 4.0], [7.0, 2.0]], &Device::Cpu).unwrap();
        let y = values(&bn.forward_t(&x, true).unwrap());
        // Column 0: mean 4, biased variance 5; column 1: mean 1, biased variance 5.
        for (r, row) in [[1f32, -2.0], [3.0, 0.0], [5.0, 4.0], [7.0, 2.0]].iter().enumerate() {
            for j in 0..2 {
                let mean = [4.0f32, 1.0][j];
                let want = (row[j] - mean) / (5.0f32 + 1e-5).sqrt();
                assert!((y[r * 2 + j] - want).abs() < 1e-5, "row {r}, channel {j}");
            }
        }
        // Running statistics: 0.9·initial + 0.1·batch, the variance unbiased (5·4/3).
        let (run_mean, run_var) = (0.1 * 4.0, 0.9 + 0.1 * 20.0 / 3.0);
        let e = values(&bn.forward_t(&x, false).unwrap());
        let want = (1.0 - run_mean) / (run_var + 1e-5f32).sqrt();
        assert!((e[0] - want).abs() < 1e-5, "{} vs {want}", e[0]);
    }

    #[test]
    fn a_dense_layer_with_folded_batch_norm_equals_the_two_in_sequence() {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let dense = Dense::conv(vb.pp("conv"), 3, 4).unwrap();
        let bn = BatchNorm::new(vb.pp("bn"), 4).unwrap();
        let x = Tensor::rand(-1f32, 1.0, (2, 5, 3), &Device::Cpu).unwrap();
        // Running statistics away from (0, 1), so that the fold has something to fold.
        for _ in 0..3 {
            bn.forward_t(&dense.forward(&(&x * 3.0).unwrap()).unwrap(), true)
                .unwrap();
        }
        let plain = bn.forward_t(&dense.forward(&x).unwrap(), false).unwrap();
        for got in [
            dense.forward_bn(&x, &bn, false).unwrap(),
            linear_map(&x, &dense.folded(&bn).unwrap().0, Some(&dense.folded(&bn).unwrap().1)).unwrap(),
        ] {
            let d: f32 = (&got - &plain)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar()
                .unwrap();
            assert!(d < 1e-5, "differs by {d}");
        }
    }
}
