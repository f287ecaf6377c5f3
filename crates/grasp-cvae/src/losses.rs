//! The losses of docs/method.md "Contact quantities" and "Training", one function per equation. All
//! lengths are metres (so squared distances are m²) and every loss is averaged over the batch.
//!
//! Per-point sums and means follow docs/method.md where it is explicit; where the paper leaves the
//! normalisation open the choice is written on the function (and in docs/training.md).

use candle_core::{DType, Result, Tensor, D};
use grasptta_geometry::contact::{contact_map, gather_points, interior_mask, nearest_indices, nearest_sq_distances};
use grasptta_geometry::normals::vertex_normals;
use grasptta_geometry::Mesh;

/// L_V = ‖V̂ − V‖²: the squared vertex error summed over the vertices of each hand, [B, V, 3]
/// each (m), averaged over the batch → scalar, m².
pub fn vertex_loss(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    let b = pred.dims()[0] as f64;
    (pred - gt)?.sqr()?.sum_all()? / b
}

/// L_θ and L_β: squared parameter error summed over the parameters of each sample, [B, K] each,
/// averaged over the batch.
pub fn param_loss(pred: &Tensor, gt: &Tensor) -> Result<Tensor> {
    let b = pred.dims()[0] as f64;
    (pred - gt)?.sqr()?.sum_all()? / b
}

/// L_KLD = KL(N(μ, σ²) ‖ N(0, I)) = −½ Σ (1 + logσ² − μ² − σ²), summed over the latent and
/// averaged over the batch; `mu`, `log_var` [B, latent]. (The paper writes it as the negative
/// KL it maximises; this is the quantity minimised.)
pub fn kld(mu: &Tensor, log_var: &Tensor) -> Result<Tensor> {
    let b = mu.dims()[0] as f64;
    let inner = ((log_var + 1.0)? - mu.sqr()? - log_var.exp()?)?;
    inner.sum_all()? * (-0.5 / b)
}

/// The distances between object points and one hand that the contact losses share, computed
/// once per batch. Nearest neighbours are found without gradient; the squared distances are
/// recomputed from the gathered points, so they are differentiable in the hand (and object).
#[derive(Debug, Clone)]
pub struct HandObjectDistances {
    /// D(p) = min_j ‖V_j − p‖² over every hand vertex, [B, N], m².
    pub sq: Tensor,
    /// D_prior(p): the same over the contact-prior vertices only, [B, N], m².
    pub prior_sq: Tensor,
    /// 1 where the object point is inside the hand (the interior test of docs/method.md "Contact quantities"), else 0; [B, N], no gradient.
    pub inside: Tensor,
}

impl HandObjectDistances {
    /// For object points `object` [B, N, 3] and hand vertices `hand` [B, V, 3] (metres, one
    /// frame), with the hand's `faces` (for the vertex normals of the interior test) and the
    /// contact-prior vertex ids `prior` (e.g. `ManoModel::contact_prior_vertices`).
    pub fn new(object: &Tensor, hand: &Tensor, faces: &[[u32; 3]], prior: &[u32]) -> Result<Self> {
        let idx = nearest_indices(object, hand)?;
        let sq = nearest_sq_distances(object, hand, &idx)?;
        let prior_ids = Tensor::from_vec(prior.to_vec(), prior.len(), hand.device())?;
        let prior_hand = hand.index_select(&prior_ids, 1)?;
        let prior_idx = nearest_indices(object, &prior_hand)?;
        let prior_sq = nearest_sq_distances(object, &prior_hand, &prior_idx)?;
        let normals = hand_normals(hand, faces)?;
        let inside = interior_mask(&object.detach(), &hand.detach(), &normals, &idx)?.to_dtype(hand.dtype())?;
        Ok(HandObjectDistances { sq, prior_sq, inside })
    }
}

/// Area-weighted unit vertex normals of each hand `hand` [B, V, 3] → [B, V, 3], no gradient.
pub fn hand_normals(hand: &Tensor, faces: &[[u32; 3]]) -> Result<Tensor> {
    let (b, v, _) = hand.dims3()?;
    let verts: Vec<Vec<Vec<f32>>> = hand.detach().to_dtype(DType::F32)?.to_vec3()?;
    let mut out = Vec::with_capacity(b * v * 3);
    for hv in verts {
        let mesh = Mesh {
            vertices: hv.iter().map(|p| [p[0], p[1], p[2]]).collect(),
            triangles: faces.to_vec(),
        };
        out.extend(vertex_normals(&mesh).into_iter().flatten());
    }
    Tensor::from_vec(out, (b, v, 3), hand.device())?.to_dtype(hand.dtype())
}

