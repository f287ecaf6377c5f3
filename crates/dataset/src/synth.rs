//! The grasp synthesiser: planned grasps, the way ObMan's were (approach, close, refine, keep
//! the good ones), with gradient descent through the differentiable MANO layer.
//!
//! For one object: approach directions spread evenly over the sphere (a Fibonacci lattice
//! turned by the seed), each with a grasp type of the hand's taxonomy and a random roll about the
//! approach. The hand starts with its palm facing the object a little off the surface and its
//! fingers in the grasp type's full posture (`posture_start`), so that the refinement opens
//! them where they would pass through the object rather than having to close them; then all
//! candidates are refined together (one batch) by Adam on the energy
//!
//! E = w_c · Σ_f d_f² + w_p · Σ_v max(0, −s_v)² + w_o · (1 + cos ∠(t − o, i − o))² + w_θ · ‖c‖²
//!
//! in centimetres: d_f the distance to the object of the closest vertex of each pad the grasp
//! type must touch with — the contact-prior region of a digit split by the phalanx its vertices
//! follow; a power grasp (which also needs the palm) touches with every phalanx's pad, so that it
//! wraps, a precision grasp with the fingertips' —, s_v the signed distance of hand vertex v
//! along the normal of its nearest object point (negative inside), the opposition of the
//! thumb's and the index finger's fingertip pads' closest vertices t, i about the object's
//! centre o (zero when they face each other across it), and c the (whitened) PCA coefficients,
//! which keep the pose in the hand's pose space. Nearest points are found outside
//! the autograd graph. A candidate is kept when the metrics pass (`Acceptance`) and it is not
//! within `distinct_cm` (joint RMS) of one kept before.

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::optim::{AdamW, Optimizer, ParamsAdamW};
use grasptta_geometry::contact::gather_points;
use grasptta_geometry::neighbours::PointCloud;
use grasptta_geometry::{normals, sampling, Mesh};
use grasptta_mano::model::{NUM_JOINTS, REGION_NAMES};
use grasptta_mano::procedural::{poses, posture_to_hand_pose};
use grasptta_mano::{LayerOptions, ManoLayer, ManoModel, ManoParams, PoseSpace};
use grasptta_metrics::{GraspMetrics, ObjectContext};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

/// What a kept grasp must satisfy (the filter).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Acceptance {
    /// Fingers in contact, the thumb among them.
    pub min_fingers: usize,
    /// Penetration depth, cm.
    pub max_depth_cm: f64,
    /// Solid penetration volume, cm³.
    pub max_volume_cm3: f64,
    /// Simulation displacement, cm.
    pub max_displacement_cm: f64,
}

impl Default for Acceptance {
    fn default() -> Self {
        Acceptance {
            min_fingers: 3,
            max_depth_cm: 0.5,
            max_volume_cm3: 2.0,
            max_displacement_cm: 2.0,
        }
    }
}

impl Acceptance {
    /// Whether `m` passes.
    pub fn accepts(&self, m: &GraspMetrics) -> bool {
        let fingers = m.fingers.as_deref().unwrap_or(&[]);
        fingers.len() >= self.min_fingers
            && fingers.iter().any(|f| f == "thumb")
            && m.penetration_depth_cm < self.max_depth_cm
            && m.penetration_volume_cm3.solid < self.max_volume_cm3
            && m.simulation_displacement_cm < self.max_displacement_cm
    }
}

/// Settings of the synthesiser.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthConfig {
    /// Candidate grasps refined per object (one batch).
    pub candidates: usize,
    /// Adam iterations.
    pub iterations: usize,
    /// Object surface points the energy uses.
    pub energy_points: usize,
    /// Weight of the contact term.
    pub w_contact: f64,
    /// Weight of the penetration term.
    pub w_penetration: f64,
    /// Weight of the opposition term.
    pub w_opposition: f64,
    /// Weight of the pose prior.
    pub w_prior: f64,
    /// How far into its grasp type's posture each candidate's fingers start (0 flat, 1 the
    /// full posture).
    pub posture_start: f64,
    /// Two kept grasps of one object differ by at least this joint RMS distance, cm.
    pub distinct_cm: f64,
    /// The filter.
    pub acceptance: Acceptance,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            candidates: 16,
            iterations: 120,
            energy_points: 2048,
            w_contact: 1.0,
            w_penetration: 30.0,
            w_opposition: 2.0,
            w_prior: 0.05,
            posture_start: 1.0,
            distinct_cm: 1.5,
            acceptance: Acceptance::default(),
        }
    }
}

