//! The layer's two heavy stages as fused CPU operations with their own backward passes:
//!
//! - [`VertexStage`]: blend shapes and pose correctives (one matrix product), linear blend
//!   skinning and the translation;
//! - [`Chain`]: forward kinematics down the joint tree and the skinning transforms.
//!
//! Written as tensor operations, the vertex stage makes candle keep and differentiate several
//! [B, V, 3]-sized intermediates, and candle's backward also forms gradients for the constant
//! blend-shape matrices and reduces broadcasts to them; that dominated the layer's time. Here
//! forward and backward are single passes (a `faer` matrix product, then a loop over the
//! vertices with each vertex's sparse weights, parallel over the batch) and only the inputs
//! that need gradients get them. The chain, as tensor operations, is some forty small
//! operations whose per-operation cost dominated at small batches. Other devices use the
//! tensor-operation forms ([`vertex_stage_tensor_ops`], `ManoLayer::chain_tensor_ops`); a test
//! checks that the two agree in value and gradient.

use std::sync::Arc;

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, WithDType};
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use crate::model::NUM_JOINTS;

/// Joint transform of the chain: row-major 3×3 rotation and translation.
type Affine<F> = ([F; 9], [F; 3]);

/// Values per joint transform: a row-major 3×4 [R | t].
const T: usize = 12;

/// The float types the kernel runs in.
trait Real: WithDType + faer::traits::RealField {}
impl Real for f32 {}
impl Real for f64 {}

/// Constants of the vertex stage, shared by forward and backward.
#[derive(Debug)]
pub(crate) struct VertexConstants {
    num_vertices: usize,
    /// Rows of `dirs`: β components, then (if any) the 135 pose-corrective inputs.
    num_coeffs: usize,
    /// [C, V·3] row-major, f64 and f32 copies.
    dirs64: Vec<f64>,
    dirs32: Vec<f32>,
    /// [V·3].
    template64: Vec<f64>,
    template32: Vec<f32>,
    /// CSR skinning weights: the non-zero (joint, weight) pairs of each vertex.
    offsets: Vec<usize>,
    entries: Vec<(usize, f64)>,
}

impl VertexConstants {
    /// `dirs` [C, V·3], `template` [V·3], dense `weights` [V, 16].
    pub(crate) fn new(dirs: Vec<f64>, num_coeffs: usize, template: Vec<f64>, weights: &[f64]) -> Self {
        let num_vertices = template.len() / 3;
        let mut offsets = vec![0];
        let mut entries = Vec::new();
        for v in 0..num_vertices {
            for j in 0..NUM_JOINTS {
                let w = weights[v * NUM_JOINTS + j];
                if w != 0.0 {
                    entries.push((j, w));
                }
            }
            offsets.push(entries.len());
        }
        VertexConstants {
            num_vertices,
            num_coeffs,
            dirs32: dirs.iter().map(|&x| x as f32).collect(),
            dirs64: dirs,
            template32: template.iter().map(|&x| x as f32).collect(),
            template64: template,
            offsets,
            entries,
        }
    }

    fn dirs<F: Real>(&self) -> &[F] {
        cast(&self.dirs32, &self.dirs64)
    }

    fn template<F: Real>(&self) -> &[F] {
        cast(&self.template32, &self.template64)
    }

    /// Blended transform of vertex `v` from one hand's joint transforms.
    #[inline(always)]
    fn blend<F: Real>(&self, v: usize, a: &[[F; T]; NUM_JOINTS]) -> [F; T] {
        let mut t = [F::zero(); T];
        for &(j, w) in &self.entries[self.offsets[v]..self.offsets[v + 1]] {
            let w = F::from_f64(w);
            for k in 0..T {
                t[k] += w * a[j][k];
            }
        }
        t
    }

    /// Rest-pose vertices of every hand: template + coeffs · dirs, [B, V·3].
    fn shaped<F: Real>(&self, coeffs: &[F], batch: usize) -> Vec<F> {
        let n = 3 * self.num_vertices;
        let mut out: Vec<F> = self.template::<F>().repeat(batch);
        {
            let dst = MatMut::from_row_major_slice_mut(&mut out, batch, n);
            let lhs = MatRef::from_row_major_slice(coeffs, batch, self.num_coeffs);
            let rhs = MatRef::from_row_major_slice(self.dirs::<F>(), self.num_coeffs, n);
            faer::linalg::matmul::matmul(dst, Accum::Add, lhs, rhs, F::one(), Par::rayon(0));
        }
        out
    }

