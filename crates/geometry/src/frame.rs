//! Object frames: rigid motions, and the canonical frame of a point cloud (its principal axes),
//! which takes away the object's arbitrary orientation before the networks see it.

/// x ↦ R·x + t: a rotation (row-major 3×3, orthonormal, det +1) then a translation, metres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RigidMotion {
    /// R, row-major.
    pub rotation: [f64; 9],
    /// t, metres.
    pub translation: [f64; 3],
}

impl RigidMotion {
    /// The translation that moves the bounding box of `points` (metres) to be centred at the
    /// origin.
    pub fn centring(points: &[[f32; 3]]) -> Self {
        let (lo, hi) = crate::mesh::point_bounds(points);
        Self::translation([0, 1, 2].map(|k| -0.5 * (lo[k] as f64 + hi[k] as f64)))
    }

    /// The identity.
    pub fn identity() -> Self {
        RigidMotion {
            rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            translation: [0.0; 3],
        }
    }

    /// A translation only.
    pub fn translation(t: [f64; 3]) -> Self {
        RigidMotion {
            translation: t,
            ..Self::identity()
        }
    }

    /// R·p + t.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        [0, 1, 2].map(|i| r[3 * i] * p[0] + r[3 * i + 1] * p[1] + r[3 * i + 2] * p[2] + self.translation[i])
    }

    /// [`apply`](Self::apply) on an f32 point.
    pub fn apply_f32(&self, p: [f32; 3]) -> [f32; 3] {
        self.apply(p.map(f64::from)).map(|x| x as f32)
    }

    /// The motion that undoes this one: x ↦ Rᵀ·(x − t).
    pub fn inverse(&self) -> Self {
        let r = &self.rotation;
        let rt = [r[0], r[3], r[6], r[1], r[4], r[7], r[2], r[5], r[8]];
        let t = self.translation;
        let back = [0, 1, 2].map(|i| -(rt[3 * i] * t[0] + rt[3 * i + 1] * t[1] + rt[3 * i + 2] * t[2]));
        RigidMotion {
            rotation: rt,
            translation: back,
        }
    }

    /// `self` after `first`: x ↦ self(first(x)).
    pub fn after(&self, first: &RigidMotion) -> Self {
        let (a, b) = (&self.rotation, &first.rotation);
        let mut rotation = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                rotation[3 * i + j] = (0..3).map(|k| a[3 * i + k] * b[3 * k + j]).sum();
            }
        }
        RigidMotion {
            rotation,
            translation: self.apply(first.translation),
        }
    }
}

/// The four rotations that keep the axes of a frame as its axes: the identity and the half-turns
/// about x, y and z, each of which flips the sign of the other two axes. [`canonical_frame`]
/// picks the axes' signs by the points' third moments; where those are near zero (a box, a
/// cylinder, anything nearly symmetric) the pick is decided by which points were sampled, and
/// each of the four frames is as canonical as the one picked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HalfTurn {
    /// No turn.
    None,
    /// Half a turn about x: y and z change sign.
    X,
    /// Half a turn about y: x and z change sign.
    Y,
    /// Half a turn about z: x and y change sign.
    Z,
}

impl HalfTurn {
    /// All four, the identity first.
    pub const ALL: [HalfTurn; 4] = [HalfTurn::None, HalfTurn::X, HalfTurn::Y, HalfTurn::Z];

    /// The turn as a motion (a diagonal rotation, no translation).
    pub fn motion(self) -> RigidMotion {
        let [a, b, c] = match self {
            HalfTurn::None => [1.0, 1.0, 1.0],
            HalfTurn::X => [1.0, -1.0, -1.0],
            HalfTurn::Y => [-1.0, 1.0, -1.0],
            HalfTurn::Z => [-1.0, -1.0, 1.0],
        };
        RigidMotion {
            rotation: [a, 0.0, 0.0, 0.0, b, 0.0, 0.0, 0.0, c],
            translation: [0.0; 3],
        }
    }
}

