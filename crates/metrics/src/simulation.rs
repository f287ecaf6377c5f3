//! Simulation displacement (docs/method.md "Metrics"): the hand is fixed, the object is a dynamic body
//! made of its convex decomposition (parry's V-HACD: no external binary), gravity acts for 35
//! steps of 1/240 s, and the metric is how far the object's centre of mass moved, cm.
//!
//! Solver: one step of `dt` per step with `solver_iterations` projected Gauss–Seidel iterations,
//! which is what PyBullet's `numSolverIterations` counts (the reference's 150). rapier's own
//! `num_solver_iterations` are substeps, each a full solve: 150 of those cost about five times
//! as much and integrate differently. With one substep the integrator is semi-implicit Euler,
//! so a free fall over n steps drops g·dt²·n(n+1)/2 (10.72 cm for these defaults), not the
//! continuous ½gt² (10.42 cm); the test below checks which.
//!
//! Contacts are recomputed every step (rapier's contact recycling, which keeps contacts until a
//! pair has moved 5 cm, lowered the mean displacement of a test set of grasps from 1.0 to
//! 0.6 cm). Every hand triangle within the speculative-contact distance of a part of the object
//! is a contact to generate and solve, so that distance sets the cost. It is chosen per step:
//! twice the distance the object's fastest point travels in one step at its current velocity,
//! plus gravity's share, and at least [`SimulationConfig::contact_prediction_m`] (2 mm). A
//! shorter reach than the object's travel lets a thin part pass through the hand's triangles in
//! one step (rapier's continuous collision detection does not sweep against triangle meshes);
//! a fixed reach long enough for the fastest fall (1 cm, used until 2026-12-19) took 40 % more
//! time on held objects, which barely move, and agreed with PyBullet no better (docs/metrics.md,
//! "The simulation's contacts").
//!
//! The decomposition follows what PyBullet's V-HACD produces for the reference: a convex object
//! is one hull, and every hull keeps at most 64 vertices (V-HACD's `maxNumVerticesPerCH`).
//! parry's exact hulls keep every mesh vertex of their part (200–300 on a 2,000-triangle sphere,
//! which it also splits into 7 parts), and contact generation scans them all.

use rapier3d::parry::shape::SharedShape;
use rapier3d::parry::transformation::try_convex_hull;
use rapier3d::parry::transformation::vhacd::{VHACDParameters, VHACD};
use rapier3d::prelude::*;

use grasptta_geometry::Mesh;

/// Every parameter of the simulation, with the reference's values as defaults (as JSON, missing
/// fields keep them).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimulationConfig {
    /// Gravity magnitude, m/s².
    pub gravity_m_s2: f32,
    /// Direction of gravity in the grasp's frame (normalised before use).
    pub gravity_direction: [f32; 3],
    /// Time step, s.
    pub dt: f32,
    /// Number of steps.
    pub steps: usize,
    /// Projected Gauss–Seidel iterations per step (PyBullet's `numSolverIterations`).
    pub solver_iterations: usize,
    /// Friction of hand and object.
    pub friction: f32,
    /// Restitution of the hand.
    pub restitution_hand: f32,
    /// Restitution of the object.
    pub restitution_object: f32,
    /// Object mass, kg.
    pub object_mass_kg: f32,
    /// V-HACD voxel resolution of the convex decomposition.
    pub vhacd_resolution: u32,
    /// Most convex parts in the decomposition.
    pub max_convex_hulls: u32,
    /// Most vertices of one convex part (V-HACD's `maxNumVerticesPerCH`, 64 in PyBullet).
    pub max_hull_vertices: usize,
    /// A closed object whose convex hull is larger than the object by less than this fraction of
    /// its volume is simulated as that one hull.
    pub convex_tolerance: f64,
    /// Shortest distance at which speculative contacts start, m; a moving object's reach is
    /// longer (see the module docs).
    pub contact_prediction_m: f32,
}

impl Default for SimulationConfig {
    fn default() -> Self {
        SimulationConfig {
            gravity_m_s2: 9.8,
            gravity_direction: [0.0, 0.0, -1.0],
            dt: 1.0 / 240.0,
            steps: 35,
            solver_iterations: 150,
            friction: 3.0,
            restitution_hand: 0.0,
            restitution_object: 0.5,
            object_mass_kg: 1.0,
            vhacd_resolution: 64,
            max_convex_hulls: 16,
            max_hull_vertices: 64,
            convex_tolerance: 0.0025,
            contact_prediction_m: 0.002,
        }
    }
}

fn vectors(mesh: &Mesh) -> Vec<Vector> {
    mesh.vertices.iter().map(|v| Vector::new(v[0], v[1], v[2])).collect()
}

