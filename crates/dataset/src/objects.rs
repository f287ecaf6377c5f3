//! Procedural objects sized for one hand: ten seeded families of closed meshes in metres, each
//! with random proportions, bevels and a random orientation, centred at the origin.
//!
//! Most families are surfaces of revolution of a profile that starts and ends on the axis (so
//! the mesh closes at two poles): cylinders, ellipsoids, capsules, cone frustums, bottles and
//! bowls (whose profile runs up the outside, over a rounded rim and down the inside). Boxes are
//! rounded boxes; rings are tori; blobs are spheres with a smooth random radius. A mug is a
//! deep bowl with a tube handle whose ends sink 3 mm into the wall: two closed parts that
//! intersect, as real mug meshes are. Every other family is one closed 2-manifold.

use std::f32::consts::PI;

use grasptta_geometry::Mesh;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The object families.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    /// Rounded boxes (bevel 2–10 mm).
    Box,
    /// Cylinders with rounded edges.
    Cylinder,
    /// Spheres and ellipsoids.
    Ellipsoid,
    /// Capsules (cylinders with hemispherical ends).
    Capsule,
    /// Cone frustums with rounded edges.
    Frustum,
    /// Bottles: body, shoulder, neck and cap.
    Bottle,
    /// Mugs: a deep cup with a handle.
    Mug,
    /// Bowls: wide, shallow, with a rim.
    Bowl,
    /// Rings (tori), possibly with an elliptical section.
    Torus,
    /// Irregular blobs: spheres with a smooth random radius.
    Blob,
}

/// Every family, in a fixed order.
pub const FAMILIES: [Family; 10] = [
    Family::Box,
    Family::Cylinder,
    Family::Ellipsoid,
    Family::Capsule,
    Family::Frustum,
    Family::Bottle,
    Family::Mug,
    Family::Bowl,
    Family::Torus,
    Family::Blob,
];

/// The family held out of training and validation as an out-of-domain test: rings, the only
/// genus-1 shape, which no other family resembles.
pub const HELD_OUT: Family = Family::Torus;

impl Family {
    /// Its name in manifests and file names.
    pub fn name(self) -> &'static str {
        match self {
            Family::Box => "box",
            Family::Cylinder => "cylinder",
            Family::Ellipsoid => "ellipsoid",
            Family::Capsule => "capsule",
            Family::Frustum => "frustum",
            Family::Bottle => "bottle",
            Family::Mug => "mug",
            Family::Bowl => "bowl",
            Family::Torus => "torus",
            Family::Blob => "blob",
        }
    }
}

/// Which part of a data set an object belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Training (80 % of the instances of the in-domain families).
    Train,
    /// Validation (10 %).
    Val,
    /// In-domain test (10 %).
    Test,
    /// Every instance of the held-out family ([`HELD_OUT`]).
    OutOfDomain,
}

/// The split of instance `seed` of `family`: fixed by the pair (a hash of it), so growing a set
/// never moves an object to another split.
pub fn split(family: Family, seed: u64) -> Split {
    if family == HELD_OUT {
        return Split::OutOfDomain;
    }
    // SplitMix64 of the pair, then its last decimal digit.
    let mut z = seed ^ ((family as u64) << 56);
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    match (z ^ (z >> 31)) % 10 {
        0 => Split::Test,
        1 => Split::Val,
        _ => Split::Train,
    }
}

/// Segments around the axis of revolved shapes.
const SEGMENTS: usize = 48;