/// Eigen-decomposition of a symmetric 3×3 matrix by cyclic Jacobi rotations: eigenvalues in
/// descending order and the matching unit eigenvectors (as rows).
fn symmetric_eigen(mut a: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..64 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        let diag = a[0][0].powi(2) + a[1][1].powi(2) + a[2][2].powi(2);
        if off <= 1e-30 * diag.max(1e-300) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q] == 0.0 {
                continue;
            }
            // The rotation in the (p, q) plane that zeroes a[p][q].
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for row in a.iter_mut() {
                let (akp, akq) = (row[p], row[q]);
                row[p] = c * akp - s * akq;
                row[q] = s * akp + c * akq;
            }
            #[allow(clippy::needless_range_loop)] // rows p and q change together
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in &mut v {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    // Columns of v are the eigenvectors; sort by eigenvalue, descending.
    let mut order = [0, 1, 2];
    order.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    let values = order.map(|i| a[i][i]);
    let vectors = order.map(|i| [v[0][i], v[1][i], v[2][i]]);
    (values, vectors)
}

/// The canonical frame of `points` (metres, any frame): the motion that puts their centroid
/// at the origin, their principal axes along x, y, z in order of decreasing spread, then centres
/// their bounding box at the origin (the networks' convention). The sign of the first two axes
/// makes the points' third moment along them non-negative and z = x × y, so the frame is a
/// rotation and follows the object: the canonical frame of a moved cloud gives the same
/// canonical points. Along an axis of symmetry (equal spreads, or no skew) the choice is
/// arbitrary, as it may be: the object looks the same either way.
pub fn canonical_frame(points: &[[f32; 3]]) -> RigidMotion {
    if points.is_empty() {
        return RigidMotion::identity();
    }
    let n = points.len() as f64;
    let mut mean = [0.0; 3];
    for p in points {
        for k in 0..3 {
            mean[k] += p[k] as f64 / n;
        }
    }
    let mut cov = [[0.0; 3]; 3];
    for p in points {
        let d = [0, 1, 2].map(|k| p[k] as f64 - mean[k]);
        for i in 0..3 {
            for j in 0..3 {
                cov[i][j] += d[i] * d[j] / n;
            }
        }
    }
    let (_, mut axes) = symmetric_eigen(cov);
    for axis in axes.iter_mut().take(2) {
        let skew: f64 = points
            .iter()
            .map(|p| {
                let s = (0..3).map(|k| (p[k] as f64 - mean[k]) * axis[k]).sum::<f64>();
                s * s * s
            })
            .sum();
        if skew < 0.0 {
            *axis = axis.map(|x| -x);
        }
    }
    let [x, y, _] = axes;
    let z = [
        x[1] * y[2] - x[2] * y[1],
        x[2] * y[0] - x[0] * y[2],
        x[0] * y[1] - x[1] * y[0],
    ];
    let rotation = [x[0], x[1], x[2], y[0], y[1], y[2], z[0], z[1], z[2]];
    let rotate = RigidMotion {
        rotation,
        translation: [0.0; 3],
    };
    // Centre the rotated points' bounding box.
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in points {
        let q = rotate.apply(p.map(f64::from));
        for k in 0..3 {
            lo[k] = lo[k].min(q[k]);
            hi[k] = hi[k].max(q[k]);
        }
    }
    RigidMotion {
        rotation,
        translation: [0, 1, 2].map(|k| -0.5 * (lo[k] + hi[k])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A rotation from axis-angle (Rodrigues), built independently of the code under test.
    fn rotation(axis: [f64; 3], angle: f64) -> [f64; 9] {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let [x, y, z] = axis.map(|a| a / n);
        let (s, c) = angle.sin_cos();
        let t = 1.0 - c;
        [
            c + x * x * t,
            x * y * t - z * s,
            x * z * t + y * s,
            y * x * t + z * s,
            c + y * y * t,
            y * z * t - x * s,
            z * x * t - y * s,
            z * y * t + x * s,
            c + z * z * t,
        ]
    }

    /// Points on a 12 × 6 × 3 cm box's surface, offset from the origin; with `skewed`, more of
    /// them on its +x and +y faces, so that its axes have a skew (and tilt a little).
    fn cloud(seed: u64, skewed: bool) -> Vec<[f32; 3]> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let half = [0.06, 0.03, 0.015];
        (0..4000)
            .map(|i| {
                let mut p: [f64; 3] = [0; 3].map(|_| rng.random_range(-1.0..1.0));
                let face = rng.random_range(0..3);
                p[face] = p[face].signum();
                #[allow(clippy::needless_range_loop)]
                if skewed && i % 4 < 2 {
                    p[i % 4] = 1.0;
                }
                [0, 1, 2].map(|k| (p[k] * half[k] + [0.2, -0.1, 0.05][k]) as f32)
            })
            .collect()
    }

    #[test]
    fn half_turns_are_the_axis_rotations_by_pi() {
        // Against Rodrigues' formula at angle π about each axis; each is its own inverse and
        // keeps a centred box centred.
        for (turn, axis) in [
            (HalfTurn::X, [1.0, 0.0, 0.0]),
            (HalfTurn::Y, [0.0, 1.0, 0.0]),
            (HalfTurn::Z, [0.0, 0.0, 1.0]),
        ] {
            let want = rotation(axis, std::f64::consts::PI);
            let got = turn.motion().rotation;
            for k in 0..9 {
                assert!((got[k] - want[k]).abs() < 1e-12, "{turn:?}: {got:?} vs {want:?}");
            }
            assert_eq!(turn.motion().after(&turn.motion()), RigidMotion::identity());
        }
        assert_eq!(HalfTurn::None.motion(), RigidMotion::identity());
    }

    #[test]
    fn jacobi_recovers_a_known_spectrum() {
        let r = rotation([1.0, 2.0, -0.5], 0.9);
        let d = [5.0, 1.0, 0.25];
        // A = R·diag(d)·Rᵀ.
        let a = [0, 1, 2].map(|i| [0, 1, 2].map(|j| (0..3).map(|k| r[3 * i + k] * d[k] * r[3 * j + k]).sum::<f64>()));
        let (values, vectors) = symmetric_eigen(a);
        for k in 0..3 {
            assert!((values[k] - d[k]).abs() < 1e-12, "{values:?}");
            // The k-th eigenvector is ± the k-th column of R.
            let dot: f64 = (0..3).map(|i| vectors[k][i] * r[3 * i + k]).sum();
            assert!((dot.abs() - 1.0).abs() < 1e-12, "axis {k}: {dot}");
        }
    }

    #[test]
    fn a_box_is_put_along_its_sides_longest_first_and_centred() {
        let pts = cloud(1, false);
        let f = canonical_frame(&pts);
        let moved: Vec<[f64; 3]> = pts.iter().map(|p| f.apply(p.map(f64::from))).collect();
        for k in 0..3 {
            let lo = moved.iter().map(|p| p[k]).fold(f64::INFINITY, f64::min);
            let hi = moved.iter().map(|p| p[k]).fold(f64::NEG_INFINITY, f64::max);
            let want = [0.12, 0.06, 0.03][k];
            assert!((hi - lo - want).abs() < 2e-3, "axis {k}: extent {} not {want}", hi - lo);
            assert!((hi + lo).abs() < 1e-9, "axis {k} not centred: {lo}..{hi}");
        }
        let r = f.rotation;
        let det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
            + r[2] * (r[3] * r[7] - r[4] * r[6]);
        assert!((det - 1.0).abs() < 1e-12, "det {det}");
    }

    #[test]
    fn a_moved_object_has_the_same_canonical_points() {
        let pts = cloud(2, true);
        let motion = RigidMotion {
            rotation: rotation([0.3, -1.0, 0.7], 2.4),
            translation: [0.5, -0.3, 0.1],
        };
        let moved: Vec<[f32; 3]> = pts.iter().map(|p| motion.apply_f32(*p)).collect();
        let (a, b) = (canonical_frame(&pts), canonical_frame(&moved));
        for (p, q) in pts.iter().zip(&moved) {
            let (x, y) = (a.apply(p.map(f64::from)), b.apply(q.map(f64::from)));
            for k in 0..3 {
                assert!((x[k] - y[k]).abs() < 1e-5, "{x:?} vs {y:?}");
            }
        }
    }

    #[test]
    fn inverse_and_composition_undo_and_chain() {
        let m = RigidMotion {
            rotation: rotation([1.0, 1.0, 0.0], 1.1),
            translation: [0.1, 0.2, -0.3],
        };
        let n = RigidMotion {
            rotation: rotation([0.0, 0.2, 1.0], -0.4),
            translation: [-0.05, 0.0, 0.02],
        };
        let p = [0.03, -0.07, 0.11];
        let back = m.inverse().apply(m.apply(p));
        let chained = n.after(&m).apply(p);
        let step = n.apply(m.apply(p));
        for k in 0..3 {
            assert!((back[k] - p[k]).abs() < 1e-15);
            assert!((chained[k] - step[k]).abs() < 1e-15);
        }
    }
}
