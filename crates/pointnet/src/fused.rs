//! Fused CPU operations (f32) with hand-written backward passes: a whole dense layer with its
//! BatchNorm and ReLU ([`DenseOp`]), BatchNorm alone (`BnTrain`), the last PointNet layer
//! with its max-pool over points ([`DenseMax`]) and the reference ContactNet's fused rows with
//! `bnfuse` ([`FuseRows`]).
//!
//! Why: candle gives every graph node a zero gradient buffer and an addition in backward, and
//! a broadcast's backward is a column reduction over all B·N rows, slow along the leading axis
//! (a PointNet of tensor ops spent about 8× its forward time in backward). Here each layer is
//! one node and the column sums are contiguous row sweeps split over threads.
//!
//! BatchNorm, per channel over the R rows: y = γ·(x − μ)·s + β, s = 1/√(σ² + ε) (biased σ²).
//! Backward: dβ = Σ g, dγ = Σ g·x̂, dx = γ·s·(g − dβ/R − x̂·dγ/R), x̂ = (x − μ)·s.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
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

/// Batch statistics of `x` [R, C] (contiguous f32), per channel.
pub(crate) fn batch_stats(x: &[f32], rows: usize, c: usize, eps: f32) -> Stats {
    let sums = column_sums(rows, 2 * c, |r, acc| {
        for (j, &v) in x[r * c..(r + 1) * c].iter().enumerate() {
            acc[j] += v as f64;
            acc[c + j] += (v as f64) * (v as f64);
        }
    });
    Stats::from_sums(&sums[..c], &sums[c..], rows, eps)
}

/// Batch statistics a training-mode operation computed, per channel.
pub(crate) struct Stats {
    pub(crate) mean: Vec<f32>,
    /// 1/√(σ² + ε).
    pub(crate) inv_std: Vec<f32>,
    /// Biased batch variance σ² (for the running statistics).
    pub(crate) var: Vec<f32>,
}

impl Stats {
    /// From per-channel sums Σz and Σz² over `rows` values each.
    fn from_sums(sum: &[f64], sum_sq: &[f64], rows: usize, eps: f32) -> Self {
        let n = rows as f64;
        let mean: Vec<f32> = sum.iter().map(|s| (s / n) as f32).collect();
        let var: Vec<f32> = sum
            .iter()
            .zip(sum_sq)
            .map(|(s, q)| (q / n - (s / n) * (s / n)).max(0.0) as f32)
            .collect();
        let inv_std = var.iter().map(|v| 1.0 / (v + eps).sqrt()).collect();
        Stats { mean, inv_std, var }
    }
}

/// BatchNorm's backward pass over data [R, C] (channels last), in place: `g` holds ∂/∂y of
/// y = γ·(z − μ)·s + β (already masked by a following ReLU) and becomes ∂/∂z. Returns (dγ, dβ).
fn bn_backward(g: &mut [f32], z: &[f32], stats: &Stats, gamma: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let c = gamma.len();
    let rows = z.len() / c;
    let (mean, inv_std) = (&stats.mean, &stats.inv_std);
    let sums = column_sums(rows, 2 * c, |r, acc| {
        for j in 0..c {
            let gv = g[r * c + j] as f64;
            acc[j] += gv * ((z[r * c + j] - mean[j]) * inv_std[j]) as f64;
            acc[c + j] += gv;
        }
    });
    let dgamma: Vec<f32> = sums[..c].iter().map(|&v| v as f32).collect();
    let dbeta: Vec<f32> = sums[c..].iter().map(|&v| v as f32).collect();
    let n = rows as f64;
    let k: Vec<f32> = (0..c).map(|j| gamma[j] * inv_std[j]).collect();
    let mg: Vec<f32> = sums[c..].iter().map(|v| (v / n) as f32).collect();
    let mgx: Vec<f32> = sums[..c].iter().map(|v| (v / n) as f32).collect();
    g.par_chunks_mut(c * CHUNK)
        .zip(z.par_chunks(c * CHUNK))
        .for_each(|(gc, zc)| {
            for (gr, zr) in gc.chunks_mut(c).zip(zc.chunks(c)) {
                for j in 0..c {
                    let xhat = (zr[j] - mean[j]) * inv_std[j];
                    gr[j] = k[j] * (gr[j] - mg[j] - xhat * mgx[j]);
                }
            }
        });
    (dgamma, dbeta)
}

