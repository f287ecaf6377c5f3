//! The geometry and metrics on real household meshes (`tests/fixtures/objects`): an open mug, a
//! can whose wall and caps are separate parts, and a closed lemon. Checked against closed forms
//! and brute-force computations written here. Also the bundled real sets (`data/objects`,
//! `data/objects2`) against their manifests.

use std::path::Path;

use grasptta_geometry::io::read_mesh;
use grasptta_geometry::query::{InsideTest, MeshQuery};
use grasptta_geometry::shapes::{cuboid, uv_sphere};
use grasptta_geometry::winding::{winding_number, WindingTree};
use grasptta_geometry::Mesh;
use grasptta_metrics::{MetricsConfig, ObjectContext};
use rand::{Rng, SeedableRng};

fn object(name: &str) -> Mesh {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("fixtures/objects/{name}.obj"));
    read_mesh(&path).unwrap()
}

/// Uniform points in the mesh's bounding box grown by 30 % on each side.
fn points_around(mesh: &Mesh, n: usize, seed: u64) -> Vec<[f32; 3]> {
    let (lo, hi) = mesh.bounds();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            [0, 1, 2].map(|k| {
                let pad = 0.3 * (hi[k] - lo[k]);
                rng.random_range(lo[k] - pad..hi[k] + pad)
            })
        })
        .collect()
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Distance from `p` to triangle abc by its Voronoi regions (Ericson, Real-Time Collision
/// Detection § 5.1.5).
fn triangle_distance(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> f64 {
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    let at = |q: [f64; 3]| dot(sub(p, q), sub(p, q)).sqrt();
    let lerp = |u: [f64; 3], v: [f64; 3], t: f64| [0, 1, 2].map(|k| u[k] + t * (v[k] - u[k]));
    if d1 <= 0.0 && d2 <= 0.0 {
        return at(a);
    }
    let bp = sub(p, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return at(b);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return at(lerp(a, b, d1 / (d1 - d3)));
    }
    let cp = sub(p, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return at(c);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return at(lerp(a, c, d2 / (d2 - d6)));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        return at(lerp(b, c, (d4 - d3) / ((d4 - d3) + (d5 - d6))));
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    at([0, 1, 2].map(|k| a[k] + ab[k] * v + ac[k] * w))
}

/// Distance from `p` to the nearest triangle of `mesh`, every triangle tried.
fn brute_distance(mesh: &Mesh, p: [f32; 3]) -> f64 {
    let p = p.map(f64::from);
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize].map(f64::from));
            triangle_distance(p, a, b, c)
        })
        .fold(f64::MAX, f64::min)
}

#[test]
fn the_winding_tree_agrees_with_the_exact_sum_on_open_and_split_meshes() {
    for name in ["pybullet_mug", "soda_can"] {
        let mesh = object(name);
        let tree = WindingTree::new(&mesh);
        for p in points_around(&mesh, 1500, 1) {
            let exact = winding_number(&mesh, p);
            let fast = tree.winding_number(p);
            assert!((fast - exact).abs() < 0.02, "{name} at {p:?}: {fast} vs {exact}");
            if (exact - 0.5).abs() > 0.02 {
                assert_eq!(tree.is_inside(p), exact >= 0.5, "{name} at {p:?}");
            }
        }
    }
}

#[test]
fn the_split_can_is_solid_inside_its_cylinder() {
    // A 5 cm × 8 cm can (radius 2.5 cm, z in ±4 cm) whose lid is recessed to z ≈ 3 cm.
    let can = object("soda_can");
    let q = MeshQuery::new(&can).unwrap();
    assert_eq!(q.inside_test(), InsideTest::WindingNumber);
    let (mut inside, mut outside) = (0, 0);
    for p in points_around(&can, 3000, 2) {
        let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
        if r < 0.023 && p[2] > -0.033 && p[2] < 0.028 {
            assert!(q.is_inside(p), "{p:?} is inside the can");
            inside += 1;
        } else if r > 0.027 || p[2].abs() > 0.042 {
            assert!(!q.is_inside(p), "{p:?} is outside the can");
            outside += 1;
        }
    }
    assert!(inside > 100 && outside > 1000, "{inside} {outside}");
}