impl SynthConfig {
    /// Refuses settings outside their documented ranges (docs/reliability.md), naming the field:
    /// a batch of 10⁹ candidates or 10⁹ iterations would not finish, a negative weight inverts
    /// its term.
    pub fn check(&self) -> Result<(), String> {
        let a = &self.acceptance;
        let ranges: [(&str, f64, f64, f64); 13] = [
            ("candidates", self.candidates as f64, 1.0, 1024.0),
            ("iterations", self.iterations as f64, 0.0, 100_000.0),
            ("energy_points", self.energy_points as f64, 16.0, 100_000.0),
            ("w_contact", self.w_contact, 0.0, 1e6),
            ("w_penetration", self.w_penetration, 0.0, 1e6),
            ("w_opposition", self.w_opposition, 0.0, 1e6),
            ("w_prior", self.w_prior, 0.0, 1e6),
            ("posture_start", self.posture_start, 0.0, 1.0),
            ("distinct_cm", self.distinct_cm, 0.0, 100.0),
            ("acceptance.min_fingers", a.min_fingers as f64, 0.0, 5.0),
            ("acceptance.max_depth_cm", a.max_depth_cm, 0.0, 100.0),
            ("acceptance.max_volume_cm3", a.max_volume_cm3, 0.0, 1e4),
            ("acceptance.max_displacement_cm", a.max_displacement_cm, 0.0, 100.0),
        ];
        for (name, v, lo, hi) in ranges {
            if !(v >= lo && v <= hi) {
                return Err(format!("{name} must be in [{lo}, {hi}], got {v}"));
            }
        }
        Ok(())
    }
}

/// One kept grasp.
#[derive(Debug, Clone)]
pub struct SynthGrasp {
    /// Reference 61-D parameters (β 0:10, global_orient, 45 PCA with flat mean, transl).
    pub mano_params: [f32; 61],
    /// The hand, metres, the object's frame.
    pub hand: Mesh,
    /// Its metrics.
    pub metrics: GraspMetrics,
    /// The grasp type it started from.
    pub grasp_type: String,
}

impl SynthGrasp {
    /// The grasp as a record of a grasp set: the object (`object_id` in the set's manifest)
    /// seen as `points` (metres, its frame) of bounding-box diagonal `scale`, with the pseudo
    /// contact map of those points to the hand.
    pub fn into_record(self, object_id: u32, points: &[[f32; 3]], scale: f32) -> crate::shards::Grasp {
        crate::shards::Grasp {
            object_id,
            contact_map: grasptta_geometry::contact::point_contact_map(points, &self.hand.vertices),
            object_points: points.to_vec(),
            object_normals: Vec::new(),
            object_scale: scale,
            mano_params: self.mano_params,
            hand_vertices: self.hand.vertices,
            metrics: self.metrics,
        }
    }
}

/// What one object gave.
#[derive(Debug, Clone)]
pub struct SynthResult {
    /// Kept grasps.
    pub grasps: Vec<SynthGrasp>,
    /// Candidates refined.
    pub candidates: usize,
    /// Candidates that passed the filter (before removing near-duplicates).
    pub passed: usize,
}

/// Grasp types: (name, digits that must touch, palm contact).
const TYPES: [(&str, &[&str], bool); 6] = [
    ("medium_wrap", &["thumb", "index", "middle", "ring", "pinky"], true),
    ("large_diameter", &["thumb", "index", "middle", "ring", "pinky"], true),
    ("sphere", &["thumb", "index", "middle", "ring"], true),
    ("tripod", &["thumb", "index", "middle"], false),
    ("tip_pinch", &["thumb", "index", "middle"], false),
    ("disk", &["thumb", "index", "middle", "ring"], false),
];

