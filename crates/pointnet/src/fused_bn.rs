//! BatchNorm in training mode on the CPU as one fused operation with a hand-written backward
//! pass. Built from tensor ops, each broadcast's backward is a column reduction over all B·N
//! rows, which candle does slowly along the leading axis (about 8× the forward pass for a
//! PointNet); here the column sums are contiguous row sweeps split over threads.
//!
//! Forward, per channel c over the R rows: y = γ·(x − μ)·s + β, s = 1/√(σ² + ε) (biased σ²).
//! Backward: dβ = Σ g, dγ = Σ g·x̂, dx = γ·s·(g − dβ/R − x̂·dγ/R), x̂ = (x − μ)·s.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// Rows per parallel chunk.
const CHUNK: usize = 512;

/// Column sums Σ_r f(r, c) over `rows` rows of width `c`, accumulated in f64 per chunk.
fn column_sums(rows: usize, c: usize, f: impl Fn(usize, &mut [f64]) + Sync) -> Vec<f64> {
    (0..rows.div_ceil(CHUNK))
        .into_par_iter()
        .map(|k| {
            let mut acc = vec![0f64; c];
            for r in k * CHUNK..((k + 1) * CHUNK).min(rows) {
                f(r, &mut acc);
            }
            acc
        })
        .reduce(
            || vec![0f64; c],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                a
            },
        )
}

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => candle_core::bail!("fused BatchNorm: {what} must be contiguous f32"),
    }
}

/// Batch statistics of `x` [R, C] (contiguous f32): per-channel mean and biased variance.
pub fn batch_stats(x: &[f32], rows: usize, c: usize) -> (Vec<f32>, Vec<f32>) {
    let sums = column_sums(rows, 2 * c, |r, acc| {
        for (j, &v) in x[r * c..(r + 1) * c].iter().enumerate() {
            acc[j] += v as f64;
            acc[c + j] += (v as f64) * (v as f64);
        }
    });
    let n = rows as f64;
    let mean: Vec<f64> = sums[..c].iter().map(|s| s / n).collect();
    let var = (0..c)
        .map(|j| (sums[c + j] / n - mean[j] * mean[j]).max(0.0) as f32)
        .collect();
    (mean.into_iter().map(|m| m as f32).collect(), var)
}

/// The forward operation: (x [R, C], γ [C], β [C]) → y [R, C], with the batch statistics given,
/// optionally followed by a ReLU (fused: its backward is a mask on y > 0).
pub struct BnTrain {
    /// μ per channel.
    pub mean: Vec<f32>,
    /// s = 1/√(σ² + ε) per channel.
    pub inv_std: Vec<f32>,
    /// Whether a ReLU follows.
    pub relu: bool,
}

impl CustomOp3 for BnTrain {
    fn name(&self) -> &'static str {
        "batch-norm-train"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, gamma, beta) = (
            f32_slice(s1, l1, "x")?,
            f32_slice(s2, l2, "γ")?,
            f32_slice(s3, l3, "β")?,
        );
        let c = gamma.len();
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(c * CHUNK)
            .zip(x.par_chunks(c * CHUNK))
            .for_each(|(yc, xc)| {
                for (yr, xr) in yc.chunks_mut(c).zip(xc.chunks(c)) {
                    for j in 0..c {
                        let v = gamma[j] * (xr[j] - self.mean[j]) * self.inv_std[j] + beta[j];
                        yr[j] = if self.relu { v.max(0.0) } else { v };
                    }
                }
            });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        _beta: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = if self.relu {
            grad.apply_op2_no_bwd(y, &ReluMask)?
        } else {
            grad.clone()
        };
        let op = BnTrainGrad {
            mean: self.mean.clone(),
            inv_std: self.inv_std.clone(),
            sums: Mutex::new(None),
        };
        let dx = x.apply_op2_no_bwd(&grad.contiguous()?, &op)?;
        let (dgamma, dbeta) = op.sums.into_inner().expect("lock").expect("backward ran");
        let c = dgamma.len();
        let dev = x.device();
        Ok((
            Some(dx.broadcast_mul(gamma)?),
            Some(Tensor::from_vec(dgamma, c, dev)?),
            Some(Tensor::from_vec(dbeta, c, dev)?),
        ))
    }
}

/// g·[y > 0], in parallel.
struct ReluMask;