/// The object's convex decomposition: compute it once per object and reuse it for its grasps.
pub fn decompose(object: &Mesh, config: &SimulationConfig) -> SharedShape {
    let points = vectors(object);
    let volume = object.signed_volume();
    if grasptta_geometry::topology::is_watertight(object) && volume > 0.0 {
        if let Ok((hull_points, hull_triangles)) = try_convex_hull(&points) {
            let hull_volume = Mesh {
                vertices: hull_points.iter().map(|p| [p.x, p.y, p.z]).collect(),
                triangles: hull_triangles,
            }
            .signed_volume();
            if hull_volume - volume < config.convex_tolerance * volume {
                return compound(vec![hull_points], config.max_hull_vertices);
            }
        }
    }
    let params = VHACDParameters {
        resolution: config.vhacd_resolution,
        max_convex_hulls: config.max_convex_hulls,
        ..Default::default()
    };
    // parry's exact hulls unwrap an internal hull computation that can fail on degenerate
    // parts (seen once in 700 procedural objects); such an object falls back to its convex hull.
    let decomposed = std::panic::catch_unwind(|| {
        VHACD::decompose(&params, &points, &object.triangles, true)
            .compute_exact_convex_hulls(&points, &object.triangles)
            .into_iter()
            .map(|(p, _)| p)
            .collect::<Vec<_>>()
    });
    match decomposed {
        Ok(parts) => compound(parts, config.max_hull_vertices),
        Err(_) => compound(vec![points], config.max_hull_vertices),
    }
}

/// A compound of the convex hulls of `parts`, each reduced to at most `max_vertices` vertices.
fn compound(parts: Vec<Vec<Vector>>, max_vertices: usize) -> SharedShape {
    let shapes = parts
        .iter()
        .filter_map(|p| SharedShape::convex_hull(&reduce_hull(p, max_vertices)))
        .map(|s| (Pose::IDENTITY, s))
        .collect();
    SharedShape::compound(shapes)
}

/// At most `max` of `points` whose hull approximates theirs: starting from four extreme points,
/// repeatedly add the point farthest outside the current hull (as V-HACD's hull simplification
/// adds the points that grow the hull most). Points come back unchanged when they are few or
/// degenerate (flat).
fn reduce_hull(points: &[Vector], max: usize) -> Vec<Vector> {
    if points.len() <= max.max(4) {
        return points.to_vec();
    }
    let farthest = |from: &dyn Fn(Vector) -> f32| {
        (0..points.len())
            .max_by(|&a, &b| from(points[a]).total_cmp(&from(points[b])))
            .unwrap_or(0)
    };
    let centroid = points.iter().copied().sum::<Vector>() / points.len() as f32;
    let a = farthest(&|p| (p - centroid).length());
    let b = farthest(&|p| (p - points[a]).length());
    let ab = (points[b] - points[a]).normalize_or_zero();
    let c = farthest(&|p| (p - points[a]).reject_from_normalized(ab).length());
    let normal = ab.cross(points[c] - points[a]).normalize_or_zero();
    let d = farthest(&|p| (p - points[a]).dot(normal).abs());
    let mut chosen = vec![a, b, c, d];
    chosen.dedup();
    if chosen.len() < 4 || (points[d] - points[a]).dot(normal).abs() < 1e-9 {
        return points.to_vec();
    }
    while chosen.len() < max {
        let subset: Vec<Vector> = chosen.iter().map(|&i| points[i]).collect();
        let Ok((hull, triangles)) = try_convex_hull(&subset) else {
            return points.to_vec();
        };
        let inner = hull.iter().copied().sum::<Vector>() / hull.len() as f32;
        let planes: Vec<(Vector, Vector)> = triangles
            .iter()
            .map(|t| {
                let [p, q, r] = t.map(|i| hull[i as usize]);
                let n = (q - p).cross(r - p).normalize_or_zero();
                (p, if n.dot(inner - p) > 0.0 { -n } else { n })
            })
            .collect();
        let outside = |p: Vector| planes.iter().map(|&(o, n)| n.dot(p - o)).fold(f32::MIN, f32::max);
        let next = farthest(&|p| outside(p));
        if outside(points[next]) <= 1e-7 || chosen.contains(&next) {
            break;
        }
        chosen.push(next);
    }
    chosen.iter().map(|&i| points[i]).collect()
}