/// Revolves `profile` (radius, height) about z. The first and last points must lie on the axis
/// (radius 0): they become the two poles. Triangles are made outward whichever way the profile
/// runs.
pub fn revolve(profile: &[(f32, f32)], segments: usize) -> Mesh {
    let inner = &profile[1..profile.len() - 1];
    let mut vertices = vec![[0.0, 0.0, profile[0].1]];
    for &(r, z) in inner {
        for s in 0..segments {
            let phi = 2.0 * PI * s as f32 / segments as f32;
            vertices.push([r * phi.cos(), r * phi.sin(), z]);
        }
    }
    let top = vertices.len() as u32;
    vertices.push([0.0, 0.0, profile[profile.len() - 1].1]);
    let ring = |i: usize, s: usize| (1 + i * segments + s % segments) as u32;
    let mut triangles = Vec::new();
    for s in 0..segments {
        triangles.push([0, ring(0, s + 1), ring(0, s)]);
        for i in 0..inner.len() - 1 {
            let (a, b, c, d) = (ring(i, s), ring(i, s + 1), ring(i + 1, s), ring(i + 1, s + 1));
            triangles.push([a, b, d]);
            triangles.push([a, d, c]);
        }
        let last = inner.len() - 1;
        triangles.push([top, ring(last, s), ring(last, s + 1)]);
    }
    outward(Mesh { vertices, triangles })
}

/// Flips every triangle when the mesh encloses negative volume.
fn outward(mut mesh: Mesh) -> Mesh {
    if mesh.signed_volume() < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
    mesh
}

/// A quarter circle of radius `r` about (cr, cz) from angle `a0` to `a1` (radians), `n` points
/// after the start.
fn arc(cr: f32, cz: f32, r: f32, a0: f32, a1: f32, n: usize) -> impl Iterator<Item = (f32, f32)> {
    (1..=n).map(move |i| {
        let a = a0 + (a1 - a0) * i as f32 / n as f32;
        (cr + r * a.cos(), cz + r * a.sin())
    })
}

/// Profile of a rounded-edge frustum: bottom radius `r0`, top radius `r1`, height `h`, bevel `b`.
fn frustum_profile(r0: f32, r1: f32, h: f32, b: f32) -> Vec<(f32, f32)> {
    // The side's outward normal tilts up by this angle when the top is narrower.
    let slope = ((r0 - r1) / h).atan();
    let mut p = vec![(0.0, 0.0)];
    p.push((r0 - b, 0.0));
    p.extend(arc(r0 - b, b, b, -PI / 2.0, slope, 4));
    p.extend(arc(r1 - b, h - b, b, slope, PI / 2.0, 4));
    p.push((0.0, h));
    p
}