/// The incoming gradient `grad` as a vector, zeroed where the ReLU output `y` is 0 (`relu`).
fn masked_gradient(grad: &Tensor, y: &Tensor, relu: bool) -> Result<Vec<f32>> {
    if !relu {
        return with_data(grad, |g| g.to_vec());
    }
    with_data(grad, |g| {
        with_data(y, |y| {
            let mut out = vec![0f32; g.len()];
            out.par_chunks_mut(1 << 14)
                .zip(g.par_chunks(1 << 14).zip(y.par_chunks(1 << 14)))
                .for_each(|(o, (g, y))| {
                    for ((o, g), y) in o.iter_mut().zip(g).zip(y) {
                        *o = if *y > 0.0 { *g } else { 0.0 };
                    }
                });
            out
        })
    })?
}

/// BatchNorm in training as one operation: (x [R, C], γ [C], β [C]) → y [R, C], with the
/// batch statistics given, optionally followed by a ReLU (its backward is a mask on y > 0).
pub(crate) struct BnTrain {
    pub(crate) stats: Stats,
    /// Whether a ReLU follows.
    pub(crate) relu: bool,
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
        let (mean, inv_std) = (&self.stats.mean, &self.stats.inv_std);
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(c * CHUNK)
            .zip(x.par_chunks(c * CHUNK))
            .for_each(|(yc, xc)| {
                for (yr, xr) in yc.chunks_mut(c).zip(xc.chunks(c)) {
                    for j in 0..c {
                        let v = gamma[j] * (xr[j] - mean[j]) * inv_std[j] + beta[j];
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
        let mut g = masked_gradient(grad, y, self.relu)?;
        let gv: Vec<f32> = gamma.to_vec1()?;
        let (dgamma, dbeta) = with_data(x, |x| bn_backward(&mut g, x, &self.stats, &gv))?;
        let (c, dev) = (gv.len(), x.device());
        Ok((
            Some(Tensor::from_vec(g, x.shape(), dev)?),
            Some(Tensor::from_vec(dgamma, c, dev)?),
            Some(Tensor::from_vec(dbeta, c, dev)?),
        ))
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

/// dst [m, n] = a [m, k] · bᵀ (b [n, k]), row-major, on all threads.
fn matmul_bt(dst: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize) {
    matmul_bt_on(dst, a, b, (m, k, n), faer::Par::rayon(0));
}

/// [`matmul_bt`] with the given parallelism.
fn matmul_bt_on(dst: &mut [f32], a: &[f32], b: &[f32], (m, k, n): (usize, usize, usize), par: faer::Par) {
    let lhs = faer::MatRef::from_row_major_slice(a, m, k);
    let rhs = faer::MatRef::from_row_major_slice(b, n, k).transpose();
    let dst = faer::MatMut::from_row_major_slice_mut(dst, m, n);
    faer::linalg::matmul::matmul(dst, faer::Accum::Replace, lhs, rhs, 1.0f32, par);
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

/// Reads the batch statistics of a [`DenseOp`], [`DenseMax`] or [`FuseRows`] after its forward pass.
pub struct StatsHandle(std::sync::Arc<Mutex<Option<Stats>>>);

impl StatsHandle {
    fn new() -> Self {
        StatsHandle(std::sync::Arc::new(Mutex::new(None)))
    }

    fn share(&self) -> Self {
        StatsHandle(self.0.clone())
    }

    fn set(&self, stats: Option<Stats>) {
        *self.0.lock().expect("lock") = stats;
    }

    /// The batch mean and biased variance of z per channel (after a BatchNorm-mode forward pass).
    pub fn batch_stats(&self) -> Option<(Vec<f32>, Vec<f32>)> {
        self.0
            .lock()
            .expect("lock")
            .as_ref()
            .map(|s| (s.mean.clone(), s.var.clone()))
    }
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
    stats: StatsHandle,
    /// z = x·Wᵀ [R, out], kept in BatchNorm mode (recomputed by the backward pass otherwise).
    z: Mutex<Option<Vec<f32>>>,
}

impl DenseOp {
    /// A layer operation; `batch_norm` uses batch statistics (training), `relu` adds the ReLU.
    pub fn new(batch_norm: bool, relu: bool, eps: f64) -> Self {
        DenseOp {
            batch_norm,
            relu,
            eps: eps as f32,
            stats: StatsHandle::new(),
            z: Mutex::new(None),
        }
    }

    /// A handle on the batch statistics the forward pass will compute.
    pub fn stats(&self) -> StatsHandle {
        self.stats.share()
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
            self.stats.set(None);
            *self.z.lock().expect("lock") = None;
            return Ok((CpuStorage::F32(y), Shape::from((rows, out))));
        }
        let mut z = vec![0f32; rows * out];
        matmul_bt(&mut z, x, w, rows, input, out);
        let stats = batch_stats(&z, rows, out, self.eps);
        let scale: Vec<f32> = (0..out).map(|j| p[j] * stats.inv_std[j]).collect();
        let shift: Vec<f32> = (0..out).map(|j| p[out + j] - stats.mean[j] * scale[j]).collect();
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
        self.stats.set(Some(stats));
        *self.z.lock().expect("lock") = Some(z);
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
        let pv: Vec<f32> = p.flatten_all()?.to_vec1()?;
        let mut gy = masked_gradient(grad, y, self.relu)?;
        let kept = self.z.lock().expect("lock");
        let recomputed: Vec<f32>;
        let z: &[f32] = match kept.as_ref() {
            Some(z) => z,
            None => {
                let mut z = vec![0f32; rows * out];
                with_data(x, |x| with_data(w, |w| matmul_bt(&mut z, x, w, rows, input, out)))??;
                recomputed = z;
                &recomputed
            }
        };
        let mut dp = vec![0f32; 2 * out];
        // dz in place of gy.
        if self.batch_norm {
            let stats = self.stats.0.lock().expect("lock");
            let stats = stats.as_ref().expect("BatchNorm mode keeps its statistics");
            let (dgamma, dbeta) = bn_backward(&mut gy, z, stats, &pv[..out]);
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
        drop(kept);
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

/// The reference ContactNet's fused rows as one operation: for object point n of cloud b,
/// z[b, n] = [u_o\[n\]·g_o\[b\] + u_h\[n\]·g_h\[b\] ; L[b, n]] and y[b, n] = ReLU(a\[n\]·z[b, n] + c\[n\]),
/// where `g` [B, 2, G] holds the two global features, `l` [B, N, L] the local features mixed
/// across the points axis and `coef` [4, N] the rows u_o, u_h (the fuse weights' row sums), a, c.
/// In evaluation (a, c) folds `bnfuse` and the fuse bias; with `batch_norm` (training)
/// (a, c) = (γ, β) and z is normalised per point n with the statistics over the batch and all
/// G + L columns (`bnfuse`'s channels are the points; the fuse bias is left out: BatchNorm
/// removes it). z is never stored: both passes recompute it from the small inputs.
pub struct FuseRows {
    batch_norm: bool,
    eps: f32,
    stats: StatsHandle,
}

impl FuseRows {
    /// The operation; `batch_norm` normalises with batch statistics (training).
    pub fn new(batch_norm: bool, eps: f64) -> Self {
        FuseRows {
            batch_norm,
            eps: eps as f32,
            stats: StatsHandle::new(),
        }
    }

    /// A handle on the batch statistics (one per point) the forward pass will compute.
    pub fn stats(&self) -> StatsHandle {
        self.stats.share()
    }
}

/// The inputs of [`FuseRows`] as slices: `g` [B, 2, G], `l` [B, N, L], `coef` [4, N].
struct FuseInputs<'a> {
    g: &'a [f32],
    l: &'a [f32],
    coef: &'a [f32],
    n: usize,
    gw: usize,
    lw: usize,
}

impl FuseInputs<'_> {
    /// z[b, i] (before BatchNorm) into `out` [G + L].
    fn row(&self, b: usize, i: usize, out: &mut [f32]) {
        let (n, gw, lw) = (self.n, self.gw, self.lw);
        let (uo, uh) = (self.coef[i], self.coef[n + i]);
        let (go, gh) = self.g[b * 2 * gw..(b + 1) * 2 * gw].split_at(gw);
        for j in 0..gw {
            out[j] = uo * go[j] + uh * gh[j];
        }
        out[gw..].copy_from_slice(&self.l[(b * n + i) * lw..(b * n + i + 1) * lw]);
    }
}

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
        let (b, _, gw) = l1.shape().dims3()?;
        let (_, n, lw) = l2.shape().dims3()?;
        let inputs = FuseInputs {
            g: f32_slice(s1, l1, "g")?,
            l: f32_slice(s2, l2, "l")?,
            coef: f32_slice(s3, l3, "coef")?,
            n,
            gw,
            lw,
        };
        let width = gw + lw;
        let (a, c) = if self.batch_norm {
            // Σz and Σz² per point over the batch and all columns.
            let sums: Vec<(f64, f64)> = (0..n)
                .into_par_iter()
                .map(|i| {
                    let mut row = vec![0f32; width];
                    let (mut s, mut q) = (0f64, 0f64);
                    for bi in 0..b {
                        inputs.row(bi, i, &mut row);
                        for &v in &row {
                            s += v as f64;
                            q += (v as f64) * (v as f64);
                        }
                    }
                    (s, q)
                })
                .collect();
            let (sum, sum_sq): (Vec<f64>, Vec<f64>) = sums.into_iter().unzip();
            let stats = Stats::from_sums(&sum, &sum_sq, b * width, self.eps);
            let coef = inputs.coef;
            let a: Vec<f32> = (0..n).map(|i| coef[2 * n + i] * stats.inv_std[i]).collect();
            let c = (0..n).map(|i| coef[3 * n + i] - stats.mean[i] * a[i]).collect();
            self.stats.set(Some(stats));
            (a, c)
        } else {
            self.stats.set(None);
            (inputs.coef[2 * n..3 * n].to_vec(), inputs.coef[3 * n..].to_vec())
        };
        let mut y = vec![0f32; b * n * width];
        y.par_chunks_mut(width).enumerate().for_each(|(r, yr)| {
            let i = r % n;
            inputs.row(r / n, i, yr);
            for v in yr.iter_mut() {
                *v = (a[i] * *v + c[i]).max(0.0);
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
        let (gv, lv, cv): (Vec<f32>, Vec<f32>, Vec<f32>) = (
            g.flatten_all()?.to_vec1()?,
            l.flatten_all()?.to_vec1()?,
            coef.flatten_all()?.to_vec1()?,
        );
        let inputs = FuseInputs {
            g: &gv,
            l: &lv,
            coef: &cv,
            n,
            gw,
            lw,
        };
        let stats = self.stats.0.lock().expect("lock");
        let (dg, dl, dcoef) = with_data(grad, |gr| {
            with_data(y, |yv| {
                // m = ∂/∂(a·z + c) (the ReLU's mask applied) of row (b, i), with z beside it.
                let masked = |bi: usize, i: usize, z: &mut [f32], m: &mut [f32]| {
                    inputs.row(bi, i, z);
                    let at = (bi * n + i) * width;
                    for j in 0..width {
                        m[j] = if yv[at + j] > 0.0 { gr[at + j] } else { 0.0 };
                    }
                };
                // Σm and Σm·z per point.
                let sums: Vec<(f64, f64)> = (0..n)
                    .into_par_iter()
                    .map(|i| {
                        let (mut z, mut m) = (vec![0f32; width], vec![0f32; width]);
                        let (mut s0, mut s1) = (0f64, 0f64);
                        for bi in 0..b {
                            masked(bi, i, &mut z, &mut m);
                            for j in 0..width {
                                s0 += m[j] as f64;
                                s1 += (m[j] * z[j]) as f64;
                            }
                        }
                        (s0, s1)
                    })
                    .collect();
                // ∂/∂z = k·m + α·z + δ per point, and the gradients of (a, c).
                let mut da = vec![0f32; n];
                let mut dc = vec![0f32; n];
                let (mut k, mut alpha, mut delta) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
                for (i, &(s0, s1)) in sums.iter().enumerate() {
                    match stats.as_ref() {
                        Some(st) => {
                            // y = γ·(z − μ)·s + β over R = B·(G + L) values.
                            let (gamma, mu, inv) = (cv[2 * n + i] as f64, st.mean[i] as f64, st.inv_std[i] as f64);
                            let r = (b * width) as f64;
                            let dgamma = inv * (s1 - mu * s0);
                            da[i] = dgamma as f32;
                            dc[i] = s0 as f32;
                            k[i] = (gamma * inv) as f32;
                            alpha[i] = (-gamma * inv * inv * dgamma / r) as f32;
                            delta[i] = (gamma * inv * (-s0 / r + mu * inv * dgamma / r)) as f32;
                        }
                        None => {
                            da[i] = s1 as f32;
                            dc[i] = s0 as f32;
                            k[i] = cv[2 * n + i];
                        }
                    }
                }
                // Per cloud: ∂/∂g, ∂/∂L and each point's share of ∂/∂u.
                let per: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = (0..b)
                    .into_par_iter()
                    .map(|bi| {
                        let (go, gh) = gv[bi * 2 * gw..(bi + 1) * 2 * gw].split_at(gw);
                        let mut dg = vec![0f32; 2 * gw];
                        let mut dl = vec![0f32; n * lw];
                        let mut du = vec![0f32; 2 * n];
                        let (mut z, mut m) = (vec![0f32; width], vec![0f32; width]);
                        for i in 0..n {
                            masked(bi, i, &mut z, &mut m);
                            let (uo, uh) = (cv[i], cv[n + i]);
                            let (mut duo, mut duh) = (0f32, 0f32);
                            for j in 0..gw {
                                let dz = k[i] * m[j] + alpha[i] * z[j] + delta[i];
                                dg[j] += dz * uo;
                                dg[gw + j] += dz * uh;
                                duo += dz * go[j];
                                duh += dz * gh[j];
                            }
                            for j in 0..lw {
                                dl[i * lw + j] = k[i] * m[gw + j] + alpha[i] * z[gw + j] + delta[i];
                            }
                            du[i] = duo;
                            du[n + i] = duh;
                        }
                        (dg, dl, du)
                    })
                    .collect();
                let mut dg = Vec::with_capacity(b * 2 * gw);
                let mut dl = Vec::with_capacity(b * n * lw);
                let mut dcoef = vec![0f32; 4 * n];
                for (g, l, u) in per {
                    dg.extend(g);
                    dl.extend(l);
                    dcoef[..2 * n].iter_mut().zip(u).for_each(|(d, u)| *d += u);
                }
                dcoef[2 * n..3 * n].copy_from_slice(&da);
                dcoef[3 * n..].copy_from_slice(&dc);
                (dg, dl, dcoef)
            })
        })??;
        let dev = g.device();
        Ok((
            Some(Tensor::from_vec(dg, (b, 2, gw), dev)?),
            Some(Tensor::from_vec(dl, (b, n, lw), dev)?),
            Some(Tensor::from_vec(dcoef, (4, n), dev)?),
        ))
    }
}

/// A dense layer with its BatchNorm and activation followed by the max-pool over points, as
/// one operation: (x [B, N, in], W [out, in], p [2, out]) → max_n act(a·z + c) with
/// z = x·Wᵀ, [B, out], act = ReLU or identity — the layer that ends a PointNet. In evaluation
/// p = (a; c) (BatchNorm folded) and points are processed in chunks, so the [B, N, out] output
/// is never held. With `batch_norm` (training) p = (γ; β) and z is normalised with its batch
/// statistics over all B·N rows; z is kept for the backward pass, but the layer output and the
/// mostly-zero gradient a separate max-pool would pass back are not. The gradient goes to the
/// first maximum of each channel, as PyTorch's.
pub struct DenseMax {
    batch_norm: bool,
    relu: bool,
    eps: f32,
    stats: StatsHandle,
    argmax: Mutex<Vec<u32>>,
    /// z [B·N, out] (BatchNorm mode).
    z: Mutex<Option<Vec<f32>>>,
}

impl DenseMax {
    /// The operation; `batch_norm` uses batch statistics (training), `relu` applies the ReLU
    /// before the maximum.
    pub fn new(batch_norm: bool, relu: bool, eps: f64) -> Self {
        DenseMax {
            batch_norm,
            relu,
            eps: eps as f32,
            stats: StatsHandle::new(),
            argmax: Mutex::new(Vec::new()),
            z: Mutex::new(None),
        }
    }

    /// A handle on the batch statistics the forward pass will compute.
    pub fn stats(&self) -> StatsHandle {
        self.stats.share()
    }
}

/// Folds the maximum of act(a·z + c) over the rows of `z` [rows, out] (row numbers from
/// `first`) into `best` and `arg`.
#[allow(clippy::too_many_arguments)]
fn max_rows(z: &[f32], out: usize, first: usize, a: &[f32], c: &[f32], relu: bool, best: &mut [f32], arg: &mut [u32]) {
    let (best, arg) = (&mut best[..out], &mut arg[..out]);
    let (a, c) = (&a[..out], &c[..out]);
    let floor = if relu { 0.0 } else { f32::NEG_INFINITY };
    for (r, zr) in z.chunks_exact(out).enumerate() {
        let row = (first + r) as u32;
        // Branch-free, with masks instead of selects, so that the loop vectorises.
        for j in 0..out {
            let v = zr[j] * a[j] + c[j];
            let v = if v > floor { v } else { floor };
            let mask = ((v > best[j]) as u32).wrapping_neg();
            arg[j] = (arg[j] & !mask) | (row & mask);
            best[j] = if v > best[j] { v } else { best[j] };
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
        let relu = self.relu;
        let mut best = vec![f32::NEG_INFINITY; b * out];
        let mut arg = vec![0u32; b * out];
        if self.batch_norm {
            let mut z = vec![0f32; b * n * out];
            matmul_bt(&mut z, x, w, b * n, input, out);
            let stats = batch_stats(&z, b * n, out, self.eps);
            let a: Vec<f32> = (0..out).map(|j| p[j] * stats.inv_std[j]).collect();
            let c: Vec<f32> = (0..out).map(|j| p[out + j] - stats.mean[j] * a[j]).collect();
            best.par_chunks_mut(out)
                .zip(arg.par_chunks_mut(out))
                .enumerate()
                .for_each(|(bi, (bb, ab))| {
                    max_rows(&z[bi * n * out..(bi + 1) * n * out], out, 0, &a, &c, relu, bb, ab)
                });
            self.stats.set(Some(stats));
            *self.z.lock().expect("lock") = Some(z);
        } else {
            let (a, c) = (&p[..out], &p[out..]);
            // Chunks of 256 points (each product stays in cache), one thread per chunk with a
            // sequential product, so that the maximum runs in parallel too; the chunks' maxima
            // are then merged in point order (the first maximum wins, as before).
            let chunk = 256.min(n);
            let per_cloud = n.div_ceil(chunk);
            let maxima: Vec<(Vec<f32>, Vec<u32>)> = (0..b * per_cloud)
                .into_par_iter()
                .map_init(
                    || vec![0f32; chunk * out],
                    |z, item| {
                        let (bi, start) = (item / per_cloud, (item % per_cloud) * chunk);
                        let rows = chunk.min(n - start);
                        let xs = &x[(bi * n + start) * input..(bi * n + start + rows) * input];
                        matmul_bt_on(&mut z[..rows * out], xs, w, (rows, input, out), faer::Par::Seq);
                        let (mut bb, mut ab) = (vec![f32::NEG_INFINITY; out], vec![0u32; out]);
                        max_rows(&z[..rows * out], out, start, a, c, relu, &mut bb, &mut ab);
                        (bb, ab)
                    },
                )
                .collect();
            for (item, (bb, ab)) in maxima.iter().enumerate() {
                let bi = item / per_cloud;
                for j in 0..out {
                    if bb[j] > best[bi * out + j] {
                        best[bi * out + j] = bb[j];
                        arg[bi * out + j] = ab[j];
                    }
                }
            }
            self.stats.set(None);
            *self.z.lock().expect("lock") = None;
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
        // Only the arg-max row of each channel receives the gradient (none under a closed ReLU).
        let open = |k: usize| !self.relu || y[k] > 0.0;
        let mut dx = vec![0f32; b * n * input];
        let mut dw = vec![0f32; out * input];
        let mut dp = vec![0f32; 2 * out];
        if self.batch_norm {
            let z = self.z.lock().expect("lock");
            let z = z.as_ref().expect("BatchNorm mode keeps z");
            let stats = self.stats.0.lock().expect("lock");
            let stats = stats.as_ref().expect("BatchNorm mode keeps its statistics");
            let (mean, inv_std) = (&stats.mean, &stats.inv_std);
            // dβ = Σ g, dγ = Σ g·x̂ over the arg-max rows only.
            for bi in 0..b {
                for j in 0..out {
                    let k = bi * out + j;
                    if open(k) {
                        let r = bi * n + arg[k] as usize;
                        dp[j] += g[k] * (z[r * out + j] - mean[j]) * inv_std[j];
                        dp[out + j] += g[k];
                    }
                }
            }
            // dz = γ·s·(g − dβ/R − x̂·dγ/R), dense although g is not.
            let rows = (b * n) as f32;
            let k: Vec<f32> = (0..out).map(|j| pv[j] * inv_std[j]).collect();
            let (mg, mgx): (Vec<f32>, Vec<f32>) = (
                (0..out).map(|j| dp[out + j] / rows).collect(),
                (0..out).map(|j| dp[j] / rows).collect(),
            );
            let mut dz = vec![0f32; b * n * out];
            dz.par_chunks_mut(out * CHUNK)
                .zip(z.par_chunks(out * CHUNK))
                .for_each(|(dc, zc)| {
                    for (dr, zr) in dc.chunks_mut(out).zip(zc.chunks(out)) {
                        for j in 0..out {
                            dr[j] = -k[j] * (mg[j] + (zr[j] - mean[j]) * inv_std[j] * mgx[j]);
                        }
                    }
                });
            for bi in 0..b {
                for j in 0..out {
                    let kk = bi * out + j;
                    if open(kk) {
                        dz[(bi * n + arg[kk] as usize) * out + j] += k[j] * g[kk];
                    }
                }
            }
            with_data(x, |xv| matmul_at(&mut dw, &dz, xv, b * n, out, input))?;
            with_data(w, |wv| matmul_ab(&mut dx, &dz, wv, b * n, out, input))?;
        } else {
            with_data(x, |xv| {
                with_data(w, |wv| {
                    for bi in 0..b {
                        for j in 0..out {
                            let k = bi * out + j;
                            if !open(k) {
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
                })
            })??;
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
    fn dense_max_equals_the_layer_then_the_maximum_in_both_modes() {
        for (train, relu) in [(false, false), (false, true), (true, false), (true, true)] {
            let inputs = [randn(&[2, 300, 5], 1), randn(&[7, 5], 2), randn(&[2, 7], 3)];
            compare(
                &inputs,
                |t| t[0].apply_op3(&t[1], &t[2], DenseMax::new(train, relu, 1e-5)).unwrap(),
                |t| {
                    let mut z = t[0].broadcast_matmul(&t[1].t().unwrap()).unwrap();
                    if train {
                        // Batch statistics over all B·N rows.
                        let mean = z.mean_keepdim(1).unwrap().mean_keepdim(0).unwrap();
                        let c = z.broadcast_sub(&mean).unwrap();
                        let var = c.sqr().unwrap().mean_keepdim(1).unwrap().mean_keepdim(0).unwrap();
                        z = c.broadcast_div(&(var + 1e-5).unwrap().sqrt().unwrap()).unwrap();
                    }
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
    fn fuse_rows_equal_the_rank_one_sum_with_bnfuse_in_both_modes() {
        let (b, n, g, l) = (3, 6, 4, 3);
        let inputs = [randn(&[b, 2, g], 7), randn(&[b, n, l], 8), randn(&[4, n], 9)];
        for train in [false, true] {
            compare(
                &inputs,
                |t| t[0].apply_op3(&t[1], &t[2], FuseRows::new(train, 1e-5)).unwrap(),
                |t| {
                    let col = |i: usize| t[2].get(i).unwrap().reshape((1, n, 1)).unwrap();
                    let gl = |i: usize| t[0].narrow(1, i, 1).unwrap();
                    let global = col(0)
                        .broadcast_mul(&gl(0))
                        .unwrap()
                        .broadcast_add(&col(1).broadcast_mul(&gl(1)).unwrap())
                        .unwrap();
                    let mut z = Tensor::cat(&[&global, &t[1]], 2).unwrap();
                    if train {
                        // Statistics per point over the batch and all columns.
                        let mean = z.mean_keepdim(2).unwrap().mean_keepdim(0).unwrap();
                        let c = z.broadcast_sub(&mean).unwrap();
                        let var = c.sqr().unwrap().mean_keepdim(2).unwrap().mean_keepdim(0).unwrap();
                        z = c.broadcast_div(&(var + 1e-5).unwrap().sqrt().unwrap()).unwrap();
                    }
                    z.broadcast_mul(&col(2))
                        .unwrap()
                        .broadcast_add(&col(3))
                        .unwrap()
                        .relu()
                        .unwrap()
                },
            );
        }
    }

    #[test]
    fn fuse_rows_report_the_batch_statistics_of_each_point() {
        let (b, n, g, l) = (2, 5, 3, 2);
        let (gs, ls) = (randn(&[b, 2, g], 10), randn(&[b, n, l], 11));
        let coef = randn(&[4, n], 12);
        let op = FuseRows::new(true, 1e-5);
        let stats = op.stats();
        gs.apply_op3(&ls, &coef, op).unwrap();
        let (mean, var) = stats.batch_stats().unwrap();
        let (gv, lv, cv): (Vec<f32>, Vec<f32>, Vec<f32>) = (
            gs.flatten_all().unwrap().to_vec1().unwrap(),
            ls.flatten_all().unwrap().to_vec1().unwrap(),
            coef.flatten_all().unwrap().to_vec1().unwrap(),
        );
        for i in 0..n {
            let mut values = Vec::new();
            for bi in 0..b {
                for j in 0..g {
                    values.push(cv[i] * gv[bi * 2 * g + j] + cv[n + i] * gv[bi * 2 * g + g + j]);
                }
                values.extend(&lv[(bi * n + i) * l..(bi * n + i + 1) * l]);
            }
            let m = values.iter().sum::<f32>() / values.len() as f32;
            let v = values.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / values.len() as f32;
            assert!((mean[i] - m).abs() < 1e-5 && (var[i] - v).abs() < 1e-5, "point {i}");
        }
    }
}