/// Displacement of the object's centre of mass after the simulation, cm. `object_shape` comes
/// from [`decompose`]; `hand` is fixed in place.
pub fn displacement_cm(object_shape: &SharedShape, hand: &Mesh, config: &SimulationConfig) -> f64 {
    let mut world = PhysicsWorld::default();
    let g = config.gravity_direction;
    let n = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt().max(1e-12);
    world.gravity = Vector::new(g[0], g[1], g[2]) * (config.gravity_m_s2 / n);
    world.integration_parameters.dt = config.dt;
    // One substep with many PGS iterations: PyBullet's scheme (see the module docs).
    world.integration_parameters.num_solver_iterations = 1;
    world.integration_parameters.num_internal_pgs_iterations = config.solver_iterations;
    world.integration_parameters.contact_recycling = false;
    let mut hand_box = None;
    if let Ok(hand_collider) = ColliderBuilder::trimesh(vectors(hand), hand.triangles.clone()) {
        let (_, collider) = world.insert(
            RigidBodyBuilder::fixed(),
            hand_collider
                .friction(config.friction)
                .restitution(config.restitution_hand),
        );
        hand_box = Some(world.colliders[collider].compute_aabb());
    }
    let object = ColliderBuilder::new(object_shape.clone())
        .friction(config.friction)
        .restitution(config.restitution_object)
        .mass(config.object_mass_kg);
    let (body, object) = world.insert(RigidBodyBuilder::dynamic(), object);
    let start = world.bodies[body].center_of_mass();
    let dt = config.dt;
    // No point of the object is farther than this from its centre of mass.
    let radius = world.colliders[object]
        .compute_aabb()
        .vertices()
        .iter()
        .map(|&corner| (corner - start).length())
        .fold(0.0, f32::max);
    let mut end = start;
    for step in 0..config.steps {
        // Speculative contacts must reach as far as the object can move in this step, or it
        // can pass through a thin part of the hand (the test below): twice its fastest point's
        // travel at the current velocity, plus what gravity adds.
        let b = &world.bodies[body];
        let speed = b.linvel().length() + b.angvel().length() * radius;
        let reach = 2.0 * speed * dt + world.gravity.length() * dt * dt;
        world.integration_parameters.normalized_prediction_distance = reach.max(config.contact_prediction_m);
        world.step();
        end = world.bodies[body].center_of_mass();
        // Falling clear of the hand: untouched, and its remaining free fall (semi-implicit
        // Euler, as the solver integrates: v += g·dt, then x += v·dt) stays out of the hand's
        // bounding box grown by the contact distance. Its end is then known in closed form.
        let left = (config.steps - step - 1) as f32;
        if left == 0.0 {
            break;
        }
        let touching = world
            .narrow_phase
            .contact_pairs()
            .any(|pair| pair.has_any_active_contact());
        if touching {
            continue;
        }
        let v = world.bodies[body].linvel();
        let travel = v * (left * dt) + world.gravity * (dt * dt * left * (left + 1.0) / 2.0);
        let now = world.colliders[object].compute_aabb();
        let later = now.translated(travel);
        let swept = now.merged(&later).loosened(config.contact_prediction_m);
        if hand_box.is_none_or(|h| !h.intersects(&swept)) {
            end += travel;
            break;
        }
    }
    100.0 * (end - start).length() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasptta_geometry::shapes::{cuboid, uv_sphere};

    #[test]
    fn an_unheld_object_falls_by_the_semi_implicit_euler_sum() {
        let c = SimulationConfig::default();
        let object = cuboid([-0.02; 3], [0.02; 3]);
        let far_hand = cuboid([1.0, 1.0, 1.0], [1.1, 1.1, 1.1]);
        let d = displacement_cm(&decompose(&object, &c), &far_hand, &c);
        let n = c.steps as f64;
        let continuous = 100.0 * 0.5 * c.gravity_m_s2 as f64 * (n * c.dt as f64).powi(2);
        let euler = 100.0 * c.gravity_m_s2 as f64 * (c.dt as f64).powi(2) * n * (n + 1.0) / 2.0;
        assert!((10.4..=10.8).contains(&d), "{d} cm");
        assert!(
            (d - euler).abs() < 0.01,
            "{d} cm vs the Euler sum {euler} cm (½gt² is {continuous} cm)"
        );
    }

    /// The parts of a decomposition as (vertex count, volume m³).
    fn parts(shape: &SharedShape) -> Vec<(usize, f64)> {
        let compound = shape.as_compound().expect("a compound");
        compound
            .shapes()
            .iter()
            .map(|(_, s)| {
                let hull = s.as_convex_polyhedron().expect("convex parts");
                (hull.points().len(), s.mass_properties(1.0).mass() as f64)
            })
            .collect()
    }

    #[test]
    fn a_convex_object_is_one_hull_of_at_most_64_vertices() {
        let c = SimulationConfig::default();
        // A 1,980-triangle sphere: its 64-vertex hull is inscribed, so a little smaller.
        let r = 0.035f64;
        let sphere = uv_sphere([0.01, 0.0, 0.0], r as f32, 23, 45);
        let p = parts(&decompose(&sphere, &c));
        assert_eq!(p.len(), 1, "{p:?}");
        assert!(p[0].0 <= 64, "{p:?}");
        let exact = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        assert!(p[0].1 < exact && p[0].1 > 0.9 * exact, "{} vs {exact}", p[0].1);
        // A 4 cm cube's surface sampled on a 9 × 9 grid per face: its corners are kept, so the
        // reduced hull is the cube itself.
        let grid: Vec<Vector> = (0..729)
            .map(|n| [n % 9, (n / 9) % 9, n / 81].map(|i| 0.005 * i as f32 - 0.02))
            .filter(|p| p.iter().any(|x| x.abs() > 0.0199))
            .map(|p| Vector::new(p[0], p[1], p[2]))
            .collect();
        let reduced = reduce_hull(&grid, 64);
        assert!(reduced.len() <= 64);
        let box_hull = parts(&compound(vec![reduced], 64));
        assert!((box_hull[0].1 / 0.04f64.powi(3) - 1.0).abs() < 1e-4, "{box_hull:?}");
    }

    #[test]
    fn a_concave_object_is_several_hulls_covering_it() {
        let c = SimulationConfig::default();
        // An L of two 4 × 4 × 2 cm slabs (one closed mesh): 48 cm³, convex hull 56 cm³.
        let l = {
            let a = cuboid([0.0, 0.0, 0.0], [0.04, 0.04, 0.02]);
            let b = cuboid([0.0, 0.0, 0.02], [0.02, 0.04, 0.04]);
            let mut m = a.clone();
            m.vertices.extend(&b.vertices);
            m.triangles
                .extend(b.triangles.iter().map(|t| t.map(|i| i + a.vertices.len() as u32)));
            m
        };
        let p = parts(&decompose(&l, &c));
        assert!(p.len() >= 2, "{p:?}");
        assert!(p.iter().all(|&(n, _)| n <= 64));
        let total: f64 = p.iter().map(|&(_, v)| v).sum();
        assert!((total / 48e-6 - 1.0).abs() < 0.1, "{total} m³");
    }

    #[test]
    fn an_object_touching_a_wall_lands_on_the_floor_below() {
        // The "hand" is one mesh: a wall 0.5 mm from the cube's side (so hand and object are in
        // contact from the start) and a floor 1 cm below it. The cube falls 1 cm and stays; with
        // contacts kept from the first step the floor is never seen and it falls through.
        let c = SimulationConfig::default();
        let object = cuboid([-0.02; 3], [0.02; 3]);
        let wall = cuboid([0.0205, -0.05, -0.03], [0.03, 0.05, 0.05]);
        let floor = cuboid([-0.05, -0.05, -0.04], [0.05, 0.05, -0.03]);
        let mut hand = wall.clone();
        hand.vertices.extend(&floor.vertices);
        hand.triangles.extend(
            floor
                .triangles
                .iter()
                .map(|t| t.map(|i| i + wall.vertices.len() as u32)),
        );
        let d = displacement_cm(&decompose(&object, &c), &hand, &c);
        assert!((0.9..1.2).contains(&d), "{d} cm");
    }

    #[test]
    fn an_object_dropped_onto_a_plate_of_zero_thickness_stops_on_it() {
        // A 1 mm thick square 4–5 cm above a "hand" of two triangles arrives at 0.9–1.0 m/s, about
        // 4 mm per step: more than the shortest contact reach plus its thickness, so with that
        // reach at every step some start heights let it pass through between two steps' contact
        // checks (and read the free fall's 10.7 cm). Every height 0.1 mm apart must land.
        let c = SimulationConfig::default();
        let object = cuboid([-0.02, -0.02, -0.0005], [0.02, 0.02, 0.0005]);
        let shape = decompose(&object, &c);
        assert!(0.9 / 240.0 > c.contact_prediction_m + 0.001);
        for k in 0..100 {
            let drop = 0.04 + 0.0001 * k as f32;
            let z = -0.0005 - drop;
            let plate = Mesh {
                vertices: vec![[-0.1, -0.1, z], [0.1, -0.1, z], [0.1, 0.1, z], [-0.1, 0.1, z]],
                triangles: vec![[0, 1, 2], [0, 2, 3]],
            };
            let d = displacement_cm(&shape, &plate, &c);
            let expected = 100.0 * drop as f64;
            assert!((d - expected).abs() < 0.3, "dropped {expected:.2} cm: moved {d} cm");
        }
    }

    #[test]
    fn an_object_in_a_fixed_cage_barely_moves() {
        let c = SimulationConfig::default();
        let object = cuboid([-0.02; 3], [0.02; 3]);
        // A closed box 0.5 mm larger all round, as the fixed "hand".
        let cage = cuboid([-0.0205; 3], [0.0205; 3]);
        let d = displacement_cm(&decompose(&object, &c), &cage, &c);
        assert!(d < 0.1, "{d} cm");
    }
}
