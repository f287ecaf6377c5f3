//! Grasp metrics (docs/method.md "Metrics", paper § 4.3): how deep and how much the hand penetrates the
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
use grasptta_geometry::query::{InsideTest, MeshQuery};
use grasptta_geometry::{sampling, voxels, GeometryError, Mesh};
use rayon::prelude::*;

/// Parameters of the metrics, with the reference's values as defaults. As JSON, missing fields
/// keep their defaults and unknown ones are refused.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// Voxel pitch of the penetration volume, metres (0.5 cm).
    pub voxel_pitch_m: f32,
    /// Where the surface volume's voxel grid lies: `bounding_box` (the default: the count does
    /// not depend on where the object is) or `origin` (the reference's, to set numbers beside
    /// the paper's).
    pub surface_grid: voxels::SurfaceGrid,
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
    /// Penetration depth beyond which a grasp's displacement is marked disputed, metres (5 mm).
    pub disputed_depth_m: f32,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            voxel_pitch_m: 0.005,
            surface_grid: voxels::SurfaceGrid::BoundingBox,
            contact_threshold_m: 0.005,
            finger_threshold_m: 0.004,
            object_points: 3000,
            seed: 0,
            simulation: simulation::SimulationConfig::default(),
            disputed_depth_m: 0.005,
        }
    }
}

impl MetricsConfig {
    /// Refuses values no metric can work with, or that would not finish: every number has a
    /// documented range (docs/reliability.md), named with the value in the message. A pitch of
    /// 1e-9 m would voxelise for ever, 10⁹ simulation steps take days, a negative friction or a
    /// zero mass is not physics.
    pub fn check(&self) -> Result<(), String> {
        let s = &self.simulation;
        // (name, value, lowest, highest, whether the lowest itself is allowed)
        let ranges: [(&str, f64, f64, f64, bool); 19] = [
            ("voxel_pitch_m", self.voxel_pitch_m.into(), 5e-4, 0.05, true),
            ("contact_threshold_m", self.contact_threshold_m.into(), 0.0, 0.05, false),
            ("finger_threshold_m", self.finger_threshold_m.into(), 0.0, 0.05, false),
            ("disputed_depth_m", self.disputed_depth_m.into(), 0.0, 0.1, false),
            ("object_points", self.object_points as f64, 1.0, 1e6, true),
            ("simulation.gravity_m_s2", s.gravity_m_s2.into(), 0.0, 1000.0, true),
            ("simulation.dt", s.dt.into(), 0.0, 0.1, false),
            ("simulation.steps", s.steps as f64, 0.0, 1e5, true),
            (
                "simulation.solver_iterations",
                s.solver_iterations as f64,
                1.0,
                1000.0,
                true,
            ),
            ("simulation.friction", s.friction.into(), 0.0, 10.0, true),
            ("simulation.restitution_hand", s.restitution_hand.into(), 0.0, 1.0, true),
            (
                "simulation.restitution_object",
                s.restitution_object.into(),
                0.0,
                1.0,
                true,
            ),
            ("simulation.object_mass_kg", s.object_mass_kg.into(), 0.0, 1000.0, false),
            (
                "simulation.vhacd_resolution",
                s.vhacd_resolution.into(),
                8.0,
                512.0,
                true,
            ),
            (
                "simulation.max_convex_hulls",
                s.max_convex_hulls.into(),
                1.0,
                1024.0,
                true,
            ),
            (
                "simulation.max_hull_vertices",
                s.max_hull_vertices as f64,
                4.0,
                1024.0,
                true,
            ),
            ("simulation.convex_tolerance", s.convex_tolerance, 0.0, 10.0, true),
            (
                "simulation.contact_prediction_m",
                s.contact_prediction_m.into(),
                0.0,
                0.1,
                false,
            ),
            (
                "simulation.gravity_direction (largest component)",
                s.gravity_direction.iter().fold(0f64, |m, &x| m.max(f64::from(x).abs())),
                0.0,
                1e6,
                false,
            ),
        ];
        for (name, v, lo, hi, closed) in ranges {
            // The ends with f32's rounding: 0.05 read into an f32 is 0.05000000074.
            let (lo_r, hi_r) = (lo * (1.0 - 1e-7), hi * (1.0 + 1e-7));
            let above = if closed { v >= lo_r } else { v > lo };
            // NaN fails both comparisons.
            if !(above && v <= hi_r) {
                let open = if closed { '[' } else { '(' };
                return Err(format!("{name} must be in {open}{lo}, {hi}], got {v}"));
            }
        }
        if s.gravity_direction.iter().any(|x| !x.is_finite()) {
            return Err("simulation.gravity_direction must be finite".into());
        }
        Ok(())
    }
}