fn rounded_box(half: [f32; 3], bevel: f32, n: usize) -> Mesh {
    // A subdivided cube, each vertex moved to the rounded box: the nearest point of the inner
    // box plus the bevel along the direction to it.
    let mut vertices: Vec<[f32; 3]> = Vec::new();
    let mut index = std::collections::HashMap::new();
    let mut id = |g: [i32; 3], vertices: &mut Vec<[f32; 3]>| -> u32 {
        *index.entry(g).or_insert_with(|| {
            let u = g.map(|x| 2.0 * x as f32 / n as f32 - 1.0);
            let p = [0, 1, 2].map(|k| u[k] * half[k]);
            let c = [0, 1, 2].map(|k| p[k].clamp(-(half[k] - bevel), half[k] - bevel));
            let d = [0, 1, 2].map(|k| p[k] - c[k]);
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
            vertices.push([0, 1, 2].map(|k| c[k] + bevel * d[k] / len));
            (vertices.len() - 1) as u32
        })
    };
    let n_i = n as i32;
    let mut triangles = Vec::new();
    for axis in 0..3 {
        for side in [0, n_i] {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            for i in 0..n_i {
                for j in 0..n_i {
                    let at = |di: i32, dj: i32| {
                        let mut g = [0; 3];
                        g[axis] = side;
                        g[a] = i + di;
                        g[b] = j + dj;
                        g
                    };
                    let q = [at(0, 0), at(1, 0), at(1, 1), at(0, 1)].map(|g| id(g, &mut vertices));
                    let t = if side == 0 {
                        [[q[0], q[2], q[1]], [q[0], q[3], q[2]]]
                    } else {
                        [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
                    };
                    triangles.extend(t);
                }
            }
        }
    }
    outward(Mesh { vertices, triangles })
}

/// A torus about z: ring radius `big`, section half-widths `a` (radial) and `b` (along z).
fn torus(big: f32, a: f32, b: f32, around: usize, section: usize) -> Mesh {
    let mut vertices = Vec::new();
    for i in 0..around {
        let phi = 2.0 * PI * i as f32 / around as f32;
        for j in 0..section {
            let theta = 2.0 * PI * j as f32 / section as f32;
            let r = big + a * theta.cos();
            vertices.push([r * phi.cos(), r * phi.sin(), b * theta.sin()]);
        }
    }
    let at = |i: usize, j: usize| ((i % around) * section + j % section) as u32;
    let mut triangles = Vec::new();
    for i in 0..around {
        for j in 0..section {
            triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    outward(Mesh { vertices, triangles })
}

/// A tube of radius `r` along the arc of radius `big` in the xz-plane about (cx, 0, cz), from
/// angle `a0` to `a1`, closed by flat caps.
fn handle(cx: f32, cz: f32, big: f32, r: f32, a0: f32, a1: f32) -> Mesh {
    let (steps, section) = (24, 16);
    let mut vertices = Vec::new();
    for i in 0..=steps {
        let t = a0 + (a1 - a0) * i as f32 / steps as f32;
        let (centre, radial) = ([cx + big * t.cos(), 0.0, cz + big * t.sin()], [t.cos(), 0.0, t.sin()]);
        for j in 0..section {
            let th = 2.0 * PI * j as f32 / section as f32;
            let (c, s) = (th.cos(), th.sin());
            vertices.push([0, 1, 2].map(|k| centre[k] + r * (c * radial[k] + s * [0.0, 1.0, 0.0][k])));
        }
    }
    let at = |i: usize, j: usize| (i * section + j % section) as u32;
    let mut triangles = Vec::new();
    for i in 0..steps {
        for j in 0..section {
            triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    for (i, flip) in [(0, true), (steps, false)] {
        let centre = (0..section).fold([0.0f32; 3], |acc, j| {
            let v = vertices[at(i, j) as usize];
            [0, 1, 2].map(|k| acc[k] + v[k] / section as f32)
        });
        let c = vertices.len() as u32;
        vertices.push(centre);
        for j in 0..section {
            let t = [c, at(i, j), at(i, j + 1)];
            triangles.push(if flip { t } else { [t[0], t[2], t[1]] });
        }
    }
    // The caps and the tube agree in orientation; make the whole outward.
    outward(Mesh { vertices, triangles })
}

fn blob(rng: &mut ChaCha8Rng, radius: f32) -> Mesh {
    let mut mesh = grasptta_geometry::shapes::uv_sphere([0.0; 3], 1.0, 24, 48);
    // A few random smooth lobes: r(d) = radius · (1 + Σ aₖ cos(fₖ · d·uₖ + φₖ)), |Σ aₖ| < 0.8,
    // so the radius stays positive and the surface star-shaped (it cannot cross itself).
    let lobes: Vec<([f32; 3], f32, f32, f32)> = (0..5)
        .map(|_| {
            let u = random_unit(rng);
            (
                u,
                rng.random_range(1.5..3.5),
                rng.random_range(-0.16..0.16),
                rng.random_range(0.0..2.0 * PI),
            )
        })
        .collect();
    for v in &mut mesh.vertices {
        let d = *v;
        let f: f32 = lobes
            .iter()
            .map(|&(u, freq, amp, phase)| amp * (freq * (d[0] * u[0] + d[1] * u[1] + d[2] * u[2]) + phase).cos())
            .sum();
        *v = d.map(|x| x * radius * (1.0 + f));
    }
    outward(mesh)
}

fn random_unit(rng: &mut ChaCha8Rng) -> [f32; 3] {
    loop {
        let v: [f32; 3] = [0; 3].map(|_| rng.random_range(-1.0..1.0));
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if (0.1..=1.0).contains(&n) {
            return v.map(|x| x / n);
        }
    }
}

/// A uniformly random rotation (a random unit quaternion) as a row-major matrix.
fn random_rotation(rng: &mut ChaCha8Rng) -> [[f32; 3]; 3] {
    let q: [f32; 4] = loop {
        let q: [f32; 4] = [0; 4].map(|_| rng.random_range(-1.0..1.0));
        let n = q.iter().map(|x| x * x).sum::<f32>().sqrt();
        if (0.1..=1.0).contains(&n) {
            break q.map(|x| x / n);
        }
    };
    let [w, x, y, z] = q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Applies `rot`, then moves the bounding-box centre to the origin.
fn place(mut mesh: Mesh, rot: [[f32; 3]; 3]) -> Mesh {
    for v in &mut mesh.vertices {
        let p = *v;
        *v = [0, 1, 2].map(|r| rot[r][0] * p[0] + rot[r][1] * p[1] + rot[r][2] * p[2]);
    }
    let (lo, hi) = mesh.bounds();
    let c = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
    for v in &mut mesh.vertices {
        *v = [0, 1, 2].map(|k| v[k] - c[k]);
    }
    mesh
}

/// Appends `b`'s vertices and triangles to `a` (separate parts of one object).
fn join(mut a: Mesh, b: &Mesh) -> Mesh {
    let off = a.vertices.len() as u32;
    a.vertices.extend(&b.vertices);
    a.triangles.extend(b.triangles.iter().map(|t| t.map(|i| i + off)));
    a
}

/// Profile of a mug (straight walls) or a bowl (flaring walls): up the outside from the base,
/// over a round rim, down the inside to the inner bottom `wall` above the base.
fn cup_profile(r: f32, h: f32, base: f32, wall: f32, flare: bool) -> Vec<(f32, f32)> {
    let lip = 0.5 * wall;
    let radius = |t: f32| if flare { base + (r - base) * t.sqrt() } else { r };
    // A straight wall starts with a chamfer at the base's edge.
    let mut p = if flare {
        vec![(0.0, 0.0), (base, 0.0)]
    } else {
        vec![(0.0, 0.0), (r - wall, 0.0), (r, wall)]
    };
    p.extend((1..=8).map(|i| {
        let t = i as f32 / 8.0;
        (radius(t), (h - lip) * t)
    }));
    p.extend(arc(r - lip, h - lip, lip, 0.0, PI, 6));
    // The inside: each outer point moved in by the wall (inside the outer surface, since the
    // outer radius grows with height) and up to the inner bottom.
    p.extend((0..8).rev().map(|i| {
        let t = i as f32 / 8.0;
        (radius(t) - wall, wall + (h - lip - wall) * t)
    }));
    p.push((0.0, wall));
    p
}

fn range(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    rng.random_range(lo..hi)
}

/// One object of `family` from `seed`: a closed mesh, metres, centred at the origin, randomly
/// oriented. The same (family, seed) always gives the same mesh.
pub fn generate(family: Family, seed: u64) -> Mesh {
    let rng = &mut ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15u64.wrapping_mul(family as u64 + 1));
    let mesh = match family {
        Family::Box => {
            let half = [range(rng, 0.015, 0.09), range(rng, 0.015, 0.06), range(rng, 0.01, 0.04)];
            let bevel = range(rng, 0.002, 0.01).min(0.8 * half[2]);
            rounded_box(half, bevel, 12)
        }
        Family::Cylinder => {
            let (r, h) = (range(rng, 0.015, 0.05), range(rng, 0.03, 0.22));
            let bevel = range(rng, 0.002, 0.008).min(0.4 * r);
            revolve(&frustum_profile(r, r, h, bevel), SEGMENTS)
        }
        Family::Ellipsoid => {
            let r = range(rng, 0.02, 0.06);
            let scale = [r, r * range(rng, 0.6, 1.0), r * range(rng, 0.5, 1.6)];
            let mut m = grasptta_geometry::shapes::uv_sphere([0.0; 3], 1.0, 24, 48);
            for v in &mut m.vertices {
                *v = [0, 1, 2].map(|k| v[k] * scale[k]);
            }
            m
        }
        Family::Capsule => {
            let (r, len) = (range(rng, 0.01, 0.035), range(rng, 0.02, 0.16));
            let mut p = vec![(0.0, -r)];
            p.extend(arc(0.0, 0.0, r, -PI / 2.0, 0.0, 8));
            p.extend(arc(0.0, len, r, 0.0, PI / 2.0, 8));
            revolve(&p, SEGMENTS)
        }
        Family::Frustum => {
            let (r0, h) = (range(rng, 0.02, 0.06), range(rng, 0.04, 0.16));
            let r1 = r0 * range(rng, 0.3, 0.8);
            let bevel = range(rng, 0.002, 0.006).min(0.4 * r1);
            revolve(&frustum_profile(r0, r1, h, bevel), SEGMENTS)
        }
        Family::Bottle => {
            let (r, h) = (range(rng, 0.025, 0.045), range(rng, 0.12, 0.24));
            let (neck_r, neck_h) = (r * range(rng, 0.3, 0.45), h * range(rng, 0.12, 0.2));
            let body_h = h * range(rng, 0.5, 0.65);
            let b = 0.005f32.min(0.3 * r);
            let mut p = vec![(0.0, 0.0), (r - b, 0.0)];
            p.extend(arc(r - b, b, b, -PI / 2.0, 0.0, 4));
            p.push((r, body_h));
            // Shoulder: a smooth S from the body to the neck.
            let top = h - neck_h;
            p.extend((1..=8).map(|i| {
                let t = i as f32 / 8.0;
                let s = 0.5 - 0.5 * (PI * t).cos();
                (r + (neck_r - r) * s, body_h + (top - body_h) * t)
            }));
            p.extend([(neck_r, h - 0.003), (neck_r * 0.8, h), (0.0, h)]);
            revolve(&p, SEGMENTS)
        }
        Family::Mug => {
            let (r, h, wall) = (
                range(rng, 0.03, 0.045),
                range(rng, 0.07, 0.12),
                range(rng, 0.004, 0.007),
            );
            let cup = revolve(&cup_profile(r, h, r, wall, false), SEGMENTS);
            // The handle: a tube along an arc on the +x side whose ends sit in the middle of
            // the wall, at ±70° about the arc's centre.
            let (tube, big) = (range(rng, 0.6, 0.9) * wall, range(rng, 0.22, 0.32) * h);
            let end = 70f32.to_radians();
            let cx = r - 0.5 * wall - big * end.cos();
            join(cup, &handle(cx, 0.5 * h, big, tube, -end, end))
        }
        Family::Bowl => {
            let (r, h, wall) = (range(rng, 0.05, 0.09), range(rng, 0.03, 0.07), range(rng, 0.003, 0.006));
            let base = r * range(rng, 0.4, 0.6);
            revolve(&cup_profile(r, h, base, wall, true), SEGMENTS)
        }
        Family::Torus => {
            let big = range(rng, 0.02, 0.06);
            let a = big * range(rng, 0.2, 0.45);
            let b = a * range(rng, 0.6, 1.3);
            torus(big, a, b, 48, 16)
        }
        Family::Blob => {
            let r = range(rng, 0.02, 0.06);
            blob(rng, r)
        }
    };
    place(mesh, random_rotation(rng))
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasptta_geometry::intersect::self_intersections;
    use grasptta_geometry::topology::edge_report;

    #[test]
    fn every_family_is_closed_hand_sized_and_deterministic() {
        for family in FAMILIES {
            for seed in 0..6 {
                let m = generate(family, seed);
                let report = edge_report(&m);
                assert!(report.is_watertight(), "{family:?} {seed}: {report:?}");
                assert!(m.signed_volume() > 0.0, "{family:?} {seed}: inside out");
                let extent = m.extent();
                let largest = extent.iter().fold(0f32, |a, &b| a.max(b));
                assert!((0.03..=0.25).contains(&largest), "{family:?} {seed}: {extent:?}");
                let (lo, hi) = m.bounds();
                assert!((0..3).all(|k| (lo[k] + hi[k]).abs() < 1e-5), "{family:?} centred");
                assert_eq!(m, generate(family, seed), "{family:?} {seed} repeats");
            }
            assert_ne!(
                generate(family, 0),
                generate(family, 1),
                "{family:?} varies with the seed"
            );
        }
    }

    #[test]
    fn surfaces_do_not_cross_themselves_except_the_mugs_handle_joint() {
        for family in FAMILIES {
            for seed in 0..3 {
                let m = generate(family, seed);
                let crossings = self_intersections(&m, 1e-9);
                if family == Family::Mug {
                    // The handle's ends sink into the wall: crossings, all between the parts.
                    assert!(!crossings.is_empty());
                } else {
                    assert!(crossings.is_empty(), "{family:?} {seed}: {} crossings", crossings.len());
                }
            }
        }
    }

    #[test]
    fn splits_are_80_10_10_and_the_held_out_family_is_out_of_domain() {
        for family in FAMILIES {
            let counts = (0..2000).fold([0usize; 4], |mut c, seed| {
                c[split(family, seed) as usize] += 1;
                c
            });
            if family == HELD_OUT {
                assert_eq!(counts, [0, 0, 0, 2000]);
            } else {
                // Binomial standard deviations: 18 for 80 %, 13 for 10 % of 2000.
                assert!((counts[0] as i64 - 1600).abs() < 80, "{family:?} {counts:?}");
                assert!((counts[1] as i64 - 200).abs() < 60 && (counts[2] as i64 - 200).abs() < 60);
                assert_eq!(counts[3], 0);
            }
        }
    }

    #[test]
    fn revolving_a_square_profile_gives_a_cylinder_of_the_closed_form_volume() {
        // Profile of a cylinder r = 3 cm, h = 5 cm; with 400 segments the inscribed polygon's
        // area is within 0.005 % of πr².
        let m = revolve(&[(0.0, 0.0), (0.03, 0.0), (0.03, 0.05), (0.0, 0.05)], 400);
        let exact = std::f64::consts::PI * 0.03f64.powi(2) * 0.05;
        assert!((m.signed_volume() / exact - 1.0).abs() < 1e-4, "{}", m.signed_volume());
        // Running the profile the other way still gives an outward mesh.
        let r = revolve(&[(0.0, 0.05), (0.03, 0.05), (0.03, 0.0), (0.0, 0.0)], 400);
        assert!((r.signed_volume() / exact - 1.0).abs() < 1e-4);
    }

    #[test]
    fn a_torus_has_the_closed_form_volume_and_genus_one() {
        let (big, a, b) = (0.04f32, 0.01f32, 0.015f32);
        let m = torus(big, a, b, 400, 200);
        // Volume of an elliptical-section torus: 2π R · π a b.
        let exact = 2.0 * std::f64::consts::PI * big as f64 * std::f64::consts::PI * a as f64 * b as f64;
        assert!(
            (m.signed_volume() / exact - 1.0).abs() < 1e-3,
            "{} vs {exact}",
            m.signed_volume()
        );
        let e = edge_report(&m);
        // Euler characteristic V − E + F = 0 for genus one.
        assert_eq!(m.vertices.len() as i64 - e.edges as i64 + m.triangles.len() as i64, 0);
    }
}