    /// Skins the rest-pose vertices `verts` [B, V·3] (from [`Self::shaped`]) in place.
    fn forward<F: Real>(&self, mut verts: Vec<F>, a: &[F], transl: &[F]) -> Vec<F> {
        let nv = self.num_vertices;
        verts
            .par_chunks_mut(3 * nv)
            .zip(a.par_chunks(NUM_JOINTS * T))
            .zip(transl.par_chunks(3))
            .for_each(|((verts, a), tr)| {
                let a = transforms(a);
                for (v, p) in verts.chunks_exact_mut(3).enumerate() {
                    let t = self.blend(v, &a);
                    let q = [p[0], p[1], p[2]];
                    for i in 0..3 {
                        p[i] = t[4 * i] * q[0] + t[4 * i + 1] * q[1] + t[4 * i + 2] * q[2] + t[4 * i + 3] + tr[i];
                    }
                }
            });
        verts
    }

    /// Gradients of Σ out ⊙ g (g [B, V·3]) given the rest-pose vertices `verts` [B, V·3], per
    /// batch row [dcoeffs (C) | dA (16·12) | dtransl (3)].
    fn backward<F: Real>(&self, verts: &[F], a: &[F], g: &[F]) -> Vec<F> {
        let nv = self.num_vertices;
        let batch = g.len() / (3 * nv);
        let c = self.num_coeffs;
        let width = c + NUM_JOINTS * T + 3;
        let mut out = vec![F::zero(); batch * width];
        // Gradient with respect to the rest-pose vertices, [B, V·3].
        let mut dv = vec![F::zero(); batch * 3 * nv];
        out.par_chunks_mut(width)
            .zip(dv.par_chunks_mut(3 * nv))
            .zip(a.par_chunks(NUM_JOINTS * T))
            .zip(verts.par_chunks(3 * nv).zip(g.par_chunks(3 * nv)))
            .for_each(|(((row, dv), a), (verts, g))| {
                let a = transforms(a);
                let mut da = [[F::zero(); T]; NUM_JOINTS];
                let mut dt = [F::zero(); 3];
                for v in 0..nv {
                    let t = self.blend(v, &a);
                    let p = [verts[3 * v], verts[3 * v + 1], verts[3 * v + 2], F::one()];
                    let gv = [g[3 * v], g[3 * v + 1], g[3 * v + 2]];
                    for k in 0..3 {
                        dv[3 * v + k] = t[k] * gv[0] + t[4 + k] * gv[1] + t[8 + k] * gv[2];
                        dt[k] += gv[k];
                    }
                    let mut outer = [F::zero(); T];
                    for i in 0..3 {
                        for k in 0..4 {
                            outer[4 * i + k] = gv[i] * p[k];
                        }
                    }
                    for &(j, w) in &self.entries[self.offsets[v]..self.offsets[v + 1]] {
                        let w = F::from_f64(w);
                        for k in 0..T {
                            da[j][k] += w * outer[k];
                        }
                    }
                }
                for (dst, src) in row[c..c + NUM_JOINTS * T].chunks_exact_mut(T).zip(&da) {
                    dst.copy_from_slice(src);
                }
                row[c + NUM_JOINTS * T..].copy_from_slice(&dt);
            });
        {
            // dcoeffs = dv · dirsᵀ, written into the first C columns of each row.
            let mut dc = vec![F::zero(); batch * c];
            let dst = MatMut::from_row_major_slice_mut(&mut dc, batch, c);
            let lhs = MatRef::from_row_major_slice(&dv, batch, 3 * nv);
            let rhs = MatRef::from_row_major_slice(self.dirs::<F>(), c, 3 * nv).transpose();
            faer::linalg::matmul::matmul(dst, Accum::Replace, lhs, rhs, F::one(), Par::rayon(0));
            for (row, d) in out.chunks_exact_mut(width).zip(dc.chunks_exact(c)) {
                row[..c].copy_from_slice(d);
            }
        }
        out
    }
}