/// Refuses a mesh no metric can measure: a coordinate that is not finite, or no area at all
/// (every triangle degenerate; parry's shapes and the inside tests need a surface).
fn check_surface(mesh: &Mesh, what: &str) -> Result<(), GeometryError> {
    let invalid = |reason: String| GeometryError::Invalid { file: None, reason };
    if let Some(v) = mesh.vertices.iter().find(|v| v.iter().any(|c| !c.is_finite())) {
        return Err(invalid(format!(
            "the {what} mesh has a vertex {v:?}: coordinates must be finite"
        )));
    }
    let area: f64 = grasptta_geometry::normals::face_area_normals(mesh)
        .iter()
        .map(|a| 0.5 * a.iter().map(|&c| f64::from(c).powi(2)).sum::<f64>().sqrt())
        .sum();
    if area.is_nan() || area <= 0.0 {
        return Err(invalid(format!(
            "the {what} mesh has no area ({} triangles, all degenerate): give a surface",
            mesh.triangles.len()
        )));
    }
    Ok(())
}

/// Penetration volume two ways (docs/method.md): `surface` counts the object's surface voxels whose centre
/// is inside the hand (the reference's number, an underestimate); `solid` is the volume of the
/// filled object inside the filled hand, from voxels at the pitch refined near either surface
/// (the private `SolidGrid`).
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
    /// The hand penetrates deeper than [`MetricsConfig::disputed_depth_m`]: engines then push
    /// hand and object apart each in its own way, and the displacement is not comparable
    /// (rapier and PyBullet correlate at 0.15 per grasp there, 0.75 below 5 mm; docs/metrics.md).
    #[serde(default)]
    pub simulation_disputed: bool,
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
    /// 100 · mean over object points of the pseudo contact map Ω (docs/method.md "Contact quantities").
    pub cmap_score: f64,
}

/// Sub-points per axis in a voxel that a surface passes through (SUB³ = 64: one bit each).
const SUB: usize = 4;

/// Voxels per axis of one block of [`SolidGrid`], the unit it fills at a time.
const BLOCK: usize = 8;

/// What the object occupies of one voxel of [`SolidGrid`].
#[derive(Debug)]
enum Cell {
    /// The voxel is entirely outside (its centre is farther than the half-diagonal h outside).
    Outside,
    /// The voxel is entirely inside (centre deeper than h).
    Interior,
    /// The surface passes within h of the centre: bit n is set when sub-point n is inside,
    /// found the first time a hand reaches the voxel.
    Boundary(std::sync::OnceLock<u64>),
}

/// Neighbour pairs (one step along an axis) of points on a lattice of spacing `pitch`.
fn lattice_pairs(points: &[[f32; 3]], pitch: f32) -> Vec<(usize, usize)> {
    let Some(&origin) = points.first() else {
        return Vec::new();
    };
    let key = |p: &[f32; 3]| [0, 1, 2].map(|k| ((p[k] - origin[k]) / pitch).round() as i64);
    let slot: std::collections::HashMap<[i64; 3], usize> =
        points.iter().enumerate().map(|(i, p)| (key(p), i)).collect();
    points
        .iter()
        .enumerate()
        .flat_map(|(i, p)| {
            let (slot, here) = (&slot, key(p));
            (0..3).filter_map(move |k| {
                let mut next = here;
                next[k] += 1;
                slot.get(&next).map(|&j| (i, j))
            })
        })
        .collect()
}

/// The hand's winding numbers (value, bound) at points of a lattice of spacing `pitch` (voxel
/// centres), carried along the lattice ([`MeshQuery::windings_along`]); with the pseudo-normal
/// test, its answers as 0 or 1.
fn lattice_windings(hand: &MeshQuery, points: &[[f32; 3]], pitch: f32) -> Vec<(f64, f64)> {
    hand.windings_along(points, &lattice_pairs(points, pitch))
        .unwrap_or_else(|| {
            points
                .par_iter()
                .map(|&p| (f64::from(u8::from(hand.is_inside(p))), 0.0))
                .collect()
        })
}

