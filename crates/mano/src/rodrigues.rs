//! Axis-angle to rotation matrix, stable and differentiable at and near zero.

use candle_core::{DType, Device, Result, Tensor};

/// Below this squared angle (rad²) the Taylor forms are used; their truncation error there is
/// below 1e-13, and the exact forms are never evaluated at θ = 0 (no 0/0 in value or gradient).
pub const SMALL_ANGLE_SQ: f64 = 1e-6;

/// The linear map r ↦ vec(skew(r)), [3, 9], so that `r.matmul(SKEW)` is the cross-product matrix.
fn skew_map(dtype: DType, device: &Device) -> Result<Tensor> {
    #[rustfmt::skip]
    let m: [f64; 27] = [
        // row x: contributes to K[1,2] = -x (index 5), K[2,1] = +x (index 7)
        0., 0., 0., 0., 0., -1., 0., 1., 0.,
        // row y: K[0,2] = +y (2), K[2,0] = -y (6)
        0., 0., 1., 0., 0., 0., -1., 0., 0.,
        // row z: K[0,1] = -z (1), K[1,0] = +z (3)
        0., -1., 0., 1., 0., 0., 0., 0., 0.,
    ];
    Tensor::from_slice(&m, (3, 9), device)?.to_dtype(dtype)
}

fn identity9(dtype: DType, device: &Device) -> Result<Tensor> {
    Tensor::from_slice(&[1f64, 0., 0., 0., 1., 0., 0., 0., 1.], (1, 9), device)?.to_dtype(dtype)
}

/// Rodrigues' formula R = I + A·K + B·K², with K = skew(r), θ = |r|, A = sin θ / θ and
/// B = (1 − cos θ)/θ² written as 2·(sin(θ/2)/θ)² (no cancellation for small θ).
/// K² is formed as r rᵀ − θ² I. For θ² < [`SMALL_ANGLE_SQ`]: A = 1 − θ²/6, B = 1/2 − θ²/24.
///
/// `r`: [N, 3] axis-angle, radians. Returns [N, 9], row-major rotation matrices.
pub fn rodrigues(r: &Tensor) -> Result<Tensor> {
    let (n, _) = r.dims2()?;
    let (dtype, device) = (r.dtype(), r.device());
    let th2 = r.sqr()?.sum_keepdim(1)?; // [N, 1]
    let small = th2.lt(SMALL_ANGLE_SQ)?;
    let th2_safe = small.where_cond(&th2.ones_like()?, &th2)?;
    let th = th2_safe.sqrt()?;
    let a_exact = (th.sin()? / &th)?;
    let b_exact = ((th.affine(0.5, 0.0)?.sin()? / &th)?.sqr()? * 2.0)?;
    let a_taylor = th2.affine(-1.0 / 6.0, 1.0)?;
    let b_taylor = th2.affine(-1.0 / 24.0, 0.5)?;
    let a = small.where_cond(&a_taylor, &a_exact)?;
    let b = small.where_cond(&b_taylor, &b_exact)?;
    let eye = identity9(dtype, device)?;
    let k = r.matmul(&skew_map(dtype, device)?)?; // [N, 9]
    let rrt = r.unsqueeze(2)?.broadcast_mul(&r.unsqueeze(1)?)?.reshape((n, 9))?;
    let k2 = (rrt - th2.broadcast_mul(&eye)?)?;
    (k.broadcast_mul(&a)? + k2.broadcast_mul(&b)?)?.broadcast_add(&eye)
}