/// Picks the f32 or f64 copy of a constant for the kernel's float type.
#[allow(clippy::ptr_arg)] // `Vec` because `Any` needs a sized type to downcast to.
fn cast<'a, F: Real>(a32: &'a Vec<f32>, a64: &'a Vec<f64>) -> &'a [F] {
    let (a32, a64): (&dyn std::any::Any, &dyn std::any::Any) = (a32, a64);
    a32.downcast_ref::<Vec<F>>()
        .or_else(|| a64.downcast_ref::<Vec<F>>())
        .expect("the kernel runs in f32 or f64")
}

/// One hand's 16 joint transforms as fixed-size rows (lets the compiler vectorise the blends).
fn transforms<F: Real>(a: &[F]) -> [[F; T]; NUM_JOINTS] {
    let mut out = [[F::zero(); T]; NUM_JOINTS];
    for (dst, src) in out.iter_mut().zip(a.chunks_exact(T)) {
        dst.copy_from_slice(src);
    }
    out
}

fn contiguous<'a, F: WithDType>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [F]> {
    let data = s.as_slice::<F>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("vertex stage: {what} must be contiguous"),
    }
}

/// Runs `f` on the three inputs in their float type.
fn dispatch(
    (s1, l1): (&CpuStorage, &Layout),
    (s2, l2): (&CpuStorage, &Layout),
    (s3, l3): (&CpuStorage, &Layout),
    f32_fn: impl Fn(&[f32], &[f32], &[f32]) -> Vec<f32>,
    f64_fn: impl Fn(&[f64], &[f64], &[f64]) -> Vec<f64>,
) -> Result<CpuStorage> {
    Ok(match (s1, s2, s3) {
        (CpuStorage::F32(_), CpuStorage::F32(_), CpuStorage::F32(_)) => CpuStorage::F32(f32_fn(
            contiguous(s1, l1, "coefficients")?,
            contiguous(s2, l2, "joint transforms")?,
            contiguous(s3, l3, "translation or gradient")?,
        )),
        (CpuStorage::F64(_), CpuStorage::F64(_), CpuStorage::F64(_)) => CpuStorage::F64(f64_fn(
            contiguous(s1, l1, "coefficients")?,
            contiguous(s2, l2, "joint transforms")?,
            contiguous(s3, l3, "translation or gradient")?,
        )),
        _ => candle_core::bail!("vertex stage: inputs must all be f32 or all f64"),
    })
}

/// (coeffs [B, C], A [B, 16, 12], transl [B, 3]) → vertices [B, V, 3]. One per forward pass:
/// it keeps the rest-pose vertices it computed for its backward pass (saving a matrix product).
pub(crate) struct VertexStage {
    constants: Arc<VertexConstants>,
    rest: std::sync::Mutex<Option<CpuStorage>>,
}

impl VertexStage {
    pub(crate) fn new(constants: Arc<VertexConstants>) -> Self {
        VertexStage {
            constants,
            rest: std::sync::Mutex::new(None),
        }
    }
}

impl CustomOp3 for VertexStage {
    fn name(&self) -> &'static str {
        "mano-vertex-stage"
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
        let b = l3.dims()[0];
        let k = &self.constants;
        let keep = |rest: CpuStorage| *self.rest.lock().expect("cache lock") = Some(rest);
        let out = dispatch(
            (s1, l1),
            (s2, l2),
            (s3, l3),
            |c, a, t| {
                let rest = k.shaped(c, b);
                keep(CpuStorage::F32(rest.clone()));
                k.forward(rest, a, t)
            },
            |c, a, t| {
                let rest = k.shaped(c, b);
                keep(CpuStorage::F64(rest.clone()));
                k.forward(rest, a, t)
            },
        )?;
        Ok((out, Shape::from((b, k.num_vertices, 3))))
    }

    fn bwd(
        &self,
        coeffs: &Tensor,
        a: &Tensor,
        transl: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let b = transl.dims()[0];
        let c = self.constants.num_coeffs;
        let grad = grad.reshape((b, 3 * self.constants.num_vertices))?.contiguous()?;
        let rest = self.rest.lock().expect("cache lock").take();
        let all = coeffs.apply_op3_no_bwd(
            a,
            &grad,
            &VertexStageGrad {
                constants: self.constants.clone(),
                rest,
            },
        )?;
        let dc = Some(all.narrow(1, 0, c)?);
        let da = all.narrow(1, c, NUM_JOINTS * T)?.reshape(a.shape())?;
        let dt = all.narrow(1, c + NUM_JOINTS * T, 3)?;
        Ok((dc, Some(da), Some(dt)))
    }
}

