//! Contact quantities of docs/method.md "Contact quantities", as differentiable candle tensors.
//!
//! Nearest-neighbour indices are found outside the autograd graph (a k-d tree per batch
//! element); the squared distances are then recomputed from the gathered points, so they are
//! differentiable in both clouds and no [B, N, V] tensor is kept for backward.

use candle_core::{DType, Device, Result, Tensor, D};

use rayon::prelude::*;

use crate::neighbours::PointCloud;

/// For each point of `from` [B, N, 3], the index of its nearest point in `to` [B, M, 3]:
/// [B, N] u32. Not differentiable (indices).
pub fn nearest_indices(from: &Tensor, to: &Tensor) -> Result<Tensor> {
    let (b, n, _) = from.dims3()?;
    let f: Vec<Vec<Vec<f32>>> = from.to_dtype(DType::F32)?.to_device(&Device::Cpu)?.to_vec3()?;
    let t: Vec<Vec<Vec<f32>>> = to.to_dtype(DType::F32)?.to_device(&Device::Cpu)?.to_vec3()?;
    // One tree per sample, the samples in parallel (in TTA 32 of them every step).
    let per_sample: Vec<Vec<u32>> = f
        .par_iter()
        .zip(t.par_iter())
        .map(|(fb, tb)| {
            let pts: Vec<[f32; 3]> = tb.iter().map(|p| [p[0], p[1], p[2]]).collect();
            let cloud = PointCloud::new(&pts);
            fb.iter().map(|p| cloud.nearest(&[p[0], p[1], p[2]]).0 as u32).collect()
        })
        .collect();
    let idx = per_sample.concat();
    Tensor::from_vec(idx, (b, n), from.device())
}

/// D(p) = ‖nearest(p) − p‖², [B, N], m², differentiable, for `from` [B, N, 3] against `to`
/// [B, M, 3], with `indices` [B, N] from [`nearest_indices`].
pub fn nearest_sq_distances(from: &Tensor, to: &Tensor, indices: &Tensor) -> Result<Tensor> {
    let gathered = gather_points(to, indices)?;
    (gathered - from)?.sqr()?.sum(D::Minus1)
}

/// `points` [B, M, C] gathered at `indices` [B, N] → [B, N, C].
pub fn gather_points(points: &Tensor, indices: &Tensor) -> Result<Tensor> {
    let (b, n) = indices.dims2()?;
    let c = points.dims()[2];
    let idx = indices.unsqueeze(2)?.broadcast_as((b, n, c))?.contiguous()?;
    points.contiguous()?.gather(&idx, 1)
}

/// Distance (cm) beyond which the contact map is taken as 0 (it is below 1e-43 there); the
/// clamp keeps exp() finite and the gradient defined.
pub const CONTACT_FAR_CM: f64 = 50.0;

/// The pseudo contact map Ω = 1 − 2·(σ(2·d_cm) − 0.5) = 2 / (1 + e^(2·d_cm)), d_cm = 100·√D,
/// from squared distances `sq` in m²: 1 at contact, ≈ 0.24 at 1 cm. ε = 1e-16 m² under the
/// square root keeps the gradient finite at D = 0 (and moves Ω there by 1e-6).
pub fn contact_map(sq: &Tensor) -> Result<Tensor> {
    let d_cm = ((sq + 1e-16)?.sqrt()? * 100.0)?.clamp(0.0, CONTACT_FAR_CM)?;
    // As 2·e / (1 + e) with e = exp(−2·d_cm) ≤ 1: e^(2·d) itself overflows f32 beyond 44 cm,
    // and its gradient then becomes NaN.
    let e = (d_cm * -2.0)?.exp()?;
    (&e * 2.0)? / (e + 1.0)?
}

/// Ω of one distance `d_cm` (centimetres), on the CPU: 2 / (1 + e^(2·d_cm)).
pub fn contact_value(d_cm: f64) -> f64 {
    2.0 / (1.0 + (2.0 * d_cm).exp())
}

/// The pseudo contact map on the CPU, no gradient: Ω of each point of `points` from its nearest
/// point of `to` (d clamped at [`CONTACT_FAR_CM`], as [`contact_map`] does), metres in; what
/// the grasp sets store and what colours a hand by its contact.
pub fn point_contact_map(points: &[[f32; 3]], to: &[[f32; 3]]) -> Vec<f32> {
    let cloud = PointCloud::new(to);
    points
        .iter()
        .map(|p| {
            let d_cm = 100.0 * (cloud.nearest(p).1 as f64).sqrt();
            contact_value(d_cm.min(CONTACT_FAR_CM)) as f32
        })
        .collect()
}

