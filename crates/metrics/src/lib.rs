//! Grasp metrics (SPEC "Metrics", paper § 4.3): how deep and how much the hand penetrates the
//! object, and how the two touch. Hands are plain meshes here, so analytic shapes can stand in
//! for a hand in tests; finger counts need the hand model's finger vertex sets and are `None`
//! without them.
//!
//! [`ObjectContext`] holds what depends on the object only (its query structure, voxels,
//! surface sample and convex decomposition) so that it is built once per object and reused
//! across its grasps. [`diversity`] and [`summary`] work on sets of grasps, [`report`] writes
//! them as CSV, Markdown and the paper's figure.

#![warn(missing_docs)]

pub mod diversity;
pub mod report;
pub mod simulation;
pub mod summary;

use std::collections::BTreeMap;

use grasptta_geometry::neighbours::PointCloud;
use grasptta_geometry::query::MeshQuery;
use grasptta_geometry::{sampling, voxels, GeometryError, Mesh};

/// Parameters of the metrics, with the reference's values as defaults. As JSON, missing fields
/// keep their defaults and unknown ones are refused.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// Voxel pitch of the penetration volume, metres (0.5 cm).
    pub voxel_pitch_m: f32,
    /// A point is in contact when its nearest neighbour in the other cloud is closer, metres (0.5 cm).
    pub contact_threshold_m: f32,
    /// A finger is in contact when one of its vertices is this close to the object, metres (4 mm).
    pub finger_threshold_m: f32,
    /// Object surface points for the contact statistics.
    pub object_points: usize,
    /// Seed of the object surface sample.
    pub seed: u64,
    /// The physics of the simulation displacement.
    pub simulation: simulation::SimulationConfig,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            voxel_pitch_m: 0.005,
            contact_threshold_m: 0.005,
            finger_threshold_m: 0.004,
            object_points: 3000,
            seed: 0,
            simulation: simulation::SimulationConfig::default(),
        }
    }
}

impl MetricsConfig {
    /// Refuses values no metric can work with (a zero pitch would never finish voxelising).
    pub fn check(&self) -> Result<(), String> {
        let s = &self.simulation;
        let positive = [
            ("voxel_pitch_m", self.voxel_pitch_m),
            ("contact_threshold_m", self.contact_threshold_m),
            ("finger_threshold_m", self.finger_threshold_m),
            ("simulation.dt", s.dt),
            ("simulation.contact_prediction_m", s.contact_prediction_m),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return Err(format!("{name} must be a positive number, got {v}"));
        }
        if self.object_points == 0 {
            return Err("object_points must be at least 1".into());
        }
        if s.max_hull_vertices < 4 || s.max_convex_hulls == 0 || s.vhacd_resolution == 0 {
            return Err(
                "the decomposition needs max_hull_vertices ≥ 4, max_convex_hulls ≥ 1 and vhacd_resolution ≥ 1".into(),
            );
        }
        let g = s.gravity_direction;
        if !s.gravity_m_s2.is_finite() || g.iter().any(|x| !x.is_finite()) || g == [0.0; 3] {
            return Err("gravity needs a finite magnitude and a non-zero direction".into());
        }
        Ok(())
    }
}

/// Penetration volume two ways (SPEC): `surface` counts the object's surface voxels whose centre
/// is inside the hand (the reference's number, an underestimate); `solid` is the volume of the
/// filled object inside the filled hand, from voxels at the pitch refined near either surface
/// (see [`SolidGrid`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct PenetrationVolume {
    /// Surface-voxel volume, cm³.
    pub surface: f64,
    /// Solid-voxel volume, cm³.
    pub solid: f64,
}

/// The metrics of one grasp.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct GraspMetrics {
    /// Largest distance to the object surface of a hand vertex inside the object, cm.
    pub penetration_depth_cm: f64,
    /// Penetration volume, cm³.
    pub penetration_volume_cm3: PenetrationVolume,
    /// How far the object's centre of mass moves in the simulation with the hand fixed, cm.
    pub simulation_displacement_cm: f64,
    /// Whether hand and object touch (a contact within the threshold, or penetration).
    pub contact: bool,
    /// Object surface points within the contact threshold of a hand vertex, %.
    pub object_contact_pct: f64,
    /// Hand vertices within the contact threshold of an object surface point, %.
    pub hand_contact_pct: f64,
    /// Fingers (of five) with a vertex within the finger threshold of the object or inside it.
    pub fingers_in_contact: Option<usize>,
    /// Which fingers those are.
    pub fingers: Option<Vec<String>>,
    /// 100 · mean over object points of the pseudo contact map Ω (SPEC "Contact quantities").
    pub cmap_score: f64,
}

