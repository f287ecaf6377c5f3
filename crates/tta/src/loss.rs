//! L_TTA = λ_O·L_refine + λ_H·L_H + λ_p·L_penetr (paper § 3.3, docs/method.md "Test-time adaptation"),
//! plus this project's λ_touch·L_touch, which holds each hand within touching distance.
//! Lengths in metres (the distances are m²), maps in [0, 1], each term averaged over the batch.

use candle_core::{DType, Result, Tensor, D};
use grasptta_geometry::contact::contact_map;
use grasptta_geometry::query::{MeshQuery, Winding};
use grasptta_grasp_cvae::losses::{
    hand_centric_per_sample, penetration_per_sample, touch_per_sample, HandCentric, HandObjectDistances, Penetration,
};
use grasptta_pointnet::ContactMap;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// The weights and forms of L_TTA. Every field is a command-line flag of `generate`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TtaWeights {
    /// λ_O, the weight of the consistency L_refine = Σ_p (Ω_hand − Ω̂^c)² / B (paper 5).
    pub lambda_refine: f64,
    /// λ_H, the weight of the hand-centric L_H (paper 1).
    pub lambda_h: f64,
    /// λ_p, the weight of L_penetr = Σ_{p inside} D(p) / B (paper 5).
    pub lambda_p: f64,
    /// L_H's form: the paper's (T = 1 cm, a sum) or the released script's (T = 2 cm to any
    /// hand vertex, 3000·mean).
    pub hand_centric: HandCentric,
    /// λ_touch, the weight of L_touch = Σ_b max(0, g_b − T_touch)² / B, where g_b is the gap
    /// between hand b and the object (the smallest object point–hand vertex distance). Not in
    /// the paper (0 there): L_penetr pushes a hand out and L_H stops pulling beyond its
    /// threshold, so without it a grasp that barely touched can end up not touching.
    #[serde(default)]
    pub lambda_touch: f64,
    /// T_touch, the gap L_touch allows, metres.
    #[serde(default)]
    pub touch_m: f64,
    /// λ_depth, the weight of L_depth = Σ_v d(v)² over the hand vertices inside the object's
    /// mesh (d: the distance to its surface, the depth metric's), summed per sample, averaged
    /// over the batch. Not in the paper (0 there): L_penetr counts object points inside the
    /// hand, and a fingertip can sink into the object between them; the depth metric counts
    /// hand vertices. Needs the mesh ([`DepthTargets`]).
    #[serde(default)]
    pub lambda_depth: f64,
}

impl TtaWeights {
    /// The paper's TTA weights: λ_O = 5, λ_H = 1, λ_p = 5, L_H as the paper defines it.
    pub fn paper() -> Self {
        TtaWeights {
            lambda_refine: 5.0,
            lambda_h: 1.0,
            lambda_p: 5.0,
            hand_centric: HandCentric::paper(),
            lambda_touch: 0.0,
            touch_m: 0.0,
            lambda_depth: 0.0,
        }
    }

    /// The released script's loss (`gen_diverse_grasp_ho3d.py`, `utils/loss.py::TTT_loss`):
    /// 2.5·L_H (reference form, 2 cm) + 1e-4·consistency + 7·120·L_penetr.
    pub fn released() -> Self {
        TtaWeights {
            lambda_refine: 1e-4,
            lambda_h: 2.5,
            lambda_p: 7.0 * 120.0,
            hand_centric: HandCentric::Reference { threshold_m: 0.02 },
            lambda_touch: 0.0,
            touch_m: 0.0,
            lambda_depth: 0.0,
        }
    }
}

/// The four terms and their weighted sum, each a scalar tensor (the mean over the batch), and
/// the weighted sum of each sample.
#[derive(Debug, Clone)]
pub struct TtaLoss {
    /// λ_O·L_refine + λ_H·L_H + λ_p·L_penetr + λ_touch·L_touch (differentiable in the hand).
    pub total: Tensor,
    /// L_refine, unweighted.
    pub refine: Tensor,
    /// L_H, unweighted, m².
    pub hand_centric: Tensor,
    /// L_penetr, unweighted, m².
    pub penetration: Tensor,
    /// L_touch, unweighted, m².
    pub touch: Tensor,
    /// L_depth, unweighted, m² (zero when λ_depth is 0: it is then not computed).
    pub depth: Tensor,
    /// Each sample's weighted sum, `[B]`, without gradient (`total` is their mean).
    pub per_sample: Tensor,
}