/// How L_penetr is normalised over the penetrating points of each sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Penetration {
    /// docs/method.md: Σ_{p inside} D(p) (the reference's TTA uses this times 120).
    Sum,
    /// The paper's formula: the mean of D over the points inside (0 when none are).
    Mean,
}

/// L_penetr over the object points inside the hand, averaged over the batch, m².
pub fn penetration_loss(d: &HandObjectDistances, form: Penetration) -> Result<Tensor> {
    let b = d.sq.dims()[0] as f64;
    penetration_per_sample(d, form)?.sum_all()? / b
}

/// L_penetr of each sample, `[B]`, m² ([`penetration_loss`] is their mean).
pub fn penetration_per_sample(d: &HandObjectDistances, form: Penetration) -> Result<Tensor> {
    let per_sample = (&d.sq * &d.inside)?.sum(1)?;
    match form {
        Penetration::Sum => Ok(per_sample),
        Penetration::Mean => per_sample / d.inside.sum(1)?.clamp(1.0, f64::INFINITY)?,
    }
}

/// Which object points L_H pulls the hand's contact-prior vertices towards.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", tag = "form")]
pub enum HandCentric {
    /// The paper: points with D_prior(p) ≤ T², L_H = Σ D_prior over them (T = 1 cm).
    Paper {
        /// T, metres.
        threshold_m: f64,
    },
    /// The reference's TTA: points within T (2 cm) of ANY hand vertex,
    /// L_H = 3000 · Σ D_prior / (B · count) over the whole batch.
    Reference {
        /// T, metres.
        threshold_m: f64,
    },
}

impl HandCentric {
    /// The paper's form with T = 1 cm.
    pub fn paper() -> Self {
        HandCentric::Paper { threshold_m: 0.01 }
    }
}

/// L_H, the hand-centric loss (docs/method.md "Contact quantities"), averaged over the batch, m².
pub fn hand_centric_loss(d: &HandObjectDistances, form: HandCentric) -> Result<Tensor> {
    let b = d.sq.dims()[0] as f64;
    hand_centric_per_sample(d, form)?.sum_all()? / b
}

/// Each sample's share of L_H, `[B]`, m² ([`hand_centric_loss`] is their mean). In the
/// reference form the count that normalises it is the whole batch's, as in the released script.
pub fn hand_centric_per_sample(d: &HandObjectDistances, form: HandCentric) -> Result<Tensor> {
    match form {
        HandCentric::Paper { threshold_m } => {
            let mask = d.prior_sq.le(threshold_m * threshold_m)?.to_dtype(d.prior_sq.dtype())?;
            (&d.prior_sq * mask)?.sum(1)
        }
        HandCentric::Reference { threshold_m } => {
            let mask = d.sq.lt(threshold_m * threshold_m)?.to_dtype(d.prior_sq.dtype())?;
            let count = mask.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
            (&d.prior_sq * mask)?.sum(1)? * (3000.0 / count.max(1.0))
        }
    }
}

/// L_H(gt), the paper's Table 2 variant: the object points that the ground-truth hand's prior
/// vertices touch (D_prior,gt(p) ≤ T²) pull the predicted prior vertices:
/// Σ D_prior,pred over them, averaged over the batch. `pred_prior_sq`, `gt_prior_sq` [B, N], m².
pub fn hand_centric_gt_loss(pred_prior_sq: &Tensor, gt_prior_sq: &Tensor, threshold_m: f64) -> Result<Tensor> {
    let b = pred_prior_sq.dims()[0] as f64;
    let mask = gt_prior_sq
        .le(threshold_m * threshold_m)?
        .to_dtype(pred_prior_sq.dtype())?;
    (pred_prior_sq * mask)?.sum_all()? / b
}

/// L_O = ‖Ω̂ − Ω‖² with Ω̂ the pseudo contact map of the predicted hand (from `pred_sq` [B, N],
/// m²) and Ω the ground truth's [B, N]: the mean over the points (the paper's norm leaves the
/// normalisation open; the mean keeps λ_O = 100 in scale with the other terms), averaged over
/// the batch.
pub fn object_centric_loss(pred_sq: &Tensor, gt_map: &Tensor) -> Result<Tensor> {
    (contact_map(pred_sq)? - gt_map)?.sqr()?.mean_all()
}