/// The continuous 6-D rotation representation (Zhou et al., CVPR 2019) to rotation matrices:
/// the two 3-vectors a₁ = `x[0..3]`, a₂ = `x[3..6]` are made orthonormal by Gram–Schmidt,
/// b₁ = a₁/|a₁|, b₂ = (a₂ − (b₁·a₂)b₁)/|…|, b₃ = b₁ × b₂, and R = [b₁ b₂ b₃] (columns).
/// Unlike axis-angle, nearby rotations always have nearby representations (no jump at π),
/// which is what a network regressing rotations needs.
///
/// `x`: [N, 6]. Returns [N, 9], row-major. Differentiable; a₁ and a₂ must not be (near)
/// parallel or zero (their norms are floored at 1e-8).
pub fn six_d_to_matrix(x: &Tensor) -> Result<Tensor> {
    let (n, w) = x.dims2()?;
    if w != 6 {
        candle_core::bail!("6-D rotations are [N, 6], got {:?}", x.dims());
    }
    let unit = |v: &Tensor| -> Result<Tensor> {
        let norm = v.sqr()?.sum_keepdim(1)?.sqrt()?.clamp(1e-8, f64::INFINITY)?;
        v.broadcast_div(&norm)
    };
    let b1 = unit(&x.narrow(1, 0, 3)?)?;
    let a2 = x.narrow(1, 3, 3)?;
    let b2 = unit(&(&a2 - b1.broadcast_mul(&(&b1 * &a2)?.sum_keepdim(1)?)?)?)?;
    let c = |v: &Tensor, i: usize| v.narrow(1, i, 1);
    let b3 = Tensor::cat(
        &[
            ((c(&b1, 1)? * c(&b2, 2)?)? - (c(&b1, 2)? * c(&b2, 1)?)?)?,
            ((c(&b1, 2)? * c(&b2, 0)?)? - (c(&b1, 0)? * c(&b2, 2)?)?)?,
            ((c(&b1, 0)? * c(&b2, 1)?)? - (c(&b1, 1)? * c(&b2, 0)?)?)?,
        ],
        1,
    )?;
    // Columns b₁ b₂ b₃: entry (i, j) = b_j[i] at i·3 + j.
    Tensor::stack(&[&b1, &b2, &b3], 2)?.reshape((n, 9))
}

/// Rotation matrix (row-major 3×3) to axis-angle, radians: the inverse of [`rodrigues`] for
/// angles in [0, π] (at π either of the two equal answers). CPU, f64; used to build pose data
/// and to write 6-D networks' rotations in the reference layout, not inside the graph.
///
/// The skew part v = 2 sin θ · axis gives the axis only while sin θ is not small: near π it
/// divides rounding noise by sin θ (for a matrix rounded to f32, a millimetre at the
/// fingertips). Beyond cos θ = −0.9 (θ > 2.69 rad) the symmetric part,
/// (R + Rᵀ)/2 − cos θ·I = (1 − cos θ)·axis·axisᵀ, gives the axis and v only its sign, and the
/// angle is atan2(|v|/2, cos θ), which stays accurate up to π. (Below that the formula is the
/// one the committed default hand was built with, kept bit for bit.)
pub fn matrix_to_axis_angle(m: &[f64; 9]) -> [f64; 3] {
    let trace = m[0] + m[4] + m[8];
    let cos = (trace - 1.0) / 2.0;
    let v = [m[7] - m[5], m[2] - m[6], m[3] - m[1]];
    if cos < -0.9 {
        let sin = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() / 2.0;
        let angle = sin.atan2(cos);
        let sym = |i: usize, j: usize| (m[3 * i + j] + m[3 * j + i]) / 2.0 - if i == j { cos } else { 0.0 };
        let k = (0..3).max_by(|&i, &j| sym(i, i).total_cmp(&sym(j, j))).unwrap_or(0);
        let column = [sym(0, k), sym(1, k), sym(2, k)];
        let norm = (column[0] * column[0] + column[1] * column[1] + column[2] * column[2]).sqrt();
        let sign = if column[0] * v[0] + column[1] * v[1] + column[2] * v[2] < 0.0 {
            -1.0
        } else {
            1.0
        };
        return column.map(|x| sign * x / norm * angle);
    }
    let angle = cos.clamp(-1.0, 1.0).acos();
    let sin = angle.sin();
    if sin.abs() < 1e-9 {
        // θ ≈ 0.
        return [v[0] / 2.0, v[1] / 2.0, v[2] / 2.0];
    }
    let s = angle / (2.0 * sin);
    [v[0] * s, v[1] * s, v[2] * s]
}

/// Rotation matrix of axis-angle `r` (CPU, f64, row-major).
pub fn axis_angle_to_matrix(r: [f64; 3]) -> [f64; 9] {
    let th = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if th < 1e-12 {
        return [1., -r[2], r[1], r[2], 1., -r[0], -r[1], r[0], 1.];
    }
    let (x, y, z) = (r[0] / th, r[1] / th, r[2] / th);
    let (s, c) = th.sin_cos();
    let t = 1.0 - c;
    [
        c + x * x * t,
        x * y * t - z * s,
        x * z * t + y * s,
        y * x * t + z * s,
        c + y * y * t,
        y * z * t - x * s,
        z * x * t - y * s,
        z * y * t + x * s,
        c + z * z * t,
    ]
}