/// Where L_depth pushes each hand vertex: for the vertices inside the object, the closest
/// point of its surface. Found on the mesh, not on the sampled points: a thin wall (a pot's,
/// 1.2 mm) between samples 7 mm apart makes the nearest sample's tangent plane call points
/// outside the wall inside it (docs/tta.md).
#[derive(Debug, Clone)]
pub struct DepthTargets {
    /// The closest surface point of each hand vertex, [B, V, 3], metres (no gradient).
    closest: Tensor,
    /// 1 where the vertex is inside the object, else 0, [B, V].
    inside: Tensor,
}

/// Each row's hand vertices at the previous [`DepthTargets::carried`] call, in their surface's
/// frame (metres), with their winding numbers there: the next iterate's inside tests start
/// from them. Valid only while each row keeps its surface and shift (one TTA run of one object).
#[derive(Debug, Clone, Default)]
pub struct WindingCarry {
    rows: Vec<Vec<([f32; 3], Winding)>>,
}

impl DepthTargets {
    /// [`DepthTargets::carried`] with nothing carried in or out.
    pub fn new(
        surfaces: &[&MeshQuery],
        hand: &Tensor,
        faces: &[[u32; 3]],
        shifts: Option<&[[f32; 3]]>,
    ) -> Result<Self> {
        Self::carried(surfaces, hand, faces, shifts, &mut WindingCarry::default())
    }

    /// The targets of hand vertices `hand` [B, V, 3] (metres) against `surfaces`, the object's
    /// mesh in the same frame (one for every row, or one per row), with row b's object moved
    /// by `shifts[b]` (metres; none: not moved). `faces` are the hand's triangles: the
    /// winding-number inside test is carried along their edges, and first from each vertex's
    /// position at the previous call (`carry`, which this call updates). The answers are exact
    /// either way; the carry only makes them cheaper.
    pub fn carried(
        surfaces: &[&MeshQuery],
        hand: &Tensor,
        faces: &[[u32; 3]],
        shifts: Option<&[[f32; 3]]>,
        carry: &mut WindingCarry,
    ) -> Result<Self> {
        let (b, v, _) = hand.dims3()?;
        if surfaces.len() != 1 && surfaces.len() != b {
            candle_core::bail!("one surface, or one per hand: {b} hands, {} surfaces", surfaces.len());
        }
        if shifts.is_some_and(|s| s.len() != b) {
            candle_core::bail!(
                "one shift per hand: {b} hands, {} shifts",
                shifts.map_or(0, |s| s.len())
            );
        }
        let edges = grasptta_geometry::topology::edge_pairs(faces);
        let rows: Vec<Vec<Vec<f32>>> = hand.detach().to_dtype(DType::F32)?.to_vec3()?;
        // Per vertex its closest surface point and 1 inside; a vertex outside is its own
        // target with 0.
        if carry.rows.len() != b {
            carry.rows = vec![Vec::new(); b];
        }
        let found: Vec<_> = rows
            .par_iter()
            .zip(&carry.rows)
            .enumerate()
            .map(|(i, (row, previous))| {
                let s = shifts.map_or([0.0; 3], |s| s[i]);
                let local: Vec<[f32; 3]> = row.iter().map(|p| [0, 1, 2].map(|k| p[k] - s[k])).collect();
                let (closest, windings) =
                    surfaces[i % surfaces.len()].closest_points_inside_from(&local, &edges, previous);
                let targets: Vec<([f32; 3], f32)> = closest
                    .into_iter()
                    .zip(row)
                    .map(|(c, v)| match c {
                        Some(c) => ([0, 1, 2].map(|k| c[k] + s[k]), 1.0),
                        None => ([v[0], v[1], v[2]], 0.0),
                    })
                    .collect();
                let carried: Vec<([f32; 3], Winding)> = local.into_iter().zip(windings).collect();
                (targets, carried)
            })
            .collect();
        let (found, next): (Vec<_>, Vec<_>) = found.into_iter().unzip();
        carry.rows = next;
        let closest: Vec<f32> = found.iter().flatten().flat_map(|(c, _)| *c).collect();
        let inside: Vec<f32> = found.iter().flatten().map(|&(_, i)| i).collect();
        let dev = hand.device();
        Ok(DepthTargets {
            closest: Tensor::from_vec(closest, (b, v, 3), dev)?.to_dtype(hand.dtype())?,
            inside: Tensor::from_vec(inside, (b, v), dev)?.to_dtype(hand.dtype())?,
        })
    }