/// L_O(dist), the paper's Table 2 variant: the same on the distances themselves,
/// mean over points and batch of (100·√D̂ − 100·√D)², cm².
pub fn object_distance_loss(pred_sq: &Tensor, gt_sq: &Tensor) -> Result<Tensor> {
    let cm = |sq: &Tensor| -> Result<Tensor> { (sq + 1e-16)?.sqrt()? * 100.0 };
    (cm(pred_sq)? - cm(gt_sq)?)?.sqr()?.mean_all()
}

/// L_depth of each sample: Σ over hand vertices v inside the object of |v − p|², p the nearest
/// object point of v, from `object` [B, N, 3], its outward unit `normals` [B, N, 3] and `hand`
/// [B, V, 3] (metres) → `[B]`, m². v is inside when (v − p)·n_p < 0: L_penetr's interior test
/// with hand and object exchanged. The mask has no gradient; the distance has, in the hand.
pub fn depth_per_sample(object: &Tensor, normals: &Tensor, hand: &Tensor) -> Result<Tensor> {
    let object = object.detach();
    let idx = nearest_indices(hand, &object)?;
    let sq = nearest_sq_distances(hand, &object, &idx)?;
    let offset = (hand.detach() - gather_points(&object, &idx)?)?;
    let inside = (offset * gather_points(normals, &idx)?)?
        .sum(D::Minus1)?
        .lt(0.0)?
        .to_dtype(sq.dtype())?;
    (sq * inside)?.sum(1)
}

/// Beyond this excess gap L_touch grows linearly, not quadratically, metres. A bounded pull:
/// a hand thrown far away (online TTA carries a drifted decoder from object to object) would
/// otherwise get a pull that grows with the distance, and the SGD steps diverge.
pub const TOUCH_QUADRATIC_M: f64 = 0.01;

/// L_touch of each sample from `sq` [B, N] (m², object points to their nearest hand vertex) →
/// `[B]`, m²: with e = max(0, g_b − `allowed_m`), g_b = √(min_p D_b(p)), it is e² up to
/// e = δ = [`TOUCH_QUADRATIC_M`] and δ·(2e − δ) beyond (the Huber form: value and slope
/// continuous). Zero for a hand that touches or penetrates, a pull along the closest pair for
/// one that is away.
pub fn touch_per_sample(sq: &Tensor, allowed_m: f64) -> Result<Tensor> {
    // The tiny offset keeps √'s gradient finite where a hand vertex lies on an object point.
    let gap = (sq.min(1)? + 1e-12)?.sqrt()?;
    let excess = (gap - allowed_m)?.relu()?;
    let near = excess.clamp(0.0, TOUCH_QUADRATIC_M)?;
    let far = (excess - &near)?;
    // e² = n² + 2n·f + f² for e = n + f; Huber keeps n² + 2δ·f (n = δ wherever f > 0).
    near.sqr()? + (far * (2.0 * TOUCH_QUADRATIC_M))?
}