/// (coeffs, A, output gradient [B, V·3]) → [B, C + 16·12 + 3], with the forward pass's
/// rest-pose vertices when it kept them.
struct VertexStageGrad {
    constants: Arc<VertexConstants>,
    rest: Option<CpuStorage>,
}

impl CustomOp3 for VertexStageGrad {
    fn name(&self) -> &'static str {
        "mano-vertex-stage-backward"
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
        let b = l3.dims()[0];
        let k = &self.constants;
        let n = b * 3 * k.num_vertices;
        // The kept rest-pose vertices if they fit, else recomputed.
        let out = dispatch(
            (s1, l1),
            (s2, l2),
            (s3, l3),
            |c, a, g| match &self.rest {
                Some(CpuStorage::F32(rest)) if rest.len() == n => k.backward(rest, a, g),
                _ => k.backward(&k.shaped(c, b), a, g),
            },
            |c, a, g| match &self.rest {
                Some(CpuStorage::F64(rest)) if rest.len() == n => k.backward(rest, a, g),
                _ => k.backward(&k.shaped(c, b), a, g),
            },
        )?;
        Ok((out, Shape::from((b, k.num_coeffs + NUM_JOINTS * T + 3))))
    }
}

/// The vertex stage as tensor operations (any device): `dirs` [C, V·3],
/// `template` [1, V·3], `weights` [V, 16], `coeffs` [B, C], `a` [B, 16, 12], `transl` [B, 3].
pub(crate) fn vertex_stage_tensor_ops(
    dirs: &Tensor,
    template: &Tensor,
    weights: &Tensor,
    coeffs: &Tensor,
    a: &Tensor,
    transl: &Tensor,
) -> Result<Tensor> {
    let (b, _, _) = a.dims3()?;
    let v = weights.dims()[0];
    let rest = coeffs.matmul(dirs)?.broadcast_add(template)?.reshape((b, v, 3))?;
    let blended = weights.broadcast_matmul(a)?.reshape((b, v, 3, 4))?;
    let ones = Tensor::ones((b, v, 1), rest.dtype(), rest.device())?;
    let homog = Tensor::cat(&[&rest, &ones], 2)?;
    blended
        .broadcast_mul(&homog.unsqueeze(2)?)?
        .sum(3)?
        .broadcast_add(&transl.unsqueeze(1)?)
}