/// Interior test (docs/method.md): an object point p is inside the hand when (V_nn(p) − p) · n_nn(p) > 0,
/// with V_nn its nearest hand vertex and n that vertex's normal. `object` [B, N, 3], `hand`
/// [B, V, 3], `hand_normals` [B, V, 3], `indices` [B, N] → [B, N] u8 (1 inside).
pub fn interior_mask(object: &Tensor, hand: &Tensor, hand_normals: &Tensor, indices: &Tensor) -> Result<Tensor> {
    let v = gather_points(hand, indices)?;
    let n = gather_points(hand_normals, indices)?;
    ((v - object)? * n)?.sum(D::Minus1)?.gt(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn rand_cloud(b: usize, n: usize, seed: u64) -> Tensor {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let v: Vec<f64> = (0..b * n * 3).map(|_| rng.random::<f64>() * 0.1).collect();
        Tensor::from_vec(v, (b, n, 3), &Device::Cpu).unwrap()
    }

    #[test]
    fn nearest_distances_match_brute_force_and_finite_differences() {
        let (obj, hand) = (rand_cloud(2, 50, 1), rand_cloud(2, 30, 2));
        let idx = nearest_indices(&obj, &hand).unwrap();
        let d = nearest_sq_distances(&obj, &hand, &idx).unwrap();
        let o: Vec<Vec<Vec<f64>>> = obj.to_vec3().unwrap();
        let h: Vec<Vec<Vec<f64>>> = hand.to_vec3().unwrap();
        let dv: Vec<Vec<f64>> = d.to_vec2().unwrap();
        for b in 0..2 {
            for i in 0..50 {
                let best = h[b]
                    .iter()
                    .map(|q| (0..3).map(|k| (q[k] - o[b][i][k]).powi(2)).sum::<f64>())
                    .fold(f64::MAX, f64::min);
                assert!((dv[b][i] - best).abs() < 1e-12);
            }
        }
        // Gradient in the hand cloud with the indices held fixed: d(ΣD)/dh = Σ 2(h − p).
        let hv = Var::from_tensor(&hand).unwrap();
        let loss = nearest_sq_distances(&obj, hv.as_tensor(), &idx)
            .unwrap()
            .sum_all()
            .unwrap();
        let g: Vec<Vec<Vec<f64>>> = loss.backward().unwrap().get(hv.as_tensor()).unwrap().to_vec3().unwrap();
        let iv: Vec<Vec<u32>> = idx.to_vec2().unwrap();
        let mut want = vec![vec![vec![0.0; 3]; 30]; 2];
        for b in 0..2 {
            for i in 0..50 {
                let j = iv[b][i] as usize;
                for k in 0..3 {
                    want[b][j][k] += 2.0 * (h[b][j][k] - o[b][i][k]);
                }
            }
        }
        for b in 0..2 {
            for j in 0..30 {
                for k in 0..3 {
                    assert!((g[b][j][k] - want[b][j][k]).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn contact_map_gradient_stays_finite_far_away_in_f32() {
        // 30 cm to 1 m: beyond 44 cm e^(2·d_cm) overflows f32.
        let sq = Var::from_tensor(&Tensor::new(&[0.09f32, 0.2, 0.25, 1.0], &Device::Cpu).unwrap()).unwrap();
        let omega = contact_map(sq.as_tensor()).unwrap();
        let g = omega.sum_all().unwrap().backward().unwrap();
        let g: Vec<f32> = g.get(sq.as_tensor()).unwrap().to_vec1().unwrap();
        assert!(g.iter().all(|x| x.is_finite()), "{g:?}");
        let v: Vec<f32> = omega.to_vec1().unwrap();
        assert!((v[0] as f64 - contact_value(30.0)).abs() < 1e-30);
    }

    #[test]
    fn contact_map_is_the_formula_and_has_a_finite_gradient_at_contact() {
        let d_cm = [0.0f64, 0.3, 1.0, 2.5, 80.0];
        let sq: Vec<f64> = d_cm.iter().map(|d| (d / 100.0) * (d / 100.0)).collect();
        let sq = Var::from_slice(&sq, 5, &Device::Cpu).unwrap();
        let omega: Vec<f64> = contact_map(sq.as_tensor()).unwrap().to_vec1().unwrap();
        for (d, o) in d_cm.iter().zip(&omega) {
            let sigma = 1.0 / (1.0 + (-2.0 * d).exp());
            assert!((o - (1.0 - 2.0 * (sigma - 0.5))).abs() < 1e-5, "d = {d}: {o}");
        }
        let g: Vec<f64> = contact_map(sq.as_tensor())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
            .get(sq.as_tensor())
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(g.iter().all(|x| x.is_finite()), "{g:?}");
    }

    #[test]
    fn interior_test_finds_points_inside_a_sphere() {
        // A dense "hand" sampled on a sphere of radius 5 cm with outward normals.
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..80 {
                let (t, p) = (
                    std::f64::consts::PI * (i as f64 + 0.5) / 40.0,
                    2.0 * std::f64::consts::PI * j as f64 / 80.0,
                );
                pts.push([t.sin() * p.cos(), t.sin() * p.sin(), t.cos()]);
            }
        }
        let hand = Tensor::from_vec(
            pts.iter().flat_map(|p| p.map(|c| 0.05 * c)).collect::<Vec<f64>>(),
            (1, pts.len(), 3),
            &Device::Cpu,
        )
        .unwrap();
        let normals = Tensor::from_vec(
            pts.iter().flatten().copied().collect::<Vec<f64>>(),
            (1, pts.len(), 3),
            &Device::Cpu,
        )
        .unwrap();
        let obj = Tensor::new(
            &[[
                [0.0f64, 0.0, 0.0],
                [0.03, 0.01, 0.0],
                [0.0, 0.0, 0.045],
                [0.07, 0.0, 0.0],
                [0.0, -0.06, 0.01],
            ]],
            &Device::Cpu,
        )
        .unwrap();
        let idx = nearest_indices(&obj, &hand).unwrap();
        let inside: Vec<u8> = interior_mask(&obj, &hand, &normals, &idx)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(inside, vec![1, 1, 1, 0, 0]);
    }
}