/// The coverage term of each ground truth from `centroids` [M, B, 3] (the hand centroids of M
/// prior grasps of each item's object, metres) and `gt` [B, 3] (the ground truth's) → `[B]`,
/// m²: min_m |c_mb − g_b|². Only the nearest sample gets a gradient, so the ground truths of an
/// object, each pulling its own nearest sample, spread the prior's samples over their
/// placements; a prior that sends every latent to one place pays the data's spread.
pub fn cover_per_sample(centroids: &Tensor, gt: &Tensor) -> Result<Tensor> {
    centroids.broadcast_sub(&gt.unsqueeze(0)?)?.sqr()?.sum(2)?.min(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use grasptta_geometry::shapes::uv_sphere;
    use rand::{Rng, SeedableRng};

    fn random(shape: (usize, usize, usize), scale: f64, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..shape.0 * shape.1 * shape.2)
            .map(|_| rng.random_range(-scale..scale))
            .collect()
    }

    fn t3(v: &[f64], shape: (usize, usize, usize)) -> Tensor {
        Tensor::from_vec(v.to_vec(), shape, &Device::Cpu).unwrap()
    }

    fn scalar(t: &Tensor) -> f64 {
        t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
    }

    /// Checks d loss / d x against central differences at `x` for every coordinate.
    fn check_gradient(x: &[f64], shape: (usize, usize, usize), loss: impl Fn(&Tensor) -> Tensor) {
        let var = Var::from_tensor(&t3(x, shape)).unwrap();
        let grads = loss(var.as_tensor()).backward().unwrap();
        let g: Vec<f64> = grads
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        for i in 0..x.len() {
            let h = 1e-4 * x[i].abs() + 1e-9;
            let (mut up, mut down) = (x.to_vec(), x.to_vec());
            up[i] += h;
            down[i] -= h;
            let fd = (scalar(&loss(&t3(&up, shape))) - scalar(&loss(&t3(&down, shape)))) / (2.0 * h);
            assert!(
                (fd - g[i]).abs() <= 1e-5 * (1.0 + fd.abs()),
                "coordinate {i}: analytic {} vs finite difference {fd}",
                g[i]
            );
        }
    }

    #[test]
    fn vertex_and_parameter_losses_are_batch_means_of_squared_sums() {
        let (a, b) = (random((2, 5, 3), 0.1, 1), random((2, 5, 3), 0.1, 2));
        let direct: f64 = a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>() / 2.0;
        let got = scalar(&vertex_loss(&t3(&a, (2, 5, 3)), &t3(&b, (2, 5, 3))).unwrap());
        assert!((got - direct).abs() < 1e-12);
        let p = |v: &[f64]| Tensor::from_vec(v.to_vec(), (2, 15), &Device::Cpu).unwrap();
        assert!((scalar(&param_loss(&p(&a), &p(&b)).unwrap()) - direct).abs() < 1e-12);
        check_gradient(&a, (2, 5, 3), |x| vertex_loss(x, &t3(&b, (2, 5, 3))).unwrap());
    }

    #[test]
    fn kld_is_the_closed_form_gaussian_divergence() {
        let (mu, lv) = (random((1, 2, 4), 1.0, 3), random((1, 2, 4), 1.0, 4));
        // KL(N(μ, σ²) ‖ N(0, 1)) = ½(σ² + μ² − 1 − ln σ²) per dimension.
        let direct: f64 = mu
            .iter()
            .zip(&lv)
            .map(|(m, l)| 0.5 * (l.exp() + m * m - 1.0 - l))
            .sum::<f64>()
            / 2.0;
        let t = |v: &[f64]| Tensor::from_vec(v.to_vec(), (2, 4), &Device::Cpu).unwrap();
        assert!((scalar(&kld(&t(&mu), &t(&lv)).unwrap()) - direct).abs() < 1e-12);
        check_gradient(&mu, (1, 2, 4), |x| kld(&x.reshape((2, 4)).unwrap(), &t(&lv)).unwrap());
        check_gradient(&lv, (1, 2, 4), |x| kld(&t(&mu), &x.reshape((2, 4)).unwrap()).unwrap());
    }

    /// A 3 cm "hand" (a sphere mesh) and object points around its surface, some inside.
    fn sphere_case() -> (Vec<f64>, Vec<f64>, Vec<[u32; 3]>) {
        let s = uv_sphere([0.0; 3], 0.03, 8, 12);
        let hand: Vec<f64> = s.vertices.iter().flatten().map(|&x| x as f64).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut obj = Vec::new();
        for _ in 0..40 {
            let d: [f64; 3] = [0; 3].map(|_| rng.random_range(-1.0..1.0));
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let r = rng.random_range(0.015..0.05);
            obj.extend(d.map(|x| x / n * r));
        }
        (obj, hand, s.triangles)
    }

    #[test]
    fn penetration_counts_the_points_inside_the_hand() {
        let (obj, hand, faces) = sphere_case();
        let (n, v) = (obj.len() / 3, hand.len() / 3);
        let prior: Vec<u32> = (0..v as u32).step_by(3).collect();
        let d = HandObjectDistances::new(&t3(&obj, (1, n, 3)), &t3(&hand, (1, v, 3)), &faces, &prior).unwrap();
        // Direct: inside ⇔ radius below the mesh's (≈ 3 cm; points well away from it were not drawn
        // near 3 cm often, so compare only the clear cases), D = brute-force nearest vertex.
        let inside: Vec<f64> = d.inside.flatten_all().unwrap().to_vec1().unwrap();
        let mut sum = 0.0;
        let mut count = 0.0;
        for i in 0..n {
            let p = &obj[3 * i..3 * i + 3];
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            let dmin = (0..v)
                .map(|j| (0..3).map(|k| (hand[3 * j + k] - p[k]).powi(2)).sum::<f64>())
                .fold(f64::INFINITY, f64::min);
            if r < 0.026 {
                assert_eq!(inside[i], 1.0, "point at r = {r} is inside");
            }
            if r > 0.032 {
                assert_eq!(inside[i], 0.0, "point at r = {r} is outside");
            }
            if inside[i] == 1.0 {
                sum += dmin;
                count += 1.0;
            }
        }
        assert!(count >= 5.0);
        let got = scalar(&penetration_loss(&d, Penetration::Sum).unwrap());
        assert!((got - sum).abs() < 1e-12, "{got} vs {sum}");
        let got = scalar(&penetration_loss(&d, Penetration::Mean).unwrap());
        assert!((got - sum / count).abs() < 1e-12);
        let inside_mask = d.inside.clone();
        check_gradient(&hand, (1, v, 3), |h| {
            let idx = nearest_indices(&t3(&obj, (1, n, 3)), h).unwrap();
            let sq = nearest_sq_distances(&t3(&obj, (1, n, 3)), h, &idx).unwrap();
            let dd = HandObjectDistances {
                sq: sq.clone(),
                prior_sq: sq,
                inside: inside_mask.clone(),
            };
            penetration_loss(&dd, Penetration::Sum).unwrap()
        });
    }

    #[test]
    fn hand_centric_losses_pull_the_prior_vertices_to_the_possible_contacts() {
        let (obj, hand, faces) = sphere_case();
        let (n, v) = (obj.len() / 3, hand.len() / 3);
        let prior: Vec<u32> = (0..v as u32).filter(|i| i % 4 == 0).collect();
        let objt = t3(&obj, (1, n, 3));
        let nearest = |ids: &[u32], h: &[f64], p: &[f64]| {
            ids.iter()
                .map(|&j| (0..3).map(|k| (h[3 * j as usize + k] - p[k]).powi(2)).sum::<f64>())
                .fold(f64::INFINITY, f64::min)
        };
        let all: Vec<u32> = (0..v as u32).collect();
        let d = HandObjectDistances::new(&objt, &t3(&hand, (1, v, 3)), &faces, &prior).unwrap();
        let (t_paper, t_ref) = (0.01, 0.02);
        let (mut paper, mut reference, mut count) = (0.0, 0.0, 0.0);
        for i in 0..n {
            let p = &obj[3 * i..3 * i + 3];
            let dp = nearest(&prior, &hand, p);
            if dp <= t_paper * t_paper {
                paper += dp;
            }
            if nearest(&all, &hand, p) < t_ref * t_ref {
                reference += dp;
                count += 1.0;
            }
        }
        let got = scalar(&hand_centric_loss(&d, HandCentric::Paper { threshold_m: t_paper }).unwrap());
        assert!(paper > 0.0 && (got - paper).abs() < 1e-12, "{got} vs {paper}");
        let got = scalar(&hand_centric_loss(&d, HandCentric::Reference { threshold_m: t_ref }).unwrap());
        let want = 3000.0 * reference / count;
        assert!((got - want).abs() < 1e-9 * want, "{got} vs {want}");
        // L_H(gt) with the ground truth moved 5 mm: the mask comes from the ground truth.
        let gt: Vec<f64> = hand
            .iter()
            .enumerate()
            .map(|(i, x)| if i % 3 == 0 { x + 0.005 } else { *x })
            .collect();
        let dg = HandObjectDistances::new(&objt, &t3(&gt, (1, v, 3)), &faces, &prior).unwrap();
        let want: f64 = (0..n)
            .filter(|&i| nearest(&prior, &gt, &obj[3 * i..3 * i + 3]) <= t_paper * t_paper)
            .map(|i| nearest(&prior, &hand, &obj[3 * i..3 * i + 3]))
            .sum();
        let got = scalar(&hand_centric_gt_loss(&d.prior_sq, &dg.prior_sq, t_paper).unwrap());
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        let ids = Tensor::from_vec(prior.clone(), prior.len(), &Device::Cpu).unwrap();
        check_gradient(&hand, (1, v, 3), |h| {
            let ph = h.index_select(&ids, 1).unwrap();
            let idx = nearest_indices(&objt, &ph).unwrap();
            let sq = nearest_sq_distances(&objt, &ph, &idx).unwrap();
            let dd = HandObjectDistances {
                sq: d.sq.clone(),
                prior_sq: sq,
                inside: d.inside.clone(),
            };
            hand_centric_loss(&dd, HandCentric::Paper { threshold_m: t_paper }).unwrap()
        });
    }

    #[test]
    fn object_centric_losses_compare_maps_and_distances() {
        let (pred, gt) = (random((1, 2, 6), 1e-4, 6), random((1, 2, 6), 1e-4, 7));
        let (pred, gt): (Vec<f64>, Vec<f64>) = (
            pred.iter().map(|x| x.abs()).collect(),
            gt.iter().map(|x| x.abs()).collect(),
        );
        let omega = |sq: f64| 2.0 / (1.0 + (200.0 * (sq + 1e-16).sqrt()).exp());
        let want: f64 = pred
            .iter()
            .zip(&gt)
            .map(|(p, g)| (omega(*p) - omega(*g)).powi(2))
            .sum::<f64>()
            / 12.0;
        let t = |v: &[f64]| Tensor::from_vec(v.to_vec(), (2, 6), &Device::Cpu).unwrap();
        let gt_map = t(&gt.iter().map(|g| omega(*g)).collect::<Vec<_>>());
        let got = scalar(&object_centric_loss(&t(&pred), &gt_map).unwrap());
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        let cm = |sq: f64| 100.0 * (sq + 1e-16).sqrt();
        let want: f64 = pred
            .iter()
            .zip(&gt)
            .map(|(p, g)| (cm(*p) - cm(*g)).powi(2))
            .sum::<f64>()
            / 12.0;
        assert!((scalar(&object_distance_loss(&t(&pred), &t(&gt)).unwrap()) - want).abs() < 1e-10);
        check_gradient(&pred, (1, 2, 6), |x| {
            object_centric_loss(&x.reshape((2, 6)).unwrap(), &gt_map).unwrap()
        });
        check_gradient(&pred, (1, 2, 6), |x| {
            object_distance_loss(&x.reshape((2, 6)).unwrap(), &t(&gt)).unwrap()
        });
    }

    /// L_depth against the closed form on a plane of object points z = 0 with normals +z:
    /// only vertices below it count, each with its squared distance to its nearest point, and
    /// the gradient is 2(v − p) there, 0 elsewhere.
    #[test]
    fn depth_matches_its_closed_form() {
        let dev = Device::Cpu;
        let grid = [[0.0f64, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.1, 0.1, 0.0]];
        let object = Tensor::new(&[grid], &dev).unwrap();
        let normals = Tensor::new(&[[[0.0f64, 0.0, 1.0]; 4]], &dev).unwrap();
        let verts = [
            [0.0f64, 0.0, -0.01],
            [0.1, 0.0, 0.02],
            [0.02, 0.01, -0.003],
            [0.09, 0.1, 0.001],
        ];
        let hand = Var::from_tensor(&Tensor::new(&[verts], &dev).unwrap()).unwrap();
        let depth = depth_per_sample(&object, &normals, hand.as_tensor()).unwrap();
        let value: Vec<f64> = depth.to_vec1().unwrap();
        let grads: Vec<Vec<f64>> = depth
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
            .get(hand.as_tensor())
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_vec2()
            .unwrap();
        let mut expected = 0.0;
        for (v, g) in verts.iter().zip(&grads) {
            let p = grid
                .iter()
                .min_by(|a, b| {
                    let d = |q: &&[f64; 3]| (0..3).map(|k| (v[k] - q[k]).powi(2)).sum::<f64>();
                    d(a).total_cmp(&d(b))
                })
                .unwrap();
            let below = v[2] < 0.0;
            if below {
                expected += (0..3).map(|k| (v[k] - p[k]).powi(2)).sum::<f64>();
            }
            for k in 0..3 {
                let want = if below { 2.0 * (v[k] - p[k]) } else { 0.0 };
                assert!((g[k] - want).abs() < 1e-12, "{v:?}: {g:?}");
            }
        }
        assert!(
            (value[0] - expected).abs() < 1e-12 && expected > 0.0,
            "{value:?} vs {expected}"
        );
    }

    /// L_touch and its gradient against the closed form: only each row's smallest distance
    /// counts, and d/ds (√s − T)² = (√s − T)/√s there.
    #[test]
    fn touch_matches_its_closed_form() {
        let allowed = 0.002;
        // Smallest gaps: 3 mm (pulled), 1 mm (within T), 0 (touching), 4 cm (the linear part).
        let rows = [
            [4e-4f64, 9e-6, 1e-3],
            [1e-6, 2e-5, 5e-4],
            [0.0, 1e-4, 3e-4],
            [2.5e-3, 1.6e-3, 1e-2],
        ];
        let sq = Var::from_tensor(&Tensor::new(&rows, &Device::Cpu).unwrap()).unwrap();
        let touch = touch_per_sample(sq.as_tensor(), allowed).unwrap();
        let values: Vec<f64> = touch.to_vec1().unwrap();
        let grads: Vec<Vec<f64>> = touch
            .sum_all()
            .unwrap()
            .backward()
            .unwrap()
            .get(sq.as_tensor())
            .unwrap()
            .to_vec2()
            .unwrap();
        for (b, row) in rows.iter().enumerate() {
            let (arg, s) = row
                .iter()
                .copied()
                .enumerate()
                .min_by(|x, y| x.1.total_cmp(&y.1))
                .unwrap();
            let gap = (s + 1e-12).sqrt();
            let (e, delta) = ((gap - allowed).max(0.0), TOUCH_QUADRATIC_M);
            let expected = if e <= delta { e * e } else { delta * (2.0 * e - delta) };
            assert!(
                (values[b] - expected).abs() < 1e-15,
                "row {b}: {} vs {expected}",
                values[b]
            );
            // d/ds: dL/de · de/dg · dg/ds, dg/ds = 1/(2g); dL/de = 2e or 2δ.
            let slope = 2.0 * e.min(delta) / (2.0 * gap);
            for (p, &g) in grads[b].iter().enumerate() {
                let expected = if p == arg && gap > allowed { slope } else { 0.0 };
                assert!((g - expected).abs() < 1e-9, "row {b}, point {p}: {g} vs {expected}");
            }
        }
        assert!(values[0] > 0.0 && values[1] == 0.0 && values[2] == 0.0 && values[3] > 0.0);
    }

    #[test]
    fn cover_takes_the_nearest_sample_and_only_it_learns() {
        let dev = Device::Cpu;
        // Two items, three samples each; item 0's nearest is sample 2, item 1's sample 0.
        let c = [
            [[0.1, 0.0, 0.0], [0.0, 0.3, 0.0]],
            [[0.0, 0.2, 0.0], [0.0, 0.0, 0.5]],
            [[0.02, 0.01, 0.0], [0.4, 0.0, 0.0]],
        ];
        let flat: Vec<f64> = c.iter().flatten().flatten().copied().collect();
        let g = [[0.0, 0.0, 0.0], [0.0, 0.25, 0.0]];
        let var = Var::from_vec(flat, (3, 2, 3), &dev).unwrap();
        let gt = Tensor::new(&g, &dev).unwrap();
        let got: Vec<f64> = cover_per_sample(var.as_tensor(), &gt).unwrap().to_vec1().unwrap();
        let sq = |a: [f64; 3], b: [f64; 3]| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>();
        for b in 0..2 {
            let want = (0..3).map(|m| sq(c[m][b], g[b])).fold(f64::INFINITY, f64::min);
            assert!((got[b] - want).abs() < 1e-15, "item {b}: {} against {want}", got[b]);
        }
        let grads = cover_per_sample(var.as_tensor(), &gt)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let grad: Vec<f64> = grads.get(&var).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        for (m, sample) in c.iter().enumerate() {
            for (b, (centroid, truth)) in sample.iter().zip(&g).enumerate() {
                let nearest = (m, b) == (2, 0) || (m, b) == (0, 1);
                for k in 0..3 {
                    let i = (m * 2 + b) * 3 + k;
                    let want = if nearest { 2.0 * (centroid[k] - truth[k]) } else { 0.0 };
                    assert!(
                        (grad[i] - want).abs() < 1e-12,
                        "sample {m}, item {b}, axis {k}: {}",
                        grad[i]
                    );
                }
            }
        }
    }
}