/// Row-major 3×3 times 3×3.
fn mul33<F: Real>(a: &[F; 9], b: &[F; 9]) -> [F; 9] {
    let mut c = [F::zero(); 9];
    for i in 0..3 {
        for j in 0..3 {
            c[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
        }
    }
    c
}

/// Row-major 3×3 times a vector.
fn mul3<F: Real>(a: &[F; 9], v: &[F; 3]) -> [F; 3] {
    [0, 1, 2].map(|i| a[3 * i] * v[0] + a[3 * i + 1] * v[1] + a[3 * i + 2] * v[2])
}

/// Transposed row-major 3×3 times a vector.
fn mul3t<F: Real>(a: &[F; 9], v: &[F; 3]) -> [F; 3] {
    [0, 1, 2].map(|i| a[i] * v[0] + a[3 + i] * v[1] + a[6 + i] * v[2])
}

/// Output width per joint of [`Chain`]: A_j (3×4) then the joint's posed position.
const CHAIN_OUT: usize = 15;

/// Forward kinematics (docs/method.md "Hand model") and the skinning transforms:
/// (R [B, 16, 9], rest joints J [B, 16, 3]) → [B, 16, 15] holding, per joint,
/// A_j = [G_R | G_t − G_R·J_j] (row-major 3×4), then G_t (the posed joint).
/// G_j = G_parent ∘ [R_j | J_j − J_parent]; the root's G is [R_0 | J_0].
pub(crate) struct Chain(pub(crate) [usize; NUM_JOINTS]);

impl Chain {
    fn globals<F: Real>(&self, rot: &[F], joints: &[F]) -> Vec<Affine<F>> {
        let mut g: Vec<Affine<F>> = Vec::with_capacity(NUM_JOINTS);
        for j in 0..NUM_JOINTS {
            let r: [F; 9] = rot[9 * j..9 * j + 9].try_into().expect("9 values");
            let jj = [joints[3 * j], joints[3 * j + 1], joints[3 * j + 2]];
            if j == 0 {
                g.push((r, jj));
            } else {
                let p = self.0[j];
                let t = [0, 1, 2].map(|k| jj[k] - joints[3 * p + k]);
                let (pr, pt) = g[p];
                let moved = mul3(&pr, &t);
                g.push((mul33(&pr, &r), [0, 1, 2].map(|k| moved[k] + pt[k])));
            }
        }
        g
    }

    fn forward<F: Real>(&self, rot: &[F], joints: &[F]) -> Vec<F> {
        let batch = joints.len() / (3 * NUM_JOINTS);
        let mut out = vec![F::zero(); batch * NUM_JOINTS * CHAIN_OUT];
        out.par_chunks_mut(NUM_JOINTS * CHAIN_OUT)
            .zip(rot.par_chunks(9 * NUM_JOINTS).zip(joints.par_chunks(3 * NUM_JOINTS)))
            .for_each(|(out, (rot, joints))| {
                for (j, (gr, gt)) in self.globals(rot, joints).into_iter().enumerate() {
                    let o = &mut out[CHAIN_OUT * j..CHAIN_OUT * (j + 1)];
                    let moved = mul3(&gr, &[joints[3 * j], joints[3 * j + 1], joints[3 * j + 2]]);
                    for i in 0..3 {
                        o[4 * i..4 * i + 3].copy_from_slice(&gr[3 * i..3 * i + 3]);
                        o[4 * i + 3] = gt[i] - moved[i];
                        o[12 + i] = gt[i];
                    }
                }
            });
        out
    }

    /// Gradients (dR [16 × 9] | dJ [16 × 3]) per batch row from the output gradient.
    fn backward<F: Real>(&self, rot: &[F], joints: &[F], grad: &[F]) -> Vec<F> {
        let batch = joints.len() / (3 * NUM_JOINTS);
        let mut out = vec![F::zero(); batch * NUM_JOINTS * 12];
        out.par_chunks_mut(NUM_JOINTS * 12)
            .zip(rot.par_chunks(9 * NUM_JOINTS))
            .zip(
                joints
                    .par_chunks(3 * NUM_JOINTS)
                    .zip(grad.par_chunks(NUM_JOINTS * CHAIN_OUT)),
            )
            .for_each(|((out, rot), (joints, grad))| {
                let g = self.globals(rot, joints);
                let jt = |j: usize| [joints[3 * j], joints[3 * j + 1], joints[3 * j + 2]];
                let mut d_gr = [[F::zero(); 9]; NUM_JOINTS];
                let mut d_gt = [[F::zero(); 3]; NUM_JOINTS];
                let mut d_r = [[F::zero(); 9]; NUM_JOINTS];
                let mut d_j = [[F::zero(); 3]; NUM_JOINTS];
                // Through the outputs: A_R = G_R, A_t = G_t − G_R·J_j, position = G_t.
                for j in 0..NUM_JOINTS {
                    let o = &grad[CHAIN_OUT * j..CHAIN_OUT * (j + 1)];
                    let da_t = [o[3], o[7], o[11]];
                    let jj = jt(j);
                    for i in 0..3 {
                        for k in 0..3 {
                            d_gr[j][3 * i + k] += o[4 * i + k] - da_t[i] * jj[k];
                        }
                        d_gt[j][i] += da_t[i] + o[12 + i];
                    }
                    let back = mul3t(&g[j].0, &da_t);
                    for k in 0..3 {
                        d_j[j][k] -= back[k];
                    }
                }
                // Down the tree in reverse: children (higher ids) before their parents.
                for j in (1..NUM_JOINTS).rev() {
                    let p = self.0[j];
                    let r: [F; 9] = rot[9 * j..9 * j + 9].try_into().expect("9 values");
                    let t = [0, 1, 2].map(|k| jt(j)[k] - jt(p)[k]);
                    let pr = g[p].0;
                    // G_R_j = G_R_p · R_j
                    for i in 0..3 {
                        for k in 0..3 {
                            let mut acc = F::zero();
                            let mut acc_r = F::zero();
                            for m in 0..3 {
                                acc += d_gr[j][3 * i + m] * r[3 * k + m];
                                acc_r += pr[3 * m + i] * d_gr[j][3 * m + k];
                            }
                            d_gr[p][3 * i + k] += acc;
                            d_r[j][3 * i + k] += acc_r;
                        }
                    }
                    // G_t_j = G_R_p · t_j + G_t_p, t_j = J_j − J_p
                    let dgt = d_gt[j];
                    for i in 0..3 {
                        for k in 0..3 {
                            d_gr[p][3 * i + k] += dgt[i] * t[k];
                        }
                        d_gt[p][i] += dgt[i];
                    }
                    let dt = mul3t(&pr, &dgt);
                    for k in 0..3 {
                        d_j[j][k] += dt[k];
                        d_j[p][k] -= dt[k];
                    }
                }
                // The root: G_R_0 = R_0, G_t_0 = J_0.
                for k in 0..9 {
                    d_r[0][k] += d_gr[0][k];
                }
                for k in 0..3 {
                    d_j[0][k] += d_gt[0][k];
                }
                for j in 0..NUM_JOINTS {
                    out[9 * j..9 * j + 9].copy_from_slice(&d_r[j]);
                    out[9 * NUM_JOINTS + 3 * j..9 * NUM_JOINTS + 3 * j + 3].copy_from_slice(&d_j[j]);
                }
            });
        out
    }
}

impl candle_core::CustomOp2 for Chain {
    fn name(&self) -> &'static str {
        "mano-kinematic-chain"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let b = l2.dims()[0];
        let out = match (s1, s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_)) => {
                CpuStorage::F32(self.forward(contiguous(s1, l1, "rotations")?, contiguous(s2, l2, "joints")?))
            }
            (CpuStorage::F64(_), CpuStorage::F64(_)) => {
                CpuStorage::F64(self.forward(contiguous(s1, l1, "rotations")?, contiguous(s2, l2, "joints")?))
            }
            _ => candle_core::bail!("kinematic chain: inputs must both be f32 or both f64"),
        };
        Ok((out, Shape::from((b, NUM_JOINTS, CHAIN_OUT))))
    }

    fn bwd(
        &self,
        rot: &Tensor,
        joints: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let b = joints.dims()[0];
        let all = rot.apply_op3_no_bwd(joints, &grad.contiguous()?, &ChainGrad(self.0))?;
        let dr = all.narrow(1, 0, 9 * NUM_JOINTS)?.reshape(rot.shape())?;
        let dj = all
            .narrow(1, 9 * NUM_JOINTS, 3 * NUM_JOINTS)?
            .reshape((b, NUM_JOINTS, 3))?;
        Ok((Some(dr), Some(dj)))
    }
}

/// The backward op of [`Chain`]: (R, J, output gradient) → [B, 16·9 + 16·3].
struct ChainGrad([usize; NUM_JOINTS]);

impl CustomOp3 for ChainGrad {
    fn name(&self) -> &'static str {
        "mano-kinematic-chain-backward"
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
        let b = l2.dims()[0];
        let chain = Chain(self.0);
        let out = dispatch(
            (s1, l1),
            (s2, l2),
            (s3, l3),
            |r, j, g| chain.backward(r, j, g),
            |r, j, g| chain.backward(r, j, g),
        )?;
        Ok((out, Shape::from((b, 12 * NUM_JOINTS))))
    }
}