/// The filled object on a voxel grid for the solid penetration volume: voxels entirely inside
/// the object, and voxels the object's surface passes through, each with those of its SUB³
/// sub-points that lie inside the object. A grasp then counts a voxel whole, not at all, or by
/// its sub-points, according to the hand's signed distance at its centre — so neither surface is
/// quantised to the pitch.
///
/// Classifying a voxel costs a distance query and, near the surface, 64 inside tests (winding
/// numbers on an open mesh), and a hand touches only part of an object: the grid is filled a
/// block at a time where grasps reach, and a boundary voxel's sub-points when a hand reaches
/// it, on first use, and kept for the object's later grasps.
struct SolidGrid {
    pitch: f32,
    /// Centre of voxel (0, 0, 0): the object's bounding-box corner, metres.
    lo: [f32; 3],
    dims: [usize; 3],
    blocks: Vec<std::sync::OnceLock<Vec<Cell>>>,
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

    fn new(object: &Mesh, pitch: f32) -> Self {
        let (lo, hi) = object.bounds();
        let dims = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / pitch).ceil() as usize + 1);
        let blocks = dims.iter().map(|d| d.div_ceil(BLOCK)).product();
        SolidGrid {
            pitch,
            lo,
            dims,
            blocks: (0..blocks).map(|_| std::sync::OnceLock::new()).collect(),
        }
    }

    fn block_dims(&self) -> [usize; 3] {
        self.dims.map(|d| d.div_ceil(BLOCK))
    }

    fn centre(&self, ix: [usize; 3]) -> [f32; 3] {
        [0, 1, 2].map(|k| self.lo[k] + ix[k] as f32 * self.pitch)
    }

    /// The cells of block `b` (its BLOCK³ voxels, x fastest; voxels past the grid are outside).
    fn fill_block(&self, query: &MeshQuery, b: [usize; 3]) -> Vec<Cell> {
        let h = Self::half_diagonal(self.pitch);
        let n = BLOCK * BLOCK * BLOCK;
        let voxel = |i: usize| {
            let r = [i % BLOCK, (i / BLOCK) % BLOCK, i / (BLOCK * BLOCK)];
            [0, 1, 2].map(|k| b[k] * BLOCK + r[k])
        };
        let in_grid: Vec<usize> = (0..n).filter(|&i| (0..3).all(|k| voxel(i)[k] < self.dims[k])).collect();
        let centres: Vec<[f32; 3]> = in_grid.iter().map(|&i| self.centre(voxel(i))).collect();
        let sides = query.distances_and_insides(&centres, &lattice_pairs(&centres, self.pitch));
        let mut cells: Vec<Cell> = (0..n).map(|_| Cell::Outside).collect();
        for (&i, &(d, inside)) in in_grid.iter().zip(&sides) {
            cells[i] = if d > h {
                if inside {
                    Cell::Interior
                } else {
                    Cell::Outside
                }
            } else {
                Cell::Boundary(std::sync::OnceLock::new())
            };
        }
        cells
    }

    /// Bit n set when sub-point n of the voxel centred at `p` is inside the object.
    fn object_mask(&self, query: &MeshQuery, cell: &Cell, p: [f32; 3]) -> u64 {
        match cell {
            Cell::Outside => 0,
            Cell::Interior => u64::MAX,
            Cell::Boundary(mask) => *mask.get_or_init(|| {
                // An open object's winding number carried from the centre where provable.
                let centre = query.winding_estimate(p);
                Self::sub_points(p, self.pitch)
                    .enumerate()
                    .filter(|&(_, q)| match centre {
                        Some(at_centre) => query.inside_near(p, at_centre, q),
                        None => query.is_inside(q),
                    })
                    .fold(0u64, |m, (i, _)| m | 1 << i)
            }),
        }
    }

    /// The voxels whose centres lie in [lo, hi] (metres) and are not outside the object, as
    /// (centre, cell); fills the blocks they fall in that are still empty, in parallel.
    fn cells_within(&self, query: &MeshQuery, lo: [f32; 3], hi: [f32; 3]) -> Vec<([f32; 3], &Cell)> {
        let first = [0, 1, 2].map(|k| ((lo[k] - self.lo[k]) / self.pitch).ceil().max(0.0) as usize);
        let last = [0, 1, 2].map(|k| {
            let i = ((hi[k] - self.lo[k]) / self.pitch).floor();
            (i >= 0.0).then(|| (i as usize).min(self.dims[k] - 1))
        });
        let [Some(l0), Some(l1), Some(l2)] = last else {
            return Vec::new();
        };
        let last = [l0, l1, l2];
        if (0..3).any(|k| first[k] > last[k]) {
            return Vec::new();
        }
        let bd = self.block_dims();
        let block_id = |b: [usize; 3]| b[0] + bd[0] * (b[1] + bd[1] * b[2]);
        let blocks: Vec<[usize; 3]> = (first[2] / BLOCK..=last[2] / BLOCK)
            .flat_map(|z| (first[1] / BLOCK..=last[1] / BLOCK).map(move |y| (y, z)))
            .flat_map(|(y, z)| (first[0] / BLOCK..=last[0] / BLOCK).map(move |x| [x, y, z]))
            .collect();
        blocks.par_iter().for_each(|&b| {
            self.blocks[block_id(b)].get_or_init(|| self.fill_block(query, b));
        });
        let mut out = Vec::new();
        for z in first[2]..=last[2] {
            for y in first[1]..=last[1] {
                for x in first[0]..=last[0] {
                    let ix = [x, y, z];
                    let (b, r) = (ix.map(|i| i / BLOCK), ix.map(|i| i % BLOCK));
                    let cells = self.blocks[block_id(b)].get().expect("filled above");
                    let cell = &cells[r[0] + BLOCK * (r[1] + BLOCK * r[2])];
                    if !matches!(cell, Cell::Outside) {
                        out.push((self.centre(ix), cell));
                    }
                }
            }
        }
        out
    }

    /// Volume of the object inside `hand`, m³.
    fn overlap(&self, object: &MeshQuery, hand: &MeshQuery) -> f64 {
        let (pitch, h) = (self.pitch, Self::half_diagonal(self.pitch));
        let (lo, hi) = hand.mesh().bounds();
        let cells = self.cells_within(object, lo.map(|x| x - h), hi.map(|x| x + h));
        let centres: Vec<[f32; 3]> = cells.iter().map(|c| c.0).collect();
        let windings = lattice_windings(hand, &centres, pitch);
        let sub = (SUB * SUB * SUB) as f64;
        let volumes: Vec<f64> = (0..cells.len())
            .into_par_iter()
            .map(|i| {
                let (p, cell) = cells[i];
                if !hand.may_cross_box(p, 0.5 * pitch) {
                    // No hand surface in the voxel: all of it is on its centre's side.
                    return if windings[i].0 >= 0.5 {
                        self.object_mask(object, cell, p).count_ones() as f64 / sub
                    } else {
                        0.0
                    };
                }
                // The hand's surface may pass through the voxel: its sub-points, then the
                // object's for those in the hand.
                let hand_mask = Self::sub_points(p, pitch)
                    .enumerate()
                    .filter(|&(_, q)| hand.inside_near(p, windings[i], q))
                    .fold(0u64, |m, (n, _)| m | 1 << n);
                if hand_mask == 0 {
                    return 0.0;
                }
                (hand_mask & self.object_mask(object, cell, p)).count_ones() as f64 / sub
            })
            .collect();
        volumes.iter().sum::<f64>() * (pitch as f64).powi(3)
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
        check_surface(object, "object")?;
        let query = MeshQuery::new(object)?;
        let solid = SolidGrid::new(object, config.voxel_pitch_m);
        let surface_voxels = voxels::surface(object, config.voxel_pitch_m, config.surface_grid);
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
        check_surface(hand, "hand")?;
        // A hand far from the object touches nothing; one 10¹⁹ m away would still reach the
        // physics engine, whose arithmetic breaks down there.
        let (lo, hi) = self.query.mesh().bounds();
        let reach = 10.0f32;
        if let Some(v) = hand
            .vertices
            .iter()
            .find(|v| (0..3).any(|k| v[k] < lo[k] - reach || v[k] > hi[k] + reach))
        {
            return Err(GeometryError::Invalid {
                file: None,
                reason: format!(
                    "a hand vertex at {v:?} m is more than {reach} m from the object's box: check the hand's units and frame"
                ),
            });
        }
        // Penetration depth: hand vertices inside the object, their distance to its surface.
        let mut depth: f32 = 0.0;
        let mut vertex_dist = Vec::with_capacity(hand.vertices.len());
        let edges = grasptta_geometry::topology::edge_pairs(&hand.triangles);
        for (d, inside) in self.query.distances_and_insides(&hand.vertices, &edges) {
            if inside {
                depth = depth.max(d);
            }
            vertex_dist.push(if inside { 0.0 } else { d });
        }
        // Volumes: object voxel centres inside the hand. A posed hand crosses itself (fingers
        // pressed together, skin folded inside out at bent joints), where a pseudo-normal test
        // calls points outside it inside: its inside test is the winding number.
        let hand_query = MeshQuery::with_inside_test(hand, InsideTest::WindingNumber)?;
        // Nothing outside the hand's bounding box is inside it (seen from there the whole
        // surface lies in a half-space, a winding number below ½).
        let (hand_lo, hand_hi) = hand.bounds();
        let in_box = |p: &[f32; 3]| (0..3).all(|k| p[k] >= hand_lo[k] && p[k] <= hand_hi[k]);
        let inside_count = |v: &voxels::Voxels| {
            let near: Vec<[f32; 3]> = v.centres.iter().copied().filter(|p| in_box(p)).collect();
            lattice_windings(&hand_query, &near, v.pitch)
                .iter()
                .filter(|&&(w, _)| w >= 0.5)
                .count()
        };
        let cm3 = |n: usize| n as f64 * (c.voxel_pitch_m as f64).powi(3) * 1e6;
        let volume = PenetrationVolume {
            surface: cm3(inside_count(&self.surface_voxels)),
            solid: self.solid.overlap(&self.query, &hand_query) * 1e6,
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
            // docs/method.md "Contact quantities": Ω = 1 − 2(σ(2·d_cm) − 0.5) = 2 / (1 + e^(2·d_cm)).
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
            simulation_disputed: depth > c.disputed_depth_m,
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
            assert_eq!(m.simulation_disputed, d > 0.005, "d = {d}");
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

    /// Each out-of-range value is refused with its name and range; the defaults and the range
    /// ends themselves pass.
    #[test]
    fn config_values_outside_their_ranges_are_refused() {
        assert_eq!(MetricsConfig::default().check(), Ok(()));
        type Edit = fn(&mut MetricsConfig);
        let bad: [(Edit, &str); 12] = [
            (|c| c.voxel_pitch_m = 1e-9, "voxel_pitch_m"),
            (|c| c.voxel_pitch_m = f32::NAN, "voxel_pitch_m"),
            (|c| c.object_points = 0, "object_points"),
            (|c| c.object_points = 10_000_000, "object_points"),
            (|c| c.simulation.steps = 1_000_000_000, "simulation.steps"),
            (|c| c.simulation.friction = -1.0, "simulation.friction"),
            (|c| c.simulation.object_mass_kg = 0.0, "simulation.object_mass_kg"),
            (|c| c.simulation.dt = 1e30, "simulation.dt"),
            (
                |c| c.simulation.gravity_direction = [0.0, 0.0, 1e30],
                "gravity_direction",
            ),
            (|c| c.simulation.gravity_direction = [0.0; 3], "gravity_direction"),
            (|c| c.simulation.restitution_object = 1.5, "restitution_object"),
            (|c| c.contact_threshold_m = 0.0, "contact_threshold_m"),
        ];
        for (edit, name) in bad {
            let mut c = MetricsConfig::default();
            edit(&mut c);
            let e = c.check().unwrap_err();
            assert!(e.contains(name) && e.contains("must be in"), "{name}: {e}");
        }
        let ends = MetricsConfig {
            voxel_pitch_m: 5e-4,
            contact_threshold_m: 0.05,
            simulation: simulation::SimulationConfig {
                steps: 0,
                friction: 0.0,
                restitution_object: 1.0,
                ..Default::default()
            },
            ..Default::default()
        };
        assert_eq!(ends.check(), Ok(()));
    }

    /// Meshes no metric can measure are refused, naming what is wrong.
    #[test]
    fn degenerate_and_far_meshes_are_refused() {
        let flat = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]],
            triangles: vec![[0, 1, 2]],
        };
        let e = ObjectContext::new(&flat, MetricsConfig::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("object") && e.contains("no area"), "{e}");
        let ctx = ObjectContext::new(&object_box(), MetricsConfig::default()).unwrap();
        let mut far = uv_sphere([0.0, 0.0, 0.05], 0.03, 8, 8);
        far.vertices[0] = [1e19, 0.0, 0.0];
        let e = ctx.evaluate(&far, None).unwrap_err().to_string();
        assert!(e.contains("more than 10 m"), "{e}");
        far.vertices[0] = [f32::NAN, 0.0, 0.0];
        let e = ctx.evaluate(&far, None).unwrap_err().to_string();
        assert!(e.contains("hand") && e.contains("finite"), "{e}");
        let e = ctx.evaluate(&flat, None).unwrap_err().to_string();
        assert!(e.contains("hand") && e.contains("no area"), "{e}");
    }
}

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
