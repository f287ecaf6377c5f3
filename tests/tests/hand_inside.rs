//! The inside test of posed hands that cross themselves (issue: penetration volumes read 2–8 cm³
//! where the true value was 0). Strongly bent joints make the default hand's fingers press into
//! each other and its skin fold inside out; the metrics' hand query must still say exactly which
//! points are inside. The brute force here is independent of the crate's solid angles: for a
//! closed surface the winding number is the signed count of crossings along any ray.

use candle_core::{DType, Device, Tensor};
use grasptta_geometry::query::{InsideTest, MeshQuery};
use grasptta_geometry::shapes::uv_sphere;
use grasptta_geometry::Mesh;
use grasptta_mano::{format, LayerOptions, ManoLayer, ManoParams, PoseSpace};
use grasptta_metrics::{MetricsConfig, ObjectContext};
use rand::{Rng, SeedableRng};

/// The default hand in a 45-D axis-angle pose (flat mean, mean shape), metres.
fn posed_hand(pose: &[f64; 45]) -> Mesh {
    let dev = Device::Cpu;
    let model = format::load_hand(None).unwrap();
    let opts = LayerOptions {
        pose_space: PoseSpace::AxisAngle,
        flat_hand_mean: true,
        ignore_betas: false,
        with_fingertips: false,
    };
    let layer = ManoLayer::new(&model, opts, DType::F64, &dev).unwrap();
    let z = |w: usize| Tensor::zeros((1, w), DType::F64, &dev).unwrap();
    let hand_pose = Tensor::from_slice(pose, (1, 45), &dev).unwrap();
    let params = ManoParams::new(z(10), z(3), hand_pose, z(3), PoseSpace::AxisAngle).unwrap();
    let out = layer.forward(&params).unwrap();
    out.to_meshes(layer.faces()).unwrap().remove(0)
}

/// Poses that cross the hand with itself. Joint j (1..15, MANO order: index, middle, little,
/// ring, thumb, three joints each) rotates about `axis` by `angle`; the hand's frame has z
/// towards the little finger, so a rotation about −z curls a finger towards the palm.
fn crossing_poses() -> Vec<(&'static str, [f64; 45])> {
    let mut fist = [0.0; 45];
    let mut pressed = [0.0; 45];
    let mut thumb_over_palm = [0.0; 45];
    for j in 0..12 {
        fist[3 * j + 2] = -1.9;
        // Fingers spread towards each other hard: index and middle towards the little finger,
        // ring and little towards the thumb, so neighbours pass into each other.
        pressed[3 * j + 1] = if j < 6 { -0.45 } else { 0.45 };
        pressed[3 * j + 2] = -0.5;
    }
    for j in 12..15 {
        thumb_over_palm[3 * j] = -1.5;
        thumb_over_palm[3 * j + 2] = -1.3;
        fist[3 * j] = -1.5;
        fist[3 * j + 2] = -1.3;
    }
    vec![
        ("fist", fist),
        ("fingers pressed together", pressed),
        ("thumb over palm", thumb_over_palm),
    ]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Signed crossings of the ray p + t·dir (t > 0) with the mesh: +1 where it leaves through a
/// face (normal along the ray), −1 where it enters. `None` when the ray passes within a hair
/// of an edge, where the count is ill-conditioned.
fn signed_crossings(mesh: &Mesh, p: [f64; 3], dir: [f64; 3]) -> Option<i32> {
    let mut count = 0;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize].map(f64::from));
        // Möller–Trumbore.
        let (e1, e2) = (sub(b, a), sub(c, a));
        let h = cross(dir, e2);
        let det = dot(e1, h);
        if det.abs() < 1e-18 {
            continue;
        }
        let s = sub(p, a);
        let u = dot(s, h) / det;
        let q = cross(s, e1);
        let v = dot(dir, q) / det;
        let t = dot(e2, q) / det;
        let margin = 1e-7;
        if u < -margin || v < -margin || u + v > 1.0 + margin || t <= 0.0 {
            continue;
        }
        if u < margin || v < margin || u + v > 1.0 - margin || t < 1e-9 {
            return None;
        }
        count += if dot(cross(e1, e2), dir) > 0.0 { 1 } else { -1 };
    }
    Some(count)
}

/// The winding number of a closed mesh around `p` by ray crossings, three random rays that must
/// agree; `None` when they do not (a point on the surface, or degenerate rays).
fn brute_winding(mesh: &Mesh, p: [f32; 3], rng: &mut impl Rng) -> Option<i32> {
    let p = p.map(f64::from);
    let mut counts = Vec::new();
    for _ in 0..3 {
        let d: [f64; 3] = [0; 3].map(|_| rng.random_range(-1.0..1.0));
        counts.push(signed_crossings(mesh, p, d)?);
    }
    (counts.iter().all(|&c| c == counts[0])).then_some(counts[0])
}

/// Points where a hand's inside test is hard: in its bounding box, and 0.5–3 mm either side of
/// its surface at every vertex (along the averaged face normal).
fn probe_points(hand: &Mesh, rng: &mut impl Rng) -> Vec<[f32; 3]> {
    let (lo, hi) = hand.bounds();
    let mut points: Vec<[f32; 3]> = (0..1500)
        .map(|_| [0, 1, 2].map(|k| rng.random_range(lo[k]..hi[k])))
        .collect();
    let normals = grasptta_geometry::normals::vertex_normals(hand);
    for (v, n) in hand.vertices.iter().zip(&normals) {
        let offset = rng.random_range(0.0005..0.003) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        points.push([0, 1, 2].map(|k| v[k] + offset * n[k]));
    }
    points
}