/// Sub-points per axis in a voxel that a surface passes through.
const SUB: usize = 4;

/// The filled object on a voxel grid for the solid penetration volume: voxels entirely inside
/// the object (centre deeper than the half-diagonal h), and voxels the object's surface passes
/// through, each with those of its SUB³ sub-points that lie inside the object. A grasp then
/// counts a voxel whole, not at all, or by its sub-points, according to the hand's signed
/// distance at its centre — so neither surface is quantised to the pitch.
struct SolidGrid {
    pitch: f32,
    interior: Vec<[f32; 3]>,
    boundary: Vec<([f32; 3], Vec<[f32; 3]>)>,
}

impl SolidGrid {
    fn half_diagonal(pitch: f32) -> f32 {
        pitch * 3f32.sqrt() / 2.0
    }

    fn sub_points(c: [f32; 3], pitch: f32) -> impl Iterator<Item = [f32; 3]> {
        (0..SUB * SUB * SUB).map(move |n| {
            let idx = [n % SUB, (n / SUB) % SUB, n / (SUB * SUB)];
            [0, 1, 2].map(|k| c[k] + pitch * ((idx[k] as f32 + 0.5) / SUB as f32 - 0.5))
        })
    }

    fn new(query: &MeshQuery, pitch: f32) -> Self {
        let (lo, hi) = query.mesh().bounds();
        let h = Self::half_diagonal(pitch);
        let dims = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / pitch).ceil() as usize + 1);
        let mut interior = Vec::new();
        let mut boundary = Vec::new();
        for i in 0..dims[0] {
            for j in 0..dims[1] {
                for k in 0..dims[2] {
                    let c = [i, j, k].map(|n| n as f32 + 0.5);
                    let p = [0, 1, 2].map(|a| lo[a] + (c[a] - 0.5) * pitch);
                    let sd = query.signed_distance(p);
                    if sd < -h {
                        interior.push(p);
                    } else if sd <= h {
                        let subs: Vec<[f32; 3]> = Self::sub_points(p, pitch).filter(|&q| query.is_inside(q)).collect();
                        if !subs.is_empty() {
                            boundary.push((p, subs));
                        }
                    }
                }
            }
        }
        SolidGrid {
            pitch,
            interior,
            boundary,
        }
    }

    /// Volume of the object inside `hand`, m³.
    fn overlap(&self, hand: &MeshQuery) -> f64 {
        let (pitch, h) = (self.pitch, Self::half_diagonal(self.pitch));
        let (lo, hi) = hand.mesh().bounds();
        let near = |p: &[f32; 3]| (0..3).all(|k| p[k] >= lo[k] - h && p[k] <= hi[k] + h);
        let sub = (SUB * SUB * SUB) as f64;
        let mut cells = 0.0;
        for p in self.interior.iter().filter(|p| near(p)) {
            let sd = hand.signed_distance(*p);
            if sd < -h {
                cells += 1.0;
            } else if sd <= h {
                cells += Self::sub_points(*p, pitch).filter(|&q| hand.is_inside(q)).count() as f64 / sub;
            }
        }
        for (p, subs) in self.boundary.iter().filter(|(p, _)| near(p)) {
            let sd = hand.signed_distance(*p);
            if sd < -h {
                cells += subs.len() as f64 / sub;
            } else if sd <= h {
                cells += subs.iter().filter(|&&q| hand.is_inside(q)).count() as f64 / sub;
            }
        }
        cells * (pitch as f64).powi(3)
    }
}

/// Object-side structures, built once per object.
pub struct ObjectContext {
    config: MetricsConfig,
    query: MeshQuery,
    solid: SolidGrid,
    surface_voxels: voxels::Voxels,
    points: Vec<[f32; 3]>,
    point_cloud: PointCloud,
    decomposition: rapier3d::parry::shape::SharedShape,
}