#[test]
fn exact_and_winding_inside_tests_agree_on_the_closed_lemon() {
    let lemon = object("lemon");
    let q = MeshQuery::new(&lemon).unwrap();
    assert_eq!(q.inside_test(), InsideTest::PseudoNormal);
    let mut tested = 0;
    for p in points_around(&lemon, 2000, 3) {
        if brute_distance(&lemon, p) > 1e-3 {
            assert_eq!(q.is_inside(p), winding_number(&lemon, p) >= 0.5, "{p:?}");
            tested += 1;
        }
    }
    assert!(tested > 1500);
}

#[test]
fn metrics_on_the_open_mug_match_brute_force_and_its_physics() {
    let mug = object("pybullet_mug");
    let ctx = ObjectContext::new(&mug, MetricsConfig::default()).unwrap();
    // A 1.5 cm sphere pressed 3 mm into the side of the body (axis z through (0, −1.98 cm),
    // outer radius 4.1 cm, wall 8.4 mm thick).
    let hand = uv_sphere([0.041 + 0.015 - 0.003, -0.0198, 0.0], 0.015, 16, 32);
    let m = ctx.evaluate(&hand, None).unwrap();
    let depth_cm = 100.0
        * hand
            .vertices
            .iter()
            .filter(|&&v| winding_number(&mug, v) >= 0.5)
            .map(|&v| brute_distance(&mug, v))
            .fold(0.0, f64::max);
    assert!(
        (depth_cm - 0.3).abs() < 0.02,
        "the sphere penetrates 3 mm: {depth_cm} cm"
    );
    assert!(
        (m.penetration_depth_cm - depth_cm).abs() < 1e-4,
        "{} vs brute force {depth_cm}",
        m.penetration_depth_cm
    );
    assert!(m.contact && m.penetration_volume_cm3.solid > 0.0, "{m:?}");

    // Nothing holds it: it falls by the semi-implicit Euler sum (decomposition of an open mesh).
    let far = cuboid([1.0; 3], [1.1; 3]);
    let c = &ctx.config().simulation;
    let n = c.steps as f64;
    let euler = 100.0 * c.gravity_m_s2 as f64 * (c.dt as f64).powi(2) * n * (n + 1.0) / 2.0;
    let fall = ctx.evaluate(&far, None).unwrap().simulation_displacement_cm;
    assert!((fall - euler).abs() < 0.01, "{fall} vs {euler}");
    // Standing on a fixed floor 0.5 mm below its base (z = −5 cm), it stays.
    let floor = cuboid([-0.1, -0.1, -0.07], [0.1, 0.1, -0.0505]);
    let stand = ctx.evaluate(&floor, None).unwrap().simulation_displacement_cm;
    assert!(stand < 0.1, "{stand} cm");
}

/// The origin-anchored surface grid counts exactly the voxels of the reference's voxeliser
/// (trimesh 3.9's `voxelized`, tests/fixtures/voxels/make_fixture.py), at two pitches and two
/// placements; the bounding-box grid does not move with the object.
#[test]
fn the_origin_surface_grid_is_the_reference_voxelisers() {
    use grasptta_geometry::voxels::{surface, SurfaceGrid};
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/voxels/trimesh_voxels.json");
    let fixture: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let mut moved_counts = Vec::new();
    for c in fixture["counts"].as_array().unwrap() {
        let mut mesh = object(c["object"].as_str().unwrap());
        let shift: Vec<f64> = serde_json::from_value(c["shift_m"].clone()).unwrap();
        for v in &mut mesh.vertices {
            for k in 0..3 {
                v[k] = (v[k] as f64 + shift[k]) as f32;
            }
        }
        let pitch = c["pitch_m"].as_f64().unwrap() as f32;
        let expected = c["voxels"].as_u64().unwrap() as usize;
        assert_eq!(
            surface(&mesh, pitch, SurfaceGrid::Origin).centres.len(),
            expected,
            "{c}"
        );
        moved_counts.push(surface(&mesh, pitch, SurfaceGrid::BoundingBox).centres.len());
    }
    // Fixture rows come in (unmoved, moved) pairs.
    for pair in moved_counts.chunks(2) {
        assert_eq!(pair[0], pair[1]);
    }
}