#[test]
fn the_hands_inside_test_is_exact_where_the_hand_crosses_itself() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for (name, pose) in crossing_poses() {
        let hand = posed_hand(&pose);
        let winding = MeshQuery::with_inside_test(&hand, InsideTest::WindingNumber).unwrap();
        let pseudo_normal = MeshQuery::with_inside_test(&hand, InsideTest::PseudoNormal).unwrap();
        let (mut checked, mut doubly_inside, mut pseudo_normal_wrong) = (0, 0, 0);
        for p in probe_points(&hand, &mut rng) {
            let Some(w) = brute_winding(&hand, p, &mut rng) else {
                continue;
            };
            checked += 1;
            let inside = w >= 1;
            doubly_inside += usize::from(w >= 2);
            pseudo_normal_wrong += usize::from(pseudo_normal.is_inside(p) != inside);
            assert_eq!(
                winding.is_inside(p),
                inside,
                "{name}: {p:?}, brute-force winding number {w}"
            );
        }
        // The poses are the hard case: parts of the hand lie inside other parts, and the
        // pseudo-normal test (the metrics' test before this one) gets points wrong.
        assert!(checked > 2000, "{name}: {checked}");
        assert!(doubly_inside > 15, "{name}: {doubly_inside} points inside two parts");
        assert!(
            pseudo_normal_wrong > 15,
            "{name}: pseudo-normal test wrong at {pseudo_normal_wrong}"
        );
    }
}

#[test]
fn a_crossing_hand_near_an_object_but_not_touching_it_penetrates_by_exactly_nothing() {
    let config = MetricsConfig::default();
    let (_, fist) = crossing_poses().remove(0);
    let hand = posed_hand(&fist);
    let query = MeshQuery::with_inside_test(&hand, InsideTest::WindingNumber).unwrap();
    // Spheres on the palm side of the fist and around it, each 4–13 mm from the hand's surface.
    let (lo, hi) = hand.bounds();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let mut tried = 0;
    while tried < 6 {
        let c: [f32; 3] = [0, 1, 2].map(|k| rng.random_range(lo[k] - 0.02..hi[k] + 0.02));
        let (_, d) = query.closest_point(c);
        if query.is_inside(c) || d < 0.02 {
            continue;
        }
        let gap = rng.random_range(0.004..0.013);
        let object = uv_sphere(c, d - gap, 32, 64);
        let m = ObjectContext::new(&object, config.clone())
            .unwrap()
            .evaluate(&hand, None)
            .unwrap();
        assert_eq!(m.penetration_volume_cm3.surface, 0.0, "{c:?} gap {gap}: {m:?}");
        assert_eq!(m.penetration_volume_cm3.solid, 0.0, "{c:?} gap {gap}: {m:?}");
        assert_eq!(m.penetration_depth_cm, 0.0, "{c:?} gap {gap}: {m:?}");
        tried += 1;
    }
}

#[test]
fn lattice_winding_numbers_of_a_crossing_hand_are_the_brute_force_ones() {
    // The metrics' fast path: winding numbers carried along a lattice by segment crossings.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    for (name, pose) in crossing_poses() {
        let hand = posed_hand(&pose);
        let query = MeshQuery::with_inside_test(&hand, InsideTest::WindingNumber).unwrap();
        let (lo, hi) = hand.bounds();
        let pitch = 0.004;
        // Off the bounds' planes, where the wrist's flat cap lies.
        let lo = lo.map(|x| x - 0.37 * pitch);
        let dims = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / pitch) as usize + 1);
        let index = |i: usize, j: usize, k: usize| i + dims[0] * (j + dims[1] * k);
        let mut points = Vec::new();
        let mut pairs = Vec::new();
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    points.push([
                        lo[0] + i as f32 * pitch,
                        lo[1] + j as f32 * pitch,
                        lo[2] + k as f32 * pitch,
                    ]);
                    if i + 1 < dims[0] {
                        pairs.push((index(i, j, k), index(i + 1, j, k)));
                    }
                    if j + 1 < dims[1] {
                        pairs.push((index(i, j, k), index(i, j + 1, k)));
                    }
                    if k + 1 < dims[2] {
                        pairs.push((index(i, j, k), index(i, j, k + 1)));
                    }
                }
            }
        }
        let windings = query.windings_along(&points, &pairs).expect("a winding-number query");
        let (mut checked, mut twice) = (0, 0);
        for (i, &p) in points.iter().enumerate() {
            // Every 7th point against the brute force, and a sub-point beside each from it.
            if i % 7 != 0 {
                continue;
            }
            if let Some(w) = brute_winding(&hand, p, &mut rng) {
                assert_eq!(windings[i], (f64::from(w), 0.0), "{name}: {p:?}");
                checked += 1;
                twice += usize::from(w >= 2);
            }
            let q = [0, 1, 2].map(|k| p[k] + rng.random_range(-0.5..0.5) * pitch);
            if let Some(w) = brute_winding(&hand, q, &mut rng) {
                assert_eq!(query.inside_near(p, windings[i], q), w >= 1, "{name}: {q:?}");
            }
        }
        assert!(
            checked > 500 && twice > 0,
            "{name}: {checked} checked, {twice} inside two parts"
        );
    }
}