/// Errors of the synthesiser.
pub type Error = Box<dyn std::error::Error + Send + Sync>;

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalise(a: [f64; 3]) -> [f64; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt().max(1e-12);
    a.map(|x| x / n)
}

/// A contact pad: the vertices of a contact-prior region that one joint moves most (a
/// phalanx's pad, or the palm's).
struct Pad {
    /// Its region, an index into [`REGION_NAMES`].
    region: usize,
    /// Whether it is the region's outermost pad (the fingertip's; the palm has one).
    distal: bool,
    vertices: Vec<u32>,
}

/// The pads of `model`'s contact-prior regions, split by the joint each vertex follows most.
fn pads(model: &ManoModel) -> Vec<Pad> {
    let depth = |j: usize| {
        let mut d = 0;
        let mut k = j;
        while model.parents[k] >= 0 {
            k = model.parents[k] as usize;
            d += 1;
        }
        d
    };
    let follows = |v: u32| {
        let w = &model.weights[v as usize * NUM_JOINTS..(v as usize + 1) * NUM_JOINTS];
        // On a tie (a vertex on a joint's crease) the parent, the lower index.
        (0..NUM_JOINTS)
            .rev()
            .max_by(|&a, &b| w[a].total_cmp(&w[b]))
            .expect("joints")
    };
    let mut pads = Vec::new();
    for (region, name) in REGION_NAMES.iter().enumerate() {
        let mut groups: BTreeMap<usize, Vec<u32>> = BTreeMap::new();
        for &v in &model.regions[*name] {
            groups.entry(follows(v)).or_default().push(v);
        }
        let outermost = groups.keys().copied().max_by_key(|&j| depth(j));
        for (joint, vertices) in groups {
            pads.push(Pad {
                region,
                distal: Some(joint) == outermost,
                vertices,
            });
        }
    }
    pads
}