/// On open meshes the winding number also changes through the holes; carried along a lattice
/// (crossings plus the open edges' bound) it still gives the exact sum's inside test, and the
/// depth and solid grid that use it match a test per point.
#[test]
fn winding_numbers_carried_along_a_lattice_of_an_open_mesh_are_exact() {
    for name in ["pybullet_mug", "soda_can"] {
        let mesh = object(name);
        let q = MeshQuery::new(&mesh).unwrap();
        assert_eq!(q.inside_test(), InsideTest::WindingNumber);
        let (lo, hi) = mesh.bounds();
        let pitch = 0.0037;
        let dims = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / pitch) as usize + 3);
        let index = |i: usize, j: usize, k: usize| i + dims[0] * (j + dims[1] * k);
        let (mut points, mut pairs) = (Vec::new(), Vec::new());
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    points.push([i, j, k].map(|n| n as f32 * pitch - pitch));
                    let p = points.last_mut().unwrap();
                    for a in 0..3 {
                        p[a] += lo[a];
                    }
                    for (di, dj, dk) in [(1, 0, 0), (0, 1, 0), (0, 0, 1)] {
                        if i + di < dims[0] && j + dj < dims[1] && k + dk < dims[2] {
                            pairs.push((index(i, j, k), index(i + di, j + dj, k + dk)));
                        }
                    }
                }
            }
        }
        let carried = q.windings_along(&points, &pairs).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let mut checked = 0;
        for (p, (w, bound)) in points.iter().zip(&carried) {
            let exact = winding_number(&mesh, *p);
            assert!(
                (w - exact).abs() <= bound + 1e-9,
                "{name} {p:?}: {w} ± {bound} vs {exact}"
            );
            assert_eq!(*w >= 0.5, exact >= 0.5, "{name} {p:?}");
            // A point nearby from this one.
            let r = [0, 1, 2].map(|k| p[k] + rng.random_range(-0.5..0.5) * pitch);
            assert_eq!(
                q.inside_near(*p, (*w, *bound), r),
                winding_number(&mesh, r) >= 0.5,
                "{name} {r:?}"
            );
            checked += 1;
        }
        assert!(checked > 1000, "{checked}");
    }
}

/// The bundled real meshes (`data/objects`, `data/objects2`, and the benchmark set `data/hard`)
/// are the ones their `manifest.tsv` describes: every mesh listed and every listed mesh there,
/// each with the manifest's triangle count, boundary edges and bounding-box size (metres),
/// centred at its bounding box's centre.
#[test]
fn the_bundled_real_meshes_match_their_manifests() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data");
    for (set, ext) in [("objects", "obj"), ("objects2", "obj"), ("hard", "ply")] {
        let dir = root.join(set);
        let manifest = std::fs::read_to_string(dir.join("manifest.tsv")).unwrap();
        let mut lines = manifest.lines();
        let head: Vec<&str> = lines.next().unwrap().split('\t').collect();
        let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
        let mut listed: Vec<String> = Vec::new();
        for line in lines {
            let f: Vec<&str> = line.split('\t').collect();
            let name = f[col("name")];
            let mesh = read_mesh(&dir.join(format!("{name}.{ext}"))).unwrap();
            assert_eq!(
                mesh.triangles.len(),
                f[col("triangles")].parse::<usize>().unwrap(),
                "{set}/{name}"
            );
            if let Some(c) = head.iter().position(|h| *h == "boundary_edges") {
                assert_eq!(
                    grasptta_geometry::topology::edge_report(&mesh).boundary_edges,
                    f[c].parse::<usize>().unwrap(),
                    "{set}/{name}: boundary edges"
                );
            }
            let (lo, hi) = mesh.bounds();
            for (k, size) in ["dx", "dy", "dz"].iter().enumerate() {
                let want: f32 = f[col(size)].parse().unwrap();
                // The manifest rounds to 0.1 mm.
                assert!(
                    (hi[k] - lo[k] - want).abs() < 6e-5,
                    "{set}/{name} {size}: {} vs {want}",
                    hi[k] - lo[k]
                );
                assert!((hi[k] + lo[k]).abs() < 4e-6, "{set}/{name} is not centred on axis {k}");
            }
            listed.push(name.to_string());
        }
        let mut files: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| {
                let p = e.unwrap().path();
                (p.extension()? == ext).then(|| p.file_stem().unwrap().to_string_lossy().into_owned())
            })
            .collect();
        files.sort();
        listed.sort();
        assert_eq!(files, listed, "{set}: meshes against the manifest");
    }
}
