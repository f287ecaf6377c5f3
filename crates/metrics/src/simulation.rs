//! Simulation displacement (SPEC "Metrics"): the hand is fixed, the object is a dynamic body
//! made of its convex decomposition (parry's V-HACD: no external binary), gravity acts for 35
//! steps of 1/240 s, and the metric is how far the object's centre of mass moved, cm.
//!
//! Solver: one step of `dt` per step with `solver_iterations` projected Gauss–Seidel iterations,
//! which is what PyBullet's `numSolverIterations` counts (the reference's 150). rapier's own
//! `num_solver_iterations` are substeps, each a full solve: 150 of those cost about five times
//! as much and integrate differently. With one substep the integrator is semi-implicit Euler,
//! so a free fall over n steps drops g·dt²·n(n+1)/2 (10.72 cm for these defaults), not the
//! continuous ½gt² (10.42 cm); the test below checks which.

use rapier3d::parry::shape::SharedShape;
use rapier3d::parry::transformation::vhacd::VHACDParameters;
use rapier3d::prelude::*;

use grasptta_geometry::Mesh;

/// Every parameter of the simulation, with the reference's values as defaults.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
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
        }
    }
}

fn vectors(mesh: &Mesh) -> Vec<Vector> {
    mesh.vertices.iter().map(|v| Vector::new(v[0], v[1], v[2])).collect()
}

/// The object's convex decomposition: compute it once per object and reuse it for its grasps.
pub fn decompose(object: &Mesh, config: &SimulationConfig) -> SharedShape {
    let params = VHACDParameters {
        resolution: config.vhacd_resolution,
        max_convex_hulls: config.max_convex_hulls,
        ..Default::default()
    };
    SharedShape::convex_decomposition_with_params(&vectors(object), &object.triangles, &params)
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
    if let Ok(hand_collider) = ColliderBuilder::trimesh(vectors(hand), hand.triangles.clone()) {
        world.insert(
            RigidBodyBuilder::fixed(),
            hand_collider
                .friction(config.friction)
                .restitution(config.restitution_hand),
        );
    }
    let object = ColliderBuilder::new(object_shape.clone())
        .friction(config.friction)
        .restitution(config.restitution_object)
        .mass(config.object_mass_kg);
    let (body, _) = world.insert(RigidBodyBuilder::dynamic(), object);
    let start = world.bodies[body].center_of_mass();
    for _ in 0..config.steps {
        world.step();
    }
    let end = world.bodies[body].center_of_mass();
    100.0 * (end - start).length() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasptta_geometry::shapes::cuboid;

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
