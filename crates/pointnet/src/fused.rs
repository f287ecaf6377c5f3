//! Fused CPU operations (f32) with hand-written backward passes: a whole dense layer with its
//! BatchNorm and ReLU ([`DenseOp`]), BatchNorm alone ([`BnTrain`]), the max-pool over points
//! ([`MaxOverPoints`]), the evaluation-mode last PointNet layer with its max-pool in one pass
//! ([`DenseMax`]) and the reference ContactNet's fused rows ([`FuseRows`]).
//!
//! Why: candle gives every graph node a zero gradient buffer and an addition in backward, and
//! a broadcast's backward is a column reduction over all B·N rows, slow along the leading axis
//! (a PointNet of tensor ops spent about 8× its forward time in backward). Here each layer is
//! one node and the column sums are contiguous row sweeps split over threads.
//!
//! BatchNorm, per channel over the R rows: y = γ·(x − μ)·s + β, s = 1/√(σ² + ε) (biased σ²).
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
#[derive(Default)]
pub struct MaxOverPoints {
    argmax: Mutex<Vec<u32>>,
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
        let relu = self.relu;
        if !self.batch_norm {
            // y = act(a·z + c) in place: z is not kept (the backward pass recomputes it), so
            // inference allocates one buffer per layer.
            let mut y = vec![0f32; rows * out];
            matmul_bt(&mut y, x, w, rows, input, out);
            let (a, c) = (&p[..out], &p[out..]);
            y.par_chunks_mut(out * CHUNK).for_each(|yc| {
                for yr in yc.chunks_mut(out) {
                    for j in 0..out {
                        let v = yr[j] * a[j] + c[j];
                        yr[j] = if relu { v.max(0.0) } else { v };
                    }
                }
            });
            *self.saved.lock().expect("lock") = None;
            return Ok((CpuStorage::F32(y), Shape::from((rows, out))));
        }
        let mut z = vec![0f32; rows * out];
        matmul_bt(&mut z, x, w, rows, input, out);
        let (mean, var) = batch_stats(&z, rows, out);
        let inv_std: Vec<f32> = var.iter().map(|v| 1.0 / (v + self.eps).sqrt()).collect();
        let scale: Vec<f32> = (0..out).map(|j| p[j] * inv_std[j]).collect();
        let shift: Vec<f32> = (0..out).map(|j| p[out + j] - mean[j] * scale[j]).collect();
        let mut y = vec![0f32; rows * out];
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
        // z = x·Wᵀ: kept in BatchNorm mode, recomputed otherwise.
        let recomputed: Vec<f32>;
        let z: &[f32] = match guard.as_ref() {
            Some(saved) => &saved.z,
            None => {
                let mut z = vec![0f32; rows * out];
                with_data(x, |x| with_data(w, |w| matmul_bt(&mut z, x, w, rows, input, out)))??;
                recomputed = z;
                &recomputed
            }
        };
        let n = rows as f64;
        let mut dp = vec![0f32; 2 * out];
        // dz in place of gy.
        if self.batch_norm {
            let saved = guard.as_ref().expect("BatchNorm mode keeps its statistics");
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

/// The reference ContactNet's fused rows in evaluation mode, as one pass: for object point n of
/// cloud b, y[b, n] = ReLU([u_o[n]·g_o[b] + u_h[n]·g_h[b] + c[n] ; L[b, n] + c[n]]), where
/// `g` [B, 2, G] holds the two global features, `l` [B, N, L] the mixed local features and
/// `coef` [3, N] the rows u_o, u_h, c (the fuse weights' row sums and bias, BatchNorm folded in).
pub struct FuseRows;

impl CustomOp3 for FuseRows {
    fn name(&self) -> &'static str {
        "fuse-rows"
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
        let (g, l, coef) = (
            f32_slice(s1, l1, "g")?,
            f32_slice(s2, l2, "l")?,
            f32_slice(s3, l3, "coef")?,
        );
        let (b, _, gw) = l1.shape().dims3()?;
        let (_, n, lw) = l2.shape().dims3()?;
        let width = gw + lw;
        let mut y = vec![0f32; b * n * width];
        y.par_chunks_mut(width).enumerate().for_each(|(row, yr)| {
            let (bi, ni) = (row / n, row % n);
            let (uo, uh, c) = (coef[ni], coef[n + ni], coef[2 * n + ni]);
            let (go, gh) = (
                &g[bi * 2 * gw..bi * 2 * gw + gw],
                &g[bi * 2 * gw + gw..(bi + 1) * 2 * gw],
            );
            for j in 0..gw {
                yr[j] = (uo * go[j] + uh * gh[j] + c).max(0.0);
            }
            let lr = &l[row * lw..(row + 1) * lw];
            for j in 0..lw {
                yr[gw + j] = (lr[j] + c).max(0.0);
            }
        });
        Ok((CpuStorage::F32(y), Shape::from((b, n, width))))
    }

    fn bwd(
        &self,
        g: &Tensor,
        l: &Tensor,
        coef: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (b, _, gw) = g.dims3()?;
        let (_, n, lw) = l.dims3()?;
        let width = gw + lw;
        let gv: Vec<f32> = g.flatten_all()?.to_vec1()?;
        let cv: Vec<f32> = coef.flatten_all()?.to_vec1()?;
        // Masked gradient, then the sums each input needs.
        let mut m = vec![0f32; b * n * width];
        with_data(grad, |gr| {
            with_data(y, |yv| {
                m.par_chunks_mut(1 << 14)
                    .zip(gr.par_chunks(1 << 14).zip(yv.par_chunks(1 << 14)))
                    .for_each(|(d, (gr, yv))| {
                        for ((d, gr), yv) in d.iter_mut().zip(gr).zip(yv) {
                            *d = if *yv > 0.0 { *gr } else { 0.0 };
                        }
                    })
            })
        })??;
        let mut dg = vec![0f32; b * 2 * gw];
        let mut dl = vec![0f32; b * n * lw];
        let mut dcoef = vec![0f32; 3 * n];
        for bi in 0..b {
            let (go, gh) = (
                &gv[bi * 2 * gw..bi * 2 * gw + gw],
                &gv[bi * 2 * gw + gw..(bi + 1) * 2 * gw],
            );
            for ni in 0..n {
                let row = &m[(bi * n + ni) * width..(bi * n + ni + 1) * width];
                let (uo, uh) = (cv[ni], cv[n + ni]);
                let (mut duo, mut duh, mut dc) = (0f32, 0f32, 0f32);
                for j in 0..gw {
                    let v = row[j];
                    dg[bi * 2 * gw + j] += v * uo;
                    dg[bi * 2 * gw + gw + j] += v * uh;
                    duo += v * go[j];
                    duh += v * gh[j];
                    dc += v;
                }
                for j in 0..lw {
                    dl[(bi * n + ni) * lw + j] = row[gw + j];
                    dc += row[gw + j];
                }
                dcoef[ni] += duo;
                dcoef[n + ni] += duh;
                dcoef[2 * n + ni] += dc;
            }
        }
        let dev = g.device();
        Ok((
            Some(Tensor::from_vec(dg, (b, 2, gw), dev)?),
            Some(Tensor::from_vec(dl, (b, n, lw), dev)?),
            Some(Tensor::from_vec(dcoef, (3, n), dev)?),
        ))
    }
}

/// Evaluation-mode dense layer followed by the max-pool over points, without materialising
/// the [B, N, out] layer output: (x [B, N, in], W [out, in], p [2, out] = (a; c)) →
/// max_n act(a·(x·Wᵀ) + c), [B, out], act = ReLU or identity. Points are processed in
/// chunks; the gradient goes to the first maximum of each channel, as PyTorch's.
pub struct DenseMax {
    relu: bool,
    argmax: std::sync::Arc<Mutex<Vec<u32>>>,
}

impl DenseMax {
    /// The operation; `relu` applies the ReLU before the maximum.
    pub fn new(relu: bool) -> Self {
        DenseMax {
            relu,
            argmax: Default::default(),
        }
    }
}

impl CustomOp3 for DenseMax {
    fn name(&self) -> &'static str {
        "dense-max"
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
        let (b, n, input) = l1.shape().dims3()?;
        let (out, _) = l2.shape().dims2()?;
        let (a, c) = (&p[..out], &p[out..]);
        let relu = self.relu;
        let mut best = vec![f32::NEG_INFINITY; b * out];
        let mut arg = vec![0u32; b * out];
        // The product of each chunk uses both threads; the chunk stays in cache.
        let chunk = 256.min(n);
        let mut z = vec![0f32; chunk * out];
        for bi in 0..b {
            let (bb, ab) = (&mut best[bi * out..(bi + 1) * out], &mut arg[bi * out..(bi + 1) * out]);
            for start in (0..n).step_by(chunk) {
                let rows = chunk.min(n - start);
                let xs = &x[(bi * n + start) * input..(bi * n + start + rows) * input];
                matmul_bt(&mut z[..rows * out], xs, w, rows, input, out);
                for r in 0..rows {
                    let zr = &z[r * out..(r + 1) * out];
                    for j in 0..out {
                        let mut v = zr[j] * a[j] + c[j];
                        if relu {
                            v = v.max(0.0);
                        }
                        if v > bb[j] {
                            bb[j] = v;
                            ab[j] = (start + r) as u32;
                        }
                    }
                }
            }
        }
        *self.argmax.lock().expect("lock") = arg;
        Ok((CpuStorage::F32(best), Shape::from((b, out))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        p: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (b, n, input) = x.dims3()?;
        let out = w.dims()[0];
        let pv: Vec<f32> = p.flatten_all()?.to_vec1()?;
        let g: Vec<f32> = grad.flatten_all()?.to_vec1()?;
        let y: Vec<f32> = res.flatten_all()?.to_vec1()?;
        let arg = self.argmax.lock().expect("lock").clone();
        let (xv, wv): (Vec<f32>, Vec<f32>) = (x.flatten_all()?.to_vec1()?, w.flatten_all()?.to_vec1()?);
        let mut dx = vec![0f32; b * n * input];
        let mut dw = vec![0f32; out * input];
        let mut dp = vec![0f32; 2 * out];
        for bi in 0..b {
            for j in 0..out {
                let k = bi * out + j;
                // Only the arg-max row of each channel carries gradient (none under a closed ReLU).
                if self.relu && y[k] <= 0.0 {
                    continue;
                }
                let r = bi * n + arg[k] as usize;
                let xr = &xv[r * input..(r + 1) * input];
                let wj = &wv[j * input..(j + 1) * input];
                let zj: f32 = xr.iter().zip(wj).map(|(a, b)| a * b).sum();
                let dz = g[k] * pv[j];
                dp[j] += g[k] * zj;
                dp[out + j] += g[k];
                for i in 0..input {
                    dx[r * input + i] += dz * wj[i];
                    dw[j * input + i] += dz * xr[i];
                }
            }
        }
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, (b, n, input), dev)?),
            Some(Tensor::from_vec(dw, (out, input), dev)?),
            Some(Tensor::from_vec(dp, (2, out), dev)?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn randn(shape: &[usize], seed: u64) -> Tensor {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar().unwrap()
    }

    /// Forward values and the gradients of Σ out·weights for every input, of a fused operation
    /// and of the same function in candle tensor operations.
    fn compare(inputs: &[Tensor], fused: impl Fn(&[Tensor]) -> Tensor, plain: impl Fn(&[Tensor]) -> Tensor) {
        let vars: Vec<Var> = inputs.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let (a, b) = (fused(&ts), plain(&ts));
        assert!(max_diff(&a, &b) < 1e-4, "forward differs by {}", max_diff(&a, &b));
        let weights = randn(a.dims(), 99);
        let ga = (&a * &weights).unwrap().sum_all().unwrap().backward().unwrap();
        let gb = (&b * &weights).unwrap().sum_all().unwrap().backward().unwrap();
        for (i, v) in vars.iter().enumerate() {
            let (x, y) = (ga.get(v.as_tensor()).unwrap(), gb.get(v.as_tensor()).unwrap());
            assert!(
                max_diff(x, y) < 1e-3,
                "gradient of input {i} differs by {}",
                max_diff(x, y)
            );
        }
    }

    #[test]
    fn dense_max_equals_the_layer_then_the_maximum() {
        for relu in [false, true] {
            let inputs = [randn(&[2, 300, 5], 1), randn(&[7, 5], 2), randn(&[2, 7], 3)];
            compare(
                &inputs,
                |t| t[0].apply_op3(&t[1], &t[2], DenseMax::new(relu)).unwrap(),
                |t| {
                    let z = t[0].broadcast_matmul(&t[1].t().unwrap()).unwrap();
                    let y = z
                        .broadcast_mul(&t[2].get(0).unwrap())
                        .unwrap()
                        .broadcast_add(&t[2].get(1).unwrap())
                        .unwrap();
                    let y = if relu { y.relu().unwrap() } else { y };
                    y.max(1).unwrap()
                },
            );
        }
    }

    #[test]
    fn dense_op_equals_its_tensor_form_in_both_modes() {
        let inputs = [randn(&[40, 6], 4), randn(&[5, 6], 5), randn(&[2, 5], 6)];
        compare(
            &inputs,
            |t| t[0].apply_op3(&t[1], &t[2], DenseOp::new(false, true, 1e-5)).unwrap(),
            |t| {
                let z = t[0].matmul(&t[1].t().unwrap()).unwrap();
                z.broadcast_mul(&t[2].get(0).unwrap())
                    .unwrap()
                    .broadcast_add(&t[2].get(1).unwrap())
                    .unwrap()
                    .relu()
                    .unwrap()
            },
        );
        compare(
            &inputs,
            |t| t[0].apply_op3(&t[1], &t[2], DenseOp::new(true, false, 1e-5)).unwrap(),
            |t| {
                let z = t[0].matmul(&t[1].t().unwrap()).unwrap();
                let mean = z.mean_keepdim(0).unwrap();
                let c = z.broadcast_sub(&mean).unwrap();
                let var = c.sqr().unwrap().mean_keepdim(0).unwrap();
                c.broadcast_div(&(var + 1e-5).unwrap().sqrt().unwrap())
                    .unwrap()
                    .broadcast_mul(&t[2].get(0).unwrap())
                    .unwrap()
                    .broadcast_add(&t[2].get(1).unwrap())
                    .unwrap()
            },
        );
    }

    #[test]
    fn fuse_rows_equal_the_rank_one_sum() {
        let (b, n, g, l) = (2, 6, 4, 3);
        let inputs = [randn(&[b, 2, g], 7), randn(&[b, n, l], 8), randn(&[3, n], 9)];
        compare(
            &inputs,
            |t| t[0].apply_op3(&t[1], &t[2], FuseRows).unwrap(),
            |t| {
                let col = |i: usize| t[2].get(i).unwrap().reshape((1, n, 1)).unwrap();
                let gl = |i: usize| t[0].narrow(1, i, 1).unwrap();
                let global = col(0)
                    .broadcast_mul(&gl(0))
                    .unwrap()
                    .broadcast_add(&col(1).broadcast_mul(&gl(1)).unwrap())
                    .unwrap();
                Tensor::cat(&[&global, &t[1]], 2)
                    .unwrap()
                    .broadcast_add(&col(2))
                    .unwrap()
                    .relu()
                    .unwrap()
            },
        );
    }
}