impl ObjectContext {
    /// Prepares `object` (metres) for evaluating grasps.
    pub fn new(object: &Mesh, config: MetricsConfig) -> Result<Self, GeometryError> {
        config.check().map_err(|reason| GeometryError::Invalid {
            file: None,
            reason: format!("metrics configuration: {reason}"),
        })?;
        let query = MeshQuery::new(object)?;
        let solid = SolidGrid::new(&query, config.voxel_pitch_m);
        let surface_voxels = voxels::surface(object, config.voxel_pitch_m);
        let points = sampling::sample_surface(object, config.object_points, config.seed).points;
        let point_cloud = PointCloud::new(&points);
        let decomposition = simulation::decompose(object, &config.simulation);
        Ok(ObjectContext {
            config,
            query,
            solid,
            surface_voxels,
            points,
            point_cloud,
            decomposition,
        })
    }

    /// The configuration used.
    pub fn config(&self) -> &MetricsConfig {
        &self.config
    }

    /// Evaluates one grasp. `fingers` are the hand model's finger vertex sets (by name), when
    /// the hand mesh has the model's topology.
    pub fn evaluate(
        &self,
        hand: &Mesh,
        fingers: Option<&BTreeMap<String, Vec<u32>>>,
    ) -> Result<GraspMetrics, GeometryError> {
        let c = &self.config;
        // Penetration depth: hand vertices inside the object, their distance to its surface.
        let mut depth: f32 = 0.0;
        let mut vertex_dist = Vec::with_capacity(hand.vertices.len());
        for &v in &hand.vertices {
            let (d, inside) = self.query.distance_and_inside(v);
            if inside {
                depth = depth.max(d);
            }
            vertex_dist.push(if inside { 0.0 } else { d });
        }
        // Volumes: object voxel centres inside the hand.
        let hand_query = MeshQuery::new(hand)?;
        let inside_count = |v: &voxels::Voxels| v.centres.iter().filter(|&&p| hand_query.is_inside(p)).count();
        let cm3 = |n: usize| n as f64 * (c.voxel_pitch_m as f64).powi(3) * 1e6;
        let volume = PenetrationVolume {
            surface: cm3(inside_count(&self.surface_voxels)),
            solid: self.solid.overlap(&hand_query) * 1e6,
        };
        // Contact statistics between the object sample and the hand vertices.
        let hand_cloud = PointCloud::new(&hand.vertices);
        let t2 = c.contact_threshold_m * c.contact_threshold_m;
        let mut object_in_contact = 0;
        let mut omega = 0.0;
        for p in &self.points {
            let (_, d2) = hand_cloud.nearest(p);
            if d2 < t2 {
                object_in_contact += 1;
            }
            // SPEC: Ω = 1 − 2(σ(2·d_cm) − 0.5) = 2 / (1 + e^(2·d_cm)).
            omega += grasptta_geometry::contact::contact_value(100.0 * (d2 as f64).sqrt());
        }
        let hand_in_contact = hand
            .vertices
            .iter()
            .filter(|v| self.point_cloud.nearest(v).1 < t2)
            .count();
        let fingers_touching: Option<Vec<String>> = fingers.map(|sets| {
            sets.iter()
                .filter(|(_, ids)| {
                    ids.iter()
                        .any(|&i| vertex_dist.get(i as usize).is_some_and(|&d| d < c.finger_threshold_m))
                })
                .map(|(name, _)| name.clone())
                .collect()
        });
        Ok(GraspMetrics {
            penetration_depth_cm: 100.0 * depth as f64,
            penetration_volume_cm3: volume,
            simulation_displacement_cm: simulation::displacement_cm(&self.decomposition, hand, &c.simulation),
            contact: object_in_contact > 0 || depth > 0.0,
            object_contact_pct: 100.0 * object_in_contact as f64 / self.points.len() as f64,
            hand_contact_pct: 100.0 * hand_in_contact as f64 / hand.vertices.len() as f64,
            fingers_in_contact: fingers_touching.as_ref().map(Vec::len),
            fingers: fingers_touching,
            cmap_score: 100.0 * omega / self.points.len() as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasptta_geometry::shapes::{cuboid, uv_sphere};

    fn object_box() -> Mesh {
        // A 10 cm box whose top face is z = 0.
        cuboid([-0.05, -0.05, -0.1], [0.05, 0.05, 0.0])
    }

    #[test]
    fn a_sphere_pushed_d_into_a_box_penetrates_by_d() {
        let ctx = ObjectContext::new(&object_box(), MetricsConfig::default()).unwrap();
        for d in [0.002f32, 0.007, 0.012] {
            let r = 0.03;
            let sphere = uv_sphere([0.0, 0.0, r - d], r, 32, 64);
            let m = ctx.evaluate(&sphere, None).unwrap();
            assert!(
                (m.penetration_depth_cm - 100.0 * d as f64).abs() < 1e-4,
                "d = {d}: {}",
                m.penetration_depth_cm
            );
            assert!(m.contact);
            assert_eq!(m.fingers_in_contact, None);
        }
        let away = uv_sphere([0.0, 0.0, 0.05], 0.03, 16, 32);
        let m = ctx.evaluate(&away, None).unwrap();
        assert_eq!(m.penetration_depth_cm, 0.0);
        assert_eq!(m.penetration_volume_cm3.solid, 0.0);
    }

    #[test]
    fn solid_volume_of_overlapping_boxes_is_within_five_percent() {
        let object = cuboid([0.0; 3], [0.04; 3]);
        let ctx = ObjectContext::new(&object, MetricsConfig::default()).unwrap();
        // Overlap 1.9 × 2.7 × 3.1 cm = 15.903 cm³, deliberately off the voxel grid.
        let hand = cuboid([0.021, 0.013, 0.009], [0.07, 0.07, 0.07]);
        let m = ctx.evaluate(&hand, None).unwrap();
        let exact = 1.9 * 2.7 * 3.1;
        assert!(
            (m.penetration_volume_cm3.solid / exact - 1.0).abs() < 0.05,
            "{} vs {exact}",
            m.penetration_volume_cm3.solid
        );
        // The surface count sees only the object's shell inside the hand: less than solid.
        assert!(m.penetration_volume_cm3.surface < m.penetration_volume_cm3.solid);
        // The hand corner (2.1, 1.3, 0.9) cm is the deepest vertex: 0.9 cm from the face z = 0.
        assert!(
            (m.penetration_depth_cm - 0.9).abs() < 1e-4,
            "{}",
            m.penetration_depth_cm
        );
    }

    #[test]
    fn solid_volume_of_two_overlapping_spheres_is_the_lens() {
        // Radius 3 cm, centres 4 cm apart: lens volume π(4r + d)(2r − d)² / 12 = 16.755 cm³.
        let object = uv_sphere([0.0, 0.0, 0.0], 0.03, 48, 96);
        let hand = uv_sphere([0.04, 0.0, 0.0], 0.03, 48, 96);
        let m = ObjectContext::new(&object, MetricsConfig::default())
            .unwrap()
            .evaluate(&hand, None)
            .unwrap();
        let (r, d) = (3.0f64, 4.0f64);
        let exact = std::f64::consts::PI * (4.0 * r + d) * (2.0 * r - d).powi(2) / 12.0;
        assert!(
            (m.penetration_volume_cm3.solid / exact - 1.0).abs() < 0.05,
            "{} vs {exact}",
            m.penetration_volume_cm3.solid
        );
    }

    #[test]
    fn surfaces_3_mm_apart_touch_and_7_mm_apart_do_not() {
        let ctx = ObjectContext::new(&object_box(), MetricsConfig::default()).unwrap();
        // A thin "hand" plate finely meshed above the box's top face.
        let plate = |gap: f32| {
            let mut m = uv_sphere([0.0, 0.0, 0.0], 1.0, 24, 48);
            for v in &mut m.vertices {
                *v = [0.03 * v[0], 0.03 * v[1], gap + 0.004 * (v[2] + 1.0)];
            }
            m
        };
        let near = ctx.evaluate(&plate(0.003), None).unwrap();
        let far = ctx.evaluate(&plate(0.007), None).unwrap();
        assert!(
            near.contact && near.object_contact_pct > 0.0 && near.hand_contact_pct > 0.0,
            "{near:?}"
        );
        assert!(
            !far.contact && far.object_contact_pct == 0.0 && far.hand_contact_pct == 0.0,
            "{far:?}"
        );
        assert!(near.cmap_score > far.cmap_score);
        // Finger sets: the plate's lowest vertices form a "finger" 3 mm away (< 4 mm).
        let p = plate(0.003);
        let low: Vec<u32> = (0..p.vertices.len() as u32)
            .filter(|&i| p.vertices[i as usize][2] < 0.0031)
            .collect();
        let high: Vec<u32> = (0..p.vertices.len() as u32)
            .filter(|&i| p.vertices[i as usize][2] > 0.010)
            .collect();
        let sets = BTreeMap::from([("index".to_string(), low), ("thumb".to_string(), high)]);
        let m = ctx.evaluate(&p, Some(&sets)).unwrap();
        assert_eq!(m.fingers, Some(vec!["index".to_string()]));
    }
}