impl CustomOp2 for ReluMask {
    fn name(&self) -> &'static str {
        "relu-mask"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (g, y) = (f32_slice(s1, l1, "gradient")?, f32_slice(s2, l2, "y")?);
        let mut out = vec![0f32; g.len()];
        out.par_chunks_mut(1 << 14)
            .zip(g.par_chunks(1 << 14).zip(y.par_chunks(1 << 14)))
            .for_each(|(o, (g, y))| {
                for ((o, g), y) in o.iter_mut().zip(g).zip(y) {
                    *o = if *y > 0.0 { *g } else { 0.0 };
                }
            });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// The maximum over the points axis, [B, N, C] → [B, C], remembering where each maximum was
/// (the first, as PyTorch) so that the backward pass puts the gradient there only.
pub struct MaxOverPoints {
    argmax: Mutex<Vec<u32>>,
}

impl MaxOverPoints {
    /// A fresh operation (one per call).
    pub fn new() -> Self {
        MaxOverPoints {
            argmax: Mutex::new(Vec::new()),
        }
    }
}

impl candle_core::CustomOp1 for MaxOverPoints {
    fn name(&self) -> &'static str {
        "max-over-points"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, "x")?;
        let (b, n, c) = l.shape().dims3()?;
        let per: Vec<(Vec<f32>, Vec<u32>)> = (0..b)
            .into_par_iter()
            .map(|i| {
                let mut best = x[i * n * c..i * n * c + c].to_vec();
                let mut arg = vec![0u32; c];
                for p in 1..n {
                    let row = &x[(i * n + p) * c..(i * n + p + 1) * c];
                    for j in 0..c {
                        if row[j] > best[j] {
                            best[j] = row[j];
                            arg[j] = p as u32;
                        }
                    }
                }
                (best, arg)
            })
            .collect();
        let mut out = Vec::with_capacity(b * c);
        let mut argmax = Vec::with_capacity(b * c);
        for (v, a) in per {
            out.extend(v);
            argmax.extend(a);
        }
        *self.argmax.lock().expect("lock") = argmax;
        Ok((CpuStorage::F32(out), Shape::from((b, c))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (b, n, c) = x.dims3()?;
        let g: Vec<f32> = grad.flatten_all()?.to_vec1()?;
        let argmax = self.argmax.lock().expect("lock");
        let mut out = vec![0f32; b * n * c];
        for i in 0..b {
            for j in 0..c {
                out[(i * n + argmax[i * c + j] as usize) * c + j] = g[i * c + j];
            }
        }
        Ok(Some(Tensor::from_vec(out, (b, n, c), x.device())?))
    }
}

/// Backward: (x, g) → (g − dβ/R − x̂·dγ/R)·s (the γ factor is applied by the caller), and dγ, dβ
/// kept in `sums`.
struct BnTrainGrad {
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    sums: Mutex<Option<(Vec<f32>, Vec<f32>)>>,
}

impl CustomOp2 for BnTrainGrad {
    fn name(&self) -> &'static str {
        "batch-norm-train-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, g) = (f32_slice(s1, l1, "x")?, f32_slice(s2, l2, "gradient")?);
        let c = self.mean.len();
        let rows = x.len() / c;
        let (mean, inv_std) = (&self.mean, &self.inv_std);
        let sums = column_sums(rows, 2 * c, |r, acc| {
            for j in 0..c {
                let gv = g[r * c + j] as f64;
                acc[j] += gv;
                acc[c + j] += gv * ((x[r * c + j] - mean[j]) * inv_std[j]) as f64;
            }
        });
        let n = rows as f32;
        let dbeta: Vec<f32> = sums[..c].iter().map(|&v| v as f32).collect();
        let dgamma: Vec<f32> = sums[c..].iter().map(|&v| v as f32).collect();
        let mut dx = vec![0f32; x.len()];
        dx.par_chunks_mut(c * CHUNK)
            .zip(x.par_chunks(c * CHUNK).zip(g.par_chunks(c * CHUNK)))
            .for_each(|(dc, (xc, gc))| {
                for ((dr, xr), gr) in dc.chunks_mut(c).zip(xc.chunks(c)).zip(gc.chunks(c)) {
                    for j in 0..c {
                        let xhat = (xr[j] - mean[j]) * inv_std[j];
                        dr[j] = inv_std[j] * (gr[j] - dbeta[j] / n - xhat * dgamma[j] / n);
                    }
                }
            });
        *self.sums.lock().expect("lock") = Some((dgamma, dbeta));
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

/// Runs `f` on the contiguous f32 CPU data of `t`.
fn with_data<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    let candle_core::Storage::Cpu(cpu) = &*storage else {
        candle_core::bail!("fused dense layer: CPU tensors only")
    };
    Ok(f(f32_slice(cpu, layout, "tensor")?))
}

/// dst [m, n] = a [m, k] · bᵀ (b [n, k]), row-major.
fn matmul_bt(dst: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    let lhs = faer::MatRef::from_row_major_slice(a, m, k);
    let rhs = faer::MatRef::from_row_major_slice(b, n, k).transpose();
    let dst = faer::MatMut::from_row_major_slice_mut(dst, m, n);
    faer::linalg::matmul::matmul(dst, faer::Accum::Replace, lhs, rhs, 1.0f32, faer::Par::rayon(0));
}

/// dst [m, n] = aᵀ · b, a [k, m], b [k, n], row-major.
fn matmul_at(dst: &mut [f32], a: &[f32], b: &[f32], k: usize, m: usize, n: usize) {
    let lhs = faer::MatRef::from_row_major_slice(a, k, m).transpose();
    let rhs = faer::MatRef::from_row_major_slice(b, k, n);
    let dst = faer::MatMut::from_row_major_slice_mut(dst, m, n);
    faer::linalg::matmul::matmul(dst, faer::Accum::Replace, lhs, rhs, 1.0f32, faer::Par::rayon(0));
}

/// dst [m, n] = a [m, k] · b [k, n], row-major.
fn matmul_ab(dst: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    let lhs = faer::MatRef::from_row_major_slice(a, m, k);
    let rhs = faer::MatRef::from_row_major_slice(b, k, n);
    let dst = faer::MatMut::from_row_major_slice_mut(dst, m, n);
    faer::linalg::matmul::matmul(dst, faer::Accum::Replace, lhs, rhs, 1.0f32, faer::Par::rayon(0));
}

/// What the forward pass of [`DenseOp`] keeps for the backward pass.
struct Saved {
    /// z = x·Wᵀ, [R, out].
    z: Vec<f32>,
    /// Batch mean and 1/√(σ² + ε) per channel (BatchNorm mode).
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    /// Biased batch variance (for the running statistics).
    var: Vec<f32>,
}

/// A whole layer as one graph node: (x [R, in], W [out, in], p [2, out]) →
/// y = act(γ·(z − μ)·s + β) with batch statistics (`batch_norm`, p = [γ; β]) or
/// y = act(a·z + c) (p = [a; c]: a folded BatchNorm or a plain bias), z = x·Wᵀ, act = ReLU or
/// identity. candle gives every node of a graph a zero gradient buffer and an addition in
/// backward; one node per layer instead of five saves most of a PointNet's backward time.
pub struct DenseOp {
    batch_norm: bool,
    relu: bool,
    eps: f32,
    saved: std::sync::Arc<Mutex<Option<Saved>>>,
}

/// Reads the batch statistics of a [`DenseOp`] after its forward pass.
pub struct StatsHandle(std::sync::Arc<Mutex<Option<Saved>>>);

impl StatsHandle {
    /// The batch mean and biased variance of z (after a BatchNorm-mode forward pass).
    pub fn batch_stats(&self) -> Option<(Vec<f32>, Vec<f32>)> {
        self.0
            .lock()
            .expect("lock")
            .as_ref()
            .map(|s| (s.mean.clone(), s.var.clone()))
    }
}

impl DenseOp {
    /// A layer operation; `batch_norm` uses batch statistics (training), `relu` adds the ReLU.
    pub fn new(batch_norm: bool, relu: bool, eps: f64) -> Self {
        DenseOp {
            batch_norm,
            relu,
            eps: eps as f32,
            saved: std::sync::Arc::new(Mutex::new(None)),
        }
    }