/// Synthesises grasps of `object` (metres, closed or open) with `model`; `seed` fixes every
/// random choice.
pub fn synthesize(
    object: &Mesh,
    context: &ObjectContext,
    model: &ManoModel,
    config: &SynthConfig,
    seed: u64,
) -> Result<SynthResult, Error> {
    // A hand imported with another topology has no region sets (docs/hand.md): say so here
    // rather than fail on the first lookup.
    for name in ["thumb", "index", "middle", "ring", "pinky", "palm"] {
        if model.regions.get(name).is_none_or(|r| r.is_empty()) {
            return Err(format!(
                "the hand '{}' has no 'region.{name}' vertex set: synth places the contact-prior regions of MANO's topology; use a hand file that has them (the default hand, or `hand import` of the official MANO pickle)",
                model.name
            )
            .into());
        }
    }
    if model.fingers.is_empty() {
        return Err(format!(
            "the hand '{}' has no 'finger.*' vertex sets, which the metrics need",
            model.name
        )
        .into());
    }
    config.check()?;
    let dev = Device::Cpu;
    let b = config.candidates;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let layer = ManoLayer::new(model, LayerOptions::reference(), DType::F32, &dev)?;

    // The object: points and their face normals, as constant tensors.
    let sample = sampling::sample_surface(object, config.energy_points, seed);
    let face_normals = normals::face_normals(object);
    let pts = &sample.points;
    let nrm: Vec<[f32; 3]> = sample.triangles.iter().map(|&t| face_normals[t as usize]).collect();
    let cloud = PointCloud::new(pts);
    let n = pts.len();
    let flat = |v: &[[f32; 3]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    let points_t = Tensor::from_vec(flat(pts), (1, n, 3), &dev)?
        .broadcast_as((b, n, 3))?
        .contiguous()?;
    let normals_t = Tensor::from_vec(flat(&nrm), (1, n, 3), &dev)?
        .broadcast_as((b, n, 3))?
        .contiguous()?;
    let centre = {
        let (lo, hi) = object.bounds();
        [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]) as f64)
    };

    // The rest hand: palm centre and wrist, for placing.
    let rest = model.template_mesh();
    let palm = &model.regions["palm"];
    let palm_centre =
        [0, 1, 2].map(|k| palm.iter().map(|&i| rest.vertices[i as usize][k] as f64).sum::<f64>() / palm.len() as f64);
    let wrist = model.joints_of(&rest.vertices)[0].map(f64::from);

    // Candidates: approach d (palm normal −y to −d), roll, grasp type, a third of its posture.
    let types = poses::grasp_types();
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let turn: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let mut init_global = Vec::new();
    let mut init_transl = Vec::new();
    let mut init_pca = Vec::new();
    let mut kinds = Vec::new();
    for i in 0..b {
        let z = 1.0 - 2.0 * (i as f64 + 0.5) / b as f64;
        let r = (1.0 - z * z).sqrt();
        let phi = golden * i as f64 + turn;
        let d = [r * phi.cos(), r * phi.sin(), z];
        let helper = if d[2].abs() < 0.9 {
            [0.0, 0.0, 1.0]
        } else {
            [1.0, 0.0, 0.0]
        };
        let u0 = normalise(cross(helper, d));
        let roll: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let w0 = cross(d, u0);
        let u = [0, 1, 2].map(|k| u0[k] * roll.cos() + w0[k] * roll.sin());
        let w = cross(u, d);
        // Columns: hand x → u, y (dorsal) → d, z → u × d.
        let rot = [u[0], d[0], w[0], u[1], d[1], w[1], u[2], d[2], w[2]];
        init_global.extend(grasptta_mano::rodrigues::matrix_to_axis_angle(&rot).map(|x| x as f32));
        // The palm 1.5 cm off the object's extreme point along d.
        let extreme = pts
            .iter()
            .map(|p| (0..3).map(|k| (p[k] as f64 - centre[k]) * d[k]).sum::<f64>())
            .fold(f64::MIN, f64::max);
        let target = [0, 1, 2].map(|k| centre[k] + d[k] * (extreme + 0.015));
        let rp = [0, 1, 2].map(|r| {
            (0..3)
                .map(|c| rot[3 * r + c] * (palm_centre[c] - wrist[c]))
                .sum::<f64>()
        });
        init_transl.extend([0, 1, 2].map(|k| (target[k] - wrist[k] - rp[k]) as f32));
        let (name, _, _) = TYPES[(i + rng.random_range(0..TYPES.len())) % TYPES.len()];
        let posture = &types.iter().find(|(n, _)| *n == name).expect("a grasp type").1;
        let pose = posture_to_hand_pose(posture).map(|x| x * config.posture_start);
        init_pca.extend(model.pca_coefficients(&pose).iter().map(|&x| x as f32));
        kinds.push(name);
    }
    let global = Var::from_tensor(&Tensor::from_vec(init_global, (b, 3), &dev)?)?;
    let transl = Var::from_tensor(&Tensor::from_vec(init_transl, (b, 3), &dev)?)?;
    let pca = Var::from_tensor(&Tensor::from_vec(init_pca, (b, 45), &dev)?)?;
    let betas = Tensor::zeros((b, 10), DType::F32, &dev)?;
    let adam = |var: &Var, lr: f64| {
        AdamW::new(
            vec![var.clone()],
            ParamsAdamW {
                lr,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
    };
    let (mut opt_g, mut opt_t, mut opt_p) = (adam(&global, 0.02)?, adam(&transl, 0.002)?, adam(&pca, 0.05)?);

    // The pads each candidate must touch with: every pad of its digits (and the palm) for a
    // power grasp, which wraps the object; the outermost pad of each digit for a precision one.
    let pads = pads(model);
    let np = pads.len();
    let pad_of = |region: &str| {
        let r = REGION_NAMES.iter().position(|n| *n == region).expect("a region name");
        pads.iter()
            .position(|p| p.region == r && p.distal)
            .expect("every region has a pad")
    };
    let (thumb_pad, index_pad) = (pad_of("thumb"), pad_of("index"));
    let mut contact_mask = vec![0f32; b * np];
    for (c, k) in kinds.iter().enumerate() {
        let (_, digits, power) = TYPES.iter().find(|(n, _, _)| n == k).expect("a type");
        for (i, pad) in pads.iter().enumerate() {
            let name = REGION_NAMES[pad.region];
            let wanted = if name == "palm" {
                *power
            } else {
                digits.contains(&name) && (*power || pad.distal)
            };
            contact_mask[c * np + i] = f32::from(u8::from(wanted));
        }
    }
    let contact_mask = Tensor::from_vec(contact_mask, (b, np), &dev)?;
    let params = |g: &Tensor, t: &Tensor, p: &Tensor| {
        ManoParams::new(betas.clone(), g.clone(), p.clone(), t.clone(), PoseSpace::Pca(45))
    };

    let o = Tensor::new(&[centre.map(|x| x as f32)], &dev)?;
    for _ in 0..config.iterations {
        let out = layer.forward(&params(global.as_tensor(), transl.as_tensor(), pca.as_tensor())?)?;
        let v = &out.vertices; // [B, 778, 3]
        let verts: Vec<Vec<Vec<f32>>> = v.to_vec3()?;
        let nn: Vec<u32> = verts
            .iter()
            .flat_map(|hand| {
                hand.iter()
                    .map(|p| cloud.nearest(&[p[0], p[1], p[2]]).0 as u32)
                    .collect::<Vec<_>>()
            })
            .collect();
        let nv = verts[0].len();
        let idx = Tensor::from_vec(nn.clone(), (b, nv), &dev)?;
        let p_nn = gather_points(&points_t, &idx)?;
        let n_nn = gather_points(&normals_t, &idx)?;
        let diff = ((v - &p_nn)? * 100.0)?; // cm
        let signed = (&diff * &n_nn)?.sum(D::Minus1)?; // [B, V] cm
        let penetration = signed.neg()?.relu()?.sqr()?.sum(D::Minus1)?; // [B]
        let dist2 = diff.sqr()?.sum(D::Minus1)?; // [B, V] cm²

        // Per candidate and pad, the pad's vertex closest to the object (chosen here), as an
        // index into the flattened [B·V].
        let d2: Vec<Vec<f32>> = dist2.to_vec2()?;
        let closest: Vec<u32> = (0..b)
            .flat_map(|c| {
                let d2 = &d2[c];
                pads.iter().map(move |pad| {
                    let best = pad
                        .vertices
                        .iter()
                        .copied()
                        .min_by(|&x, &y| d2[x as usize].total_cmp(&d2[y as usize]))
                        .expect("a non-empty pad");
                    (c * nv) as u32 + best
                })
            })
            .collect();
        let picked = dist2
            .flatten_all()?
            .index_select(&Tensor::new(closest.as_slice(), &dev)?, 0)?
            .reshape((b, np))?;
        let contact_total = (picked * &contact_mask)?.sum_all()?;
        // Opposition of the thumb's and the index finger's outermost pads' closest vertices
        // about the object's centre.
        let thumb: Vec<u32> = (0..b).map(|c| closest[c * np + thumb_pad]).collect();
        let index: Vec<u32> = (0..b).map(|c| closest[c * np + index_pad]).collect();
        let flat_v = v.reshape((b * nv, 3))?;
        let towards = |ids: &[u32]| -> candle_core::Result<Tensor> {
            let x = flat_v.index_select(&Tensor::new(ids, &dev)?, 0)?.broadcast_sub(&o)?;
            let len = (x.sqr()?.sum_keepdim(1)? + 1e-12)?.sqrt()?;
            x.broadcast_div(&len)
        };
        let cos = (towards(&thumb)? * towards(&index)?)?.sum(1)?;
        let opposition = (cos + 1.0)?.sqr()?.sum_all()?;
        let prior = pca.as_tensor().sqr()?.sum_all()?;
        let energy = ((contact_total * config.w_contact)?
            + (penetration.sum_all()? * config.w_penetration)?
            + (opposition * config.w_opposition)?
            + (prior * config.w_prior)?)?;
        let grads = energy.backward()?;
        opt_g.step(&grads)?;
        opt_t.step(&grads)?;
        opt_p.step(&grads)?;
    }

    // Evaluate, filter, keep distinct ones.
    let out = layer.forward(&params(global.as_tensor(), transl.as_tensor(), pca.as_tensor())?)?;
    let meshes = out.to_meshes(layer.faces())?;
    let g: Vec<Vec<f32>> = global.as_tensor().to_vec2()?;
    let t: Vec<Vec<f32>> = transl.as_tensor().to_vec2()?;
    let p: Vec<Vec<f32>> = pca.as_tensor().to_vec2()?;
    let mut kept: Vec<SynthGrasp> = Vec::new();
    let mut kept_joints: Vec<Vec<[f32; 3]>> = Vec::new();
    let mut passed = 0;
    for (c, hand) in meshes.into_iter().enumerate() {
        let metrics = context.evaluate(&hand, Some(&model.fingers))?;
        if !config.acceptance.accepts(&metrics) {
            continue;
        }
        passed += 1;
        let joints = model.joints_of(&hand.vertices);
        let distinct = kept_joints.iter().all(|k| {
            let ms: f64 = k
                .iter()
                .zip(&joints)
                .map(|(a, b)| (0..3).map(|i| ((a[i] - b[i]) as f64 * 100.0).powi(2)).sum::<f64>())
                .sum::<f64>()
                / joints.len() as f64;
            ms.sqrt() >= config.distinct_cm
        });
        if !distinct {
            continue;
        }
        use grasptta_mano::reference_layout as l;
        let mut mano_params = [0f32; l::LEN];
        mano_params[l::GLOBAL_ORIENT].copy_from_slice(&g[c]);
        mano_params[l::HAND_POSE].copy_from_slice(&p[c]);
        mano_params[l::TRANSL].copy_from_slice(&t[c]);
        kept_joints.push(joints);
        kept.push(SynthGrasp {
            mano_params,
            hand,
            metrics,
            grasp_type: kinds[c].to_string(),
        });
    }
    Ok(SynthResult {
        grasps: kept,
        candidates: b,
        passed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every finger's region of the bundled hand splits into a fingertip pad and the pad of the
    /// phalanx before it (the palm stays one pad), and the one marked outermost is the one
    /// nearer the fingertip.
    #[test]
    fn each_fingers_region_splits_into_its_fingertip_pad_and_the_next() {
        let model = grasptta_mano::format::load_hand(None).unwrap();
        let pads = pads(&model);
        let v = &model.v_template;
        let to_tip = |pad: &Pad, tip: u32| {
            pad.vertices
                .iter()
                .map(|&i| {
                    (0..3)
                        .map(|k| (v[3 * i as usize + k] - v[3 * tip as usize + k]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                })
                .sum::<f64>()
                / pad.vertices.len() as f64
        };
        for (region, name) in REGION_NAMES.iter().enumerate() {
            let of_region: Vec<&Pad> = pads.iter().filter(|p| p.region == region).collect();
            let count = of_region.len();
            assert_eq!(count, if *name == "palm" { 1 } else { 2 }, "{name} has {count} pads");
            assert_eq!(of_region.iter().filter(|p| p.distal).count(), 1, "{name}");
            let total: usize = of_region.iter().map(|p| p.vertices.len()).sum();
            assert_eq!(
                total,
                model.regions[*name].len(),
                "{name}: pads do not partition the region"
            );
            if *name != "palm" {
                let tip = model.fingertips[region];
                let (outer, inner) = if of_region[0].distal { (0, 1) } else { (1, 0) };
                assert!(to_tip(of_region[outer], tip) < to_tip(of_region[inner], tip), "{name}");
            }
        }
    }
}