/// Product of two row-major 3×3 matrices.
pub fn mat3_mul(a: &[f64; 9], b: &[f64; 9]) -> [f64; 9] {
    let mut c = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            c[3 * i + j] = (0..3).map(|k| a[3 * i + k] * b[3 * k + j]).sum();
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rot(r: [f64; 3]) -> Vec<f64> {
        let t = Tensor::new(&[r], &Device::Cpu).unwrap();
        rodrigues(&t).unwrap().flatten_all().unwrap().to_vec1().unwrap()
    }

    #[test]
    fn rodrigues_matches_the_closed_form_and_is_orthonormal() {
        for r in [
            [0.3, -1.2, 0.7],
            [1e-4, 2e-4, -3e-4],
            [0.0, 0.0, 0.0],
            [3.0, 0.1, 0.0],
            [1e-9, 0.0, 0.0],
        ] {
            let m = rot(r);
            let want = axis_angle_to_matrix(r);
            for k in 0..9 {
                assert!((m[k] - want[k]).abs() < 1e-12, "{r:?}: {m:?} vs {want:?}");
            }
            let mm: [f64; 9] = m.try_into().unwrap();
            let mut mt = mm;
            for i in 0..3 {
                for j in 0..3 {
                    mt[3 * i + j] = mm[3 * j + i];
                }
            }
            let p = mat3_mul(&mm, &mt);
            for i in 0..3 {
                for j in 0..3 {
                    assert!((p[3 * i + j] - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn gradient_at_zero_is_finite_and_equals_the_skew_map() {
        // dR/dr at r = 0 is the skew map: d(sum(R ⊙ W))/dr = [W21 - W12, W02 - W20, W10 - W01].
        let r = candle_core::Var::from_slice(&[0f64, 0., 0.], (1, 3), &Device::Cpu).unwrap();
        let w: Vec<f64> = (0..9).map(|i| (i as f64 * 0.37).sin()).collect();
        let wt = Tensor::from_slice(&w, (1, 9), &Device::Cpu).unwrap();
        let loss = (rodrigues(r.as_tensor()).unwrap() * wt).unwrap().sum_all().unwrap();
        let g = loss.backward().unwrap();
        let g: Vec<f64> = g.get(r.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let want = [w[7] - w[5], w[2] - w[6], w[3] - w[1]];
        for k in 0..3 {
            assert!((g[k] - want[k]).abs() < 1e-12, "{g:?} vs {want:?}");
        }
    }

    #[test]
    fn gradient_near_zero_matches_finite_differences_on_both_sides_of_the_switch() {
        // θ² = 1.4e-7 (Taylor branch), 2e-6 (exact branch, just above the switch), 0.3.
        let w: Vec<f64> = (0..9).map(|i| (i as f64 * 0.71 + 0.2).cos()).collect();
        let wt = Tensor::from_slice(&w, (1, 9), &Device::Cpu).unwrap();
        let f = |r: [f64; 3]| -> f64 {
            let m = axis_angle_to_matrix(r);
            m.iter().zip(&w).map(|(a, b)| a * b).sum()
        };
        for r0 in [[3e-4, -2e-4, 1e-4], [1e-3, 8e-4, -3e-4], [0.3, 0.4, -0.2]] {
            let r = candle_core::Var::from_slice(&r0, (1, 3), &Device::Cpu).unwrap();
            let loss = (rodrigues(r.as_tensor()).unwrap() * &wt).unwrap().sum_all().unwrap();
            let g: Vec<f64> = loss
                .backward()
                .unwrap()
                .get(r.as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            for k in 0..3 {
                let h = 1e-7;
                let (mut a, mut b) = (r0, r0);
                a[k] += h;
                b[k] -= h;
                let numeric = (f(a) - f(b)) / (2.0 * h);
                assert!(
                    (g[k] - numeric).abs() < 1e-7,
                    "r = {r0:?}, d/dr{k}: {} vs {numeric}",
                    g[k]
                );
            }
        }
    }

    /// The 6-D form of row-major rotations [N, 9]: their first two columns, [N, 6].
    fn matrix_to_six_d(m: &Tensor) -> Result<Tensor> {
        let n = m.dims2()?.0;
        let m = m.reshape((n, 3, 3))?;
        Tensor::cat(&[&m.narrow(2, 0, 1)?.squeeze(2)?, &m.narrow(2, 1, 1)?.squeeze(2)?], 1)
    }

    #[test]
    fn six_d_gives_rotations_and_round_trips_through_matrices() {
        let dev = Device::Cpu;
        // Arbitrary 6-vectors become proper rotations whose first column is a₁'s direction.
        let x = Tensor::new(
            &[[0.3f64, -2.0, 0.5, 1.0, 1.0, -0.7], [5.0, 0.0, 0.0, 0.1, 3.0, 0.2]],
            &dev,
        )
        .unwrap();
        let m: Vec<Vec<f64>> = six_d_to_matrix(&x).unwrap().to_vec2().unwrap();
        let xs: Vec<Vec<f64>> = x.to_vec2().unwrap();
        for (row, xr) in m.iter().zip(&xs) {
            let mm: [f64; 9] = row.clone().try_into().unwrap();
            let mt: [f64; 9] = std::array::from_fn(|k| mm[3 * (k % 3) + k / 3]);
            let p = mat3_mul(&mm, &mt);
            for (k, x) in p.iter().enumerate() {
                assert!((x - if k % 4 == 0 { 1.0 } else { 0.0 }).abs() < 1e-12, "{row:?}");
            }
            let det = mm[0] * (mm[4] * mm[8] - mm[5] * mm[7]) - mm[1] * (mm[3] * mm[8] - mm[5] * mm[6])
                + mm[2] * (mm[3] * mm[7] - mm[4] * mm[6]);
            assert!((det - 1.0).abs() < 1e-12);
            let n = (xr[0] * xr[0] + xr[1] * xr[1] + xr[2] * xr[2]).sqrt();
            for i in 0..3 {
                assert!((mm[3 * i] - xr[i] / n).abs() < 1e-12);
            }
        }
        // A rotation's 6-D form gives the rotation back, near π too.
        for r in [
            [0.3, -1.2, 0.7],
            [3.1, 0.2, -0.1],
            [0.0, 0.0, std::f64::consts::PI - 1e-6],
        ] {
            let m = Tensor::new(&[axis_angle_to_matrix(r)], &dev).unwrap();
            let back = six_d_to_matrix(&matrix_to_six_d(&m).unwrap()).unwrap();
            let d: f64 = (back - &m)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar()
                .unwrap();
            assert!(d < 1e-12, "{r:?}: {d}");
        }
    }

    #[test]
    fn six_d_gradient_matches_finite_differences() {
        let dev = Device::Cpu;
        let x0 = [0.3f64, -2.0, 0.5, 1.0, 1.0, -0.7];
        let w = Tensor::new(&[[0.2f64, -1.0, 0.4, 0.9, 0.1, -0.3, 0.5, 0.7, -0.8]], &dev).unwrap();
        let f = |x: [f64; 6]| -> f64 {
            let m = six_d_to_matrix(&Tensor::new(&[x], &dev).unwrap()).unwrap();
            (m * &w).unwrap().sum_all().unwrap().to_scalar().unwrap()
        };
        let v = candle_core::Var::new(&[x0], &dev).unwrap();
        let loss = (six_d_to_matrix(v.as_tensor()).unwrap() * &w)
            .unwrap()
            .sum_all()
            .unwrap();
        let g: Vec<f64> = loss
            .backward()
            .unwrap()
            .get(v.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        for k in 0..6 {
            let h = 1e-6;
            let (mut a, mut b) = (x0, x0);
            a[k] += h;
            b[k] -= h;
            let numeric = (f(a) - f(b)) / (2.0 * h);
            assert!((g[k] - numeric).abs() < 1e-8, "d/dx{k}: {} vs {numeric}", g[k]);
        }
    }

    #[test]
    fn axis_angle_round_trips() {
        for r in [[0.3, -1.2, 0.7], [0.0, 0.0, 1e-5], [2.5, 0.3, -0.4]] {
            let back = matrix_to_axis_angle(&axis_angle_to_matrix(r));
            for k in 0..3 {
                assert!((back[k] - r[k]).abs() < 1e-9, "{r:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn axis_angle_from_f32_matrices_near_pi_is_the_rotation() {
        // Matrices rounded to f32 (what a 6-D network's Gram–Schmidt gives) at angles up to
        // π: the axis-angle found must give the same matrix back to f32 precision.
        let axes = [[0.6, -0.64, 0.48], [0.0, 0.0, 1.0], [-0.36, 0.48, 0.8], [0.8, 0.6, 0.0]];
        for axis in axes {
            for gap in [1e-1, 1e-3, 1e-5, 1e-7, 0.0] {
                let r = axis.map(|x| x * (std::f64::consts::PI - gap));
                let m32 = axis_angle_to_matrix(r).map(|x| x as f32 as f64);
                let back = axis_angle_to_matrix(matrix_to_axis_angle(&m32));
                let worst = (0..9).map(|k| (back[k] - m32[k]).abs()).fold(0.0, f64::max);
                assert!(worst < 1e-6, "axis {axis:?}, π − {gap}: matrix off by {worst}");
            }
        }
    }
}