    /// A handle on what the forward pass will compute.
    pub fn stats(&self) -> StatsHandle {
        StatsHandle(self.saved.clone())
    }
}

impl CustomOp3 for DenseOp {
    fn name(&self) -> &'static str {
        "dense-layer"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, w, p) = (
            f32_slice(s1, l1, "x")?,
            f32_slice(s2, l2, "W")?,
            f32_slice(s3, l3, "p")?,
        );
        let (rows, input) = l1.shape().dims2()?;
        let (out, _) = l2.shape().dims2()?;
        let mut z = vec![0f32; rows * out];
        matmul_bt(&mut z, x, w, rows, input, out);
        let (mean, var, inv_std, scale, shift) = if self.batch_norm {
            let (mean, var) = batch_stats(&z, rows, out);
            let inv_std: Vec<f32> = var.iter().map(|v| 1.0 / (v + self.eps).sqrt()).collect();
            let scale: Vec<f32> = (0..out).map(|j| p[j] * inv_std[j]).collect();
            let shift: Vec<f32> = (0..out).map(|j| p[out + j] - mean[j] * scale[j]).collect();
            (mean, var, inv_std, scale, shift)
        } else {
            (Vec::new(), Vec::new(), Vec::new(), p[..out].to_vec(), p[out..].to_vec())
        };
        let mut y = vec![0f32; rows * out];
        let relu = self.relu;
        y.par_chunks_mut(out * CHUNK)
            .zip(z.par_chunks(out * CHUNK))
            .for_each(|(yc, zc)| {
                for (yr, zr) in yc.chunks_mut(out).zip(zc.chunks(out)) {
                    for j in 0..out {
                        let v = zr[j] * scale[j] + shift[j];
                        yr[j] = if relu { v.max(0.0) } else { v };
                    }
                }
            });
        *self.saved.lock().expect("lock") = Some(Saved { z, mean, inv_std, var });
        Ok((CpuStorage::F32(y), Shape::from((rows, out))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        p: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (rows, input) = x.dims2()?;
        let out = w.dims()[0];
        let guard = self.saved.lock().expect("lock");
        let saved = guard.as_ref().expect("forward ran before backward");
        let pv: Vec<f32> = p.flatten_all()?.to_vec1()?;
        // gy = grad · [y > 0] for a ReLU.
        let mut gy = vec![0f32; rows * out];
        let relu = self.relu;
        with_data(grad, |g| {
            with_data(y, |y| {
                gy.par_chunks_mut(1 << 14)
                    .zip(g.par_chunks(1 << 14).zip(y.par_chunks(1 << 14)))
                    .for_each(|(d, (g, y))| {
                        for ((d, g), y) in d.iter_mut().zip(g).zip(y) {
                            *d = if relu && *y <= 0.0 { 0.0 } else { *g };
                        }
                    })
            })
        })??;
        let z = &saved.z;
        let n = rows as f64;
        let mut dp = vec![0f32; 2 * out];
        // dz in place of gy.
        if self.batch_norm {
            let (mean, inv_std) = (&saved.mean, &saved.inv_std);
            let sums = column_sums(rows, 2 * out, |r, acc| {
                for j in 0..out {
                    let g = gy[r * out + j] as f64;
                    acc[j] += g * ((z[r * out + j] - mean[j]) * inv_std[j]) as f64;
                    acc[out + j] += g;
                }
            });
            let (dgamma, dbeta): (Vec<f32>, Vec<f32>) = (
                (0..out).map(|j| sums[j] as f32).collect(),
                (0..out).map(|j| sums[out + j] as f32).collect(),
            );
            let k: Vec<f32> = (0..out).map(|j| pv[j] * inv_std[j]).collect();
            let (mg, mgx): (Vec<f32>, Vec<f32>) = (
                dbeta.iter().map(|v| (*v as f64 / n) as f32).collect(),
                dgamma.iter().map(|v| (*v as f64 / n) as f32).collect(),
            );
            gy.par_chunks_mut(out * CHUNK)
                .zip(z.par_chunks(out * CHUNK))
                .for_each(|(gc, zc)| {
                    for (gr, zr) in gc.chunks_mut(out).zip(zc.chunks(out)) {
                        for j in 0..out {
                            let xhat = (zr[j] - mean[j]) * inv_std[j];
                            gr[j] = k[j] * (gr[j] - mg[j] - xhat * mgx[j]);
                        }
                    }
                });
            dp[..out].copy_from_slice(&dgamma);
            dp[out..].copy_from_slice(&dbeta);
        } else {
            let sums = column_sums(rows, 2 * out, |r, acc| {
                for j in 0..out {
                    let g = gy[r * out + j] as f64;
                    acc[j] += g * z[r * out + j] as f64;
                    acc[out + j] += g;
                }
            });
            for j in 0..2 * out {
                dp[j] = sums[j] as f32;
            }
            let a = &pv[..out];
            gy.par_chunks_mut(out * CHUNK).for_each(|gc| {
                for gr in gc.chunks_mut(out) {
                    gr.iter_mut().zip(a).for_each(|(g, a)| *g *= a);
                }
            });
        }
        drop(guard);
        let dz = gy;
        let mut dw = vec![0f32; out * input];
        let mut dx = vec![0f32; rows * input];
        with_data(x, |x| matmul_at(&mut dw, &dz, x, rows, out, input))?;
        with_data(w, |w| matmul_ab(&mut dx, &dz, w, rows, out, input))?;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, (rows, input), dev)?),
            Some(Tensor::from_vec(dw, (out, input), dev)?),
            Some(Tensor::from_vec(dp, (2, out), dev)?),
        ))
    }
}