    /// L_depth of each sample, [B], m²: Σ_v inside(v)·|v − c(v)|² with c held fixed, so its
    /// gradient is 2(v − c(v)), that of the squared distance to the surface.
    fn per_sample(&self, hand: &Tensor) -> Result<Tensor> {
        ((hand - &self.closest)?.sqr()?.sum(D::Minus1)? * &self.inside)?.sum(1)
    }
}

/// L_TTA of hand vertices `hand` [B, V, 3] against `object` [B, N, 3] (metres, one frame), with
/// the hand's `faces`, its contact-prior vertex ids `prior`, and the target `target` (ContactNet's
/// map divided by its per-sample maximum, no gradient; see [`ContactMap::normalised`]). `depth`
/// holds L_depth's targets for these hands (needed when λ_depth > 0).
pub fn tta_loss(
    object: &Tensor,
    depth: Option<&DepthTargets>,
    hand: &Tensor,
    faces: &[[u32; 3]],
    prior: &[u32],
    target: &ContactMap,
    weights: &TtaWeights,
) -> Result<TtaLoss> {
    let b = hand.dims()[0] as f64;
    let d = HandObjectDistances::new(object, hand, faces, prior)?;
    // docs/method.md "Contact quantities": consistency Σ (Ω_hand − Ω_pred)² per sample.
    let refine = (contact_map(&d.sq)? - target.values())?.sqr()?.sum(1)?;
    let hand_centric = hand_centric_per_sample(&d, weights.hand_centric)?;
    let penetration = penetration_per_sample(&d, Penetration::Sum)?;
    let touch = touch_per_sample(&d.sq, weights.touch_m)?;
    let depth = match (weights.lambda_depth > 0.0, depth) {
        (false, _) => touch.zeros_like()?,
        (true, Some(targets)) => targets.per_sample(hand)?,
        (true, None) => candle_core::bail!("λ_depth > 0 needs the object's mesh (L_depth's targets)"),
    };
    let per_sample = (((&refine * weights.lambda_refine)? + (&hand_centric * weights.lambda_h)?)?
        + (&penetration * weights.lambda_p)?
        + (&touch * weights.lambda_touch)?
        + (&depth * weights.lambda_depth)?)?;
    let mean = |t: &Tensor| -> Result<Tensor> { t.sum_all()? / b };
    Ok(TtaLoss {
        total: mean(&per_sample)?,
        refine: mean(&refine)?,
        hand_centric: mean(&hand_centric)?,
        penetration: mean(&penetration)?,
        touch: mean(&touch)?,
        depth: mean(&depth)?,
        per_sample: per_sample.detach(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use grasptta_geometry::query::InsideTest;
    use grasptta_geometry::shapes::uv_sphere;
    use grasptta_geometry::Mesh;

    /// A closed spherical shell: outer radius `outer`, wall `wall` (the inner sphere faces in).
    fn shell(outer: f32, wall: f32) -> Mesh {
        let (o, i) = (
            uv_sphere([0.0; 3], outer, 48, 96),
            uv_sphere([0.0; 3], outer - wall, 48, 96),
        );
        let n = o.vertices.len() as u32;
        let mut triangles = o.triangles.clone();
        triangles.extend(i.triangles.iter().map(|t| [t[0] + n, t[2] + n, t[1] + n]));
        Mesh::new([o.vertices, i.vertices].concat(), triangles).unwrap()
    }

    #[test]
    fn targets_carried_from_the_previous_iterate_are_the_fresh_ones() {
        use rand::{Rng, SeedableRng};
        // A 1.2 mm shell with its bottom cut off (open: winding numbers with open edges), and a
        // 12 × 12 grid patch of "hand" straddling the wall near the cut, moved up to 0.8 mm at
        // random per iterate for six iterates, so that vertices cross the wall back and forth.
        let mut open = shell(0.05, 0.0012);
        open.triangles
            .retain(|t| t.iter().all(|&i| open.vertices[i as usize][2] > -0.03));
        let surface = MeshQuery::new(&open).unwrap();
        assert_eq!(surface.inside_test(), InsideTest::WindingNumber);
        let n = 12u32;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut points: Vec<[f32; 3]> = (0..n * n)
            .map(|k| {
                let (a, b) = ((k % n) as f32 / n as f32, (k / n) as f32 / n as f32);
                let (theta, phi) = (2.2 + 0.5 * a, 0.4 * b);
                let r = 0.0494 + rng.random_range(-0.001..0.001);
                [
                    r * theta.sin() * phi.cos(),
                    r * theta.sin() * phi.sin(),
                    r * theta.cos(),
                ]
            })
            .collect();
        let faces: Vec<[u32; 3]> = (0..n - 1)
            .flat_map(|y| {
                (0..n - 1).flat_map(move |x| {
                    let i = y * n + x;
                    [[i, i + 1, i + n], [i + 1, i + n + 1, i + n]]
                })
            })
            .collect();
        let mut carry = WindingCarry::default();
        let mut crossed = 0;
        let mut before: Option<Vec<Vec<f32>>> = None;
        for _ in 0..6 {
            let flat: Vec<f32> = points.iter().flatten().copied().collect();
            let hand = Tensor::from_vec(flat, (1, points.len(), 3), &Device::Cpu).unwrap();
            let carried = DepthTargets::carried(&[&surface], &hand, &faces, None, &mut carry).unwrap();
            let fresh = DepthTargets::new(&[&surface], &hand, &faces, None).unwrap();
            let inside: Vec<Vec<f32>> = carried.inside.to_vec2().unwrap();
            assert_eq!(inside, fresh.inside.to_vec2::<f32>().unwrap());
            assert_eq!(
                carried.closest.to_vec3::<f32>().unwrap(),
                fresh.closest.to_vec3::<f32>().unwrap()
            );
            assert_eq!(carry.rows[0].len(), points.len(), "every vertex carried on");
            if let Some(b) = &before {
                crossed += b[0].iter().zip(&inside[0]).filter(|(x, y)| x != y).count();
            }
            before = Some(inside);
            for p in &mut points {
                // Mostly along the radius, through the wall.
                let r = p.iter().map(|x| x * x).sum::<f32>().sqrt();
                let step = rng.random_range(-0.0008..0.0008);
                for x in p.iter_mut() {
                    *x += step * *x / r + rng.random_range(-0.0002..0.0002);
                }
            }
        }
        assert!(crossed > 10, "{crossed} vertices crossed the wall");
    }

    #[test]
    fn depth_targets_on_a_thin_wall_are_the_closed_form_with_either_inside_test() {
        // A pot-like wall, 1.2 mm thick: from the cavity out, points 8, 0.3 mm in the cavity,
        // 0.6 mm into the wall from the inside, 0.3 mm in from the outside, 1, 10 mm outside.
        let (outer, wall) = (0.05f32, 0.0012f32);
        let radii = [0.0412f32, 0.0485, 0.0494, 0.0497, 0.051, 0.06];
        let inner = outer - wall;
        let dirs: [[f32; 3]; 2] = [[0.6, 0.0, 0.8], [-0.48, 0.6, -0.64]];
        let hand: Vec<f32> = dirs
            .iter()
            .flat_map(|d| radii.iter().flat_map(move |&r| d.map(|x| x * r)))
            .collect();
        let hand = Tensor::from_vec(hand, (2, radii.len(), 3), &Device::Cpu).unwrap();
        // Hand "faces" joining the points along each ray: the winding number is carried.
        let faces: Vec<[u32; 3]> = (0..radii.len() as u32 - 2).map(|i| [i, i + 1, i + 2]).collect();
        // Shifted rows: the object of row 1 is moved by s, so its hand is too.
        let s = [0.01f32, -0.02, 0.005];
        let shifted = hand
            .narrow(0, 1, 1)
            .unwrap()
            .broadcast_add(&Tensor::new(&s, &Device::Cpu).unwrap())
            .unwrap();
        let hand = Tensor::cat(&[&hand.narrow(0, 0, 1).unwrap(), &shifted], 0).unwrap();
        let mesh = shell(outer, wall);
        for test in [InsideTest::PseudoNormal, InsideTest::WindingNumber] {
            let surface = MeshQuery::with_inside_test(&mesh, test).unwrap();
            let t = DepthTargets::new(&[&surface], &hand, &faces, Some(&[[0.0; 3], s])).unwrap();
            let inside: Vec<Vec<f32>> = t.inside.to_vec2().unwrap();
            let closest: Vec<Vec<Vec<f32>>> = t.closest.to_vec3().unwrap();
            for (b, d) in dirs.iter().enumerate() {
                let shift = if b == 0 { [0.0; 3] } else { s };
                for (v, &r) in radii.iter().enumerate() {
                    let in_wall = r > inner && r < outer;
                    assert_eq!(inside[b][v] == 1.0, in_wall, "{test:?}: radius {r}, row {b}");
                    // Inside, the nearest sphere's point on the ray: the facets lie within
                    // 0.03 mm of the sphere and their normals within π/48 of the ray, which
                    // moves the foot sideways by up to tan(π/48) ≈ 0.07 of the distance.
                    // Outside, the vertex itself.
                    let target = match in_wall {
                        false => r,
                        true if r - inner < outer - r => inner,
                        true => outer,
                    };
                    let tolerance = 3e-5 + 0.07 * (r - target).abs();
                    for k in 0..3 {
                        let want = d[k] * target + shift[k];
                        assert!(
                            (closest[b][v][k] - want).abs() < tolerance,
                            "{test:?}: {:?} vs {want}",
                            closest[b][v]
                        );
                    }
                }
            }
            // L_depth: the inside vertices' squared distances to those points; gradient 2(v − c).
            let var = Var::from_tensor(&hand.to_dtype(DType::F64).unwrap()).unwrap();
            let t = DepthTargets::new(&[&surface], var.as_tensor(), &faces, Some(&[[0.0; 3], s])).unwrap();
            let loss = t.per_sample(var.as_tensor()).unwrap().sum_all().unwrap();
            let g: Vec<Vec<Vec<f64>>> = loss
                .backward()
                .unwrap()
                .get(var.as_tensor())
                .unwrap()
                .to_vec3()
                .unwrap();
            let h: Vec<Vec<Vec<f64>>> = var.as_tensor().to_vec3().unwrap();
            let mut expected = 0.0f64;
            for b in 0..2 {
                for v in 0..radii.len() {
                    let m = inside[b][v] as f64;
                    for k in 0..3 {
                        let e = h[b][v][k] - closest[b][v][k] as f64;
                        expected += m * e * e;
                        assert!((g[b][v][k] - 2.0 * e * m).abs() < 1e-12, "{test:?}: gradient");
                    }
                }
            }
            let got = loss.to_scalar::<f64>().unwrap();
            assert!(
                expected > 0.0 && (got - expected).abs() < 1e-15,
                "{test:?}: {got} vs {expected}"
            );
        }
    }

    #[test]
    fn each_row_is_tested_against_its_own_surface() {
        // The same two vertices in both rows: 0.3 mm inside a 5 cm shell's 1.2 mm wall, and in
        // the cavity of a 5.5 cm shell; row 0 is given the first, row 1 the second.
        let row: Vec<f32> = [0.0497f32, 0.0495].iter().flat_map(|&r| [0.0, 0.0, r]).collect();
        let hand = Tensor::from_vec([row.clone(), row].concat(), (2, 2, 3), &Device::Cpu).unwrap();
        let faces = [[0u32, 1, 1]];
        let (small, large) = (
            MeshQuery::new(&shell(0.05, 0.0012)).unwrap(),
            MeshQuery::new(&shell(0.055, 0.0012)).unwrap(),
        );
        let t = DepthTargets::new(&[&small, &large], &hand, &faces, None).unwrap();
        assert_eq!(t.inside.to_vec2::<f32>().unwrap(), vec![vec![1.0, 1.0], vec![0.0, 0.0]]);
        assert!(DepthTargets::new(&[&small, &large, &small], &hand, &faces, None).is_err());
    }
}
