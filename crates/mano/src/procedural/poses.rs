//! Hand postures in anatomical terms, their conversion to MANO axis-angle for the procedural
//! hand, the grasp-posture distribution behind its PCA pose space, and named poses.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::anatomy::{Digit, DIGIT_JOINTS, THUMB};
use super::vec3::*;
use crate::model::HAND_POSE_DIM;
use crate::rodrigues::{axis_angle_to_matrix, mat3_mul, matrix_to_axis_angle};

/// One finger's angles, degrees: MCP flexion and spread (away from the middle finger), PIP and
/// DIP flexion. Flexion is positive towards the palm.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FingerAngles {
    /// MCP flexion.
    pub mcp: f64,
    /// MCP abduction away from the middle finger.
    pub spread: f64,
    /// PIP flexion.
    pub pip: f64,
    /// DIP flexion.
    pub dip: f64,
}

/// The thumb's angles, degrees: CMC flexion (across the palm) and palmar abduction (out of
/// the palm's plane), MCP and IP flexion.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ThumbAngles {
    /// CMC flexion across the palm.
    pub cmc_flex: f64,
    /// CMC palmar abduction.
    pub cmc_abd: f64,
    /// MCP flexion.
    pub mcp: f64,
    /// IP flexion.
    pub ip: f64,
}

/// A whole-hand posture: the four fingers (index, middle, ring, little) and the thumb.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Posture {
    /// Index, middle, ring, little.
    pub fingers: [FingerAngles; 4],
    /// Thumb.
    pub thumb: ThumbAngles,
}

/// Ranges of motion, degrees (docs/method.md "Hand anatomy"): (min, max).
pub const MCP_RANGE: (f64, f64) = (-20.0, 90.0);
/// MCP abduction range.
pub const SPREAD_RANGE: (f64, f64) = (-20.0, 20.0);
/// PIP range.
pub const PIP_RANGE: (f64, f64) = (0.0, 110.0);
/// DIP range.
pub const DIP_RANGE: (f64, f64) = (-10.0, 80.0);
/// Thumb CMC flexion and abduction range.
pub const CMC_RANGE: (f64, f64) = (0.0, 50.0);
/// Thumb MCP range.
pub const THUMB_MCP_RANGE: (f64, f64) = (0.0, 60.0);
/// Thumb IP range.
pub const THUMB_IP_RANGE: (f64, f64) = (-10.0, 80.0);

fn fingers(mcp: f64, pip: f64, dip: f64, spread: f64) -> [FingerAngles; 4] {
    [FingerAngles { mcp, spread, pip, dip }; 4]
}

/// Grasp postures of Feix et al.'s taxonomy that the PCA space is fitted to (name, posture).
pub fn grasp_types() -> Vec<(&'static str, Posture)> {
    let t = |cmc_flex, cmc_abd, mcp, ip| ThumbAngles {
        cmc_flex,
        cmc_abd,
        mcp,
        ip,
    };
    let graded = |a: [f64; 3], b: [f64; 3], c: [f64; 3], d: [f64; 3]| {
        [a, b, c, d].map(|x| FingerAngles {
            mcp: x[0],
            spread: 0.0,
            pip: x[1],
            dip: x[2],
        })
    };
    vec![
        (
            "large_diameter",
            Posture {
                fingers: fingers(35.0, 45.0, 25.0, 0.0),
                thumb: t(10.0, 45.0, 15.0, 10.0),
            },
        ),
        (
            "medium_wrap",
            Posture {
                fingers: fingers(55.0, 65.0, 40.0, 0.0),
                thumb: t(20.0, 40.0, 25.0, 20.0),
            },
        ),
        (
            "small_diameter",
            Posture {
                fingers: fingers(75.0, 95.0, 55.0, 0.0),
                thumb: t(30.0, 30.0, 35.0, 35.0),
            },
        ),
        (
            "tip_pinch",
            Posture {
                fingers: graded([45., 55., 35.], [30., 40., 25.], [25., 35., 20.], [20., 30., 20.]),
                thumb: t(5.0, 50.0, 20.0, 20.0),
            },
        ),
        (
            "tripod",
            Posture {
                fingers: graded([40., 50., 30.], [45., 50., 30.], [30., 40., 25.], [25., 35., 20.]),
                thumb: t(10.0, 50.0, 20.0, 15.0),
            },
        ),
        (
            "lateral_pinch",
            Posture {
                fingers: graded([70., 85., 45.], [80., 95., 55.], [80., 95., 55.], [80., 95., 55.]),
                thumb: t(15.0, 15.0, 20.0, 15.0),
            },
        ),
        (
            "sphere",
            Posture {
                fingers: fingers(35.0, 40.0, 25.0, 15.0),
                thumb: t(10.0, 50.0, 15.0, 10.0),
            },
        ),
        (
            "disk",
            Posture {
                fingers: fingers(20.0, 25.0, 15.0, 20.0),
                thumb: t(5.0, 45.0, 10.0, 5.0),
            },
        ),
        (
            "prismatic_4_finger",
            Posture {
                fingers: fingers(45.0, 15.0, 10.0, 0.0),
                thumb: t(10.0, 45.0, 15.0, 10.0),
            },
        ),
        ("fist", named_posture(NamedPose::Fist)),
    ]
}

/// Poses with names, for renders and quick checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NamedPose {
    /// The rest pose (all zero).
    Flat,
    /// Every finger fully flexed, thumb across.
    Fist,
    /// Thumb and index tips meeting, other fingers relaxed.
    Pinch,
}

/// The posture of a named pose (the pinch's thumb is refitted by
/// [`super::named_hand_pose`]).
pub fn named_posture(p: NamedPose) -> Posture {
    match p {
        NamedPose::Flat => Posture::default(),
        NamedPose::Fist => Posture {
            fingers: fingers(85.0, 100.0, 60.0, 0.0),
            thumb: ThumbAngles {
                cmc_flex: 35.0,
                cmc_abd: 20.0,
                mcp: 35.0,
                ip: 40.0,
            },
        },
        NamedPose::Pinch => Posture {
            fingers: [
                FingerAngles {
                    mcp: 40.0,
                    spread: 0.0,
                    pip: 55.0,
                    dip: 30.0,
                },
                FingerAngles {
                    mcp: 25.0,
                    spread: 0.0,
                    pip: 30.0,
                    dip: 15.0,
                },
                FingerAngles {
                    mcp: 20.0,
                    spread: 0.0,
                    pip: 25.0,
                    dip: 15.0,
                },
                FingerAngles {
                    mcp: 15.0,
                    spread: 0.0,
                    pip: 20.0,
                    dip: 10.0,
                },
            ],
            thumb: ThumbAngles {
                cmc_flex: 5.0,
                cmc_abd: 50.0,
                mcp: 20.0,
                ip: 20.0,
            },
        },
    }
}

fn rot(axis: V3, deg: f64) -> [f64; 9] {
    axis_angle_to_matrix(scale(unit(axis), deg.to_radians()))
}

/// The 45-D MANO hand pose (axis-angle per joint 1–15, in MANO's joint order) of `posture` on
/// the procedural hand's rest axes. A finger flexes about −side (tip towards the palm) and
/// spreads about its dorsal axis; the thumb flexes towards its pad.
pub(crate) fn to_axis_angle(posture: &Posture, digits: &[Digit]) -> [f64; HAND_POSE_DIM] {
    let mut out = [0.0; HAND_POSE_DIM];
    let mut set = |joint: usize, m: [f64; 9]| {
        let aa = matrix_to_axis_angle(&m);
        out[3 * (joint - 1)..3 * joint].copy_from_slice(&aa);
    };
    // Spread direction: index towards −z (radial), ring and little towards +z.
    let spread_sign = [1.0, 0.0, -1.0, -1.0];
    for (f, a) in posture.fingers.iter().enumerate() {
        let d = &digits[f];
        let flex_axis = scale(d.side, -1.0);
        let ids = DIGIT_JOINTS[f];
        set(
            ids[0],
            mat3_mul(&rot(d.up, spread_sign[f] * a.spread), &rot(flex_axis, a.mcp)),
        );
        set(ids[1], rot(flex_axis, a.pip));
        set(ids[2], rot(flex_axis, a.dip));
    }
    let th = &digits[THUMB];
    let pad = scale(th.up, -1.0);
    let flex_axis = cross(th.dir, pad);
    // CMC: flexion swings the thumb across the palm within the palm's plane (about −y);
    // palmar abduction lifts it out of that plane (towards −y).
    let palmar = orthogonal_unit([0.0, -1.0, 0.0], th.dir);
    let a = &posture.thumb;
    let ids = DIGIT_JOINTS[THUMB];
    set(
        ids[0],
        mat3_mul(
            &rot(cross(th.dir, palmar), a.cmc_abd),
            &rot([0.0, -1.0, 0.0], a.cmc_flex),
        ),
    );
    set(ids[1], rot(flex_axis, a.mcp));
    set(ids[2], rot(flex_axis, a.ip));
    out
}

fn clamp((lo, hi): (f64, f64), x: f64) -> f64 {
    x.clamp(lo, hi)
}

/// Samples `n` postures around the grasp types: each flexion gets N(0, 8°) noise (spreads
/// N(0, 4°)) and all flexions of a sample a common factor U(0.85, 1.15); results are clamped to
/// the ranges of motion. Cycles through the types, so each is equally represented.
pub fn sample_postures(types: &[(&str, Posture)], n: usize, seed: u64) -> Vec<Posture> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 8.0).expect("valid normal");
    (0..n)
        .map(|i| {
            let base = types[i % types.len()].1;
            let k: f64 = rng.random_range(0.85..1.15);
            let mut jitter =
                |x: f64, flexion: f64| x * (1.0 + (k - 1.0) * flexion) + noise.sample(&mut rng) * (0.5 + 0.5 * flexion);
            let fingers = base.fingers.map(|f| FingerAngles {
                mcp: clamp(MCP_RANGE, jitter(f.mcp, 1.0)),
                spread: clamp(SPREAD_RANGE, jitter(f.spread, 0.0)),
                pip: clamp(PIP_RANGE, jitter(f.pip, 1.0)),
                dip: clamp(DIP_RANGE, jitter(f.dip, 1.0)),
            });
            let t = base.thumb;
            let thumb = ThumbAngles {
                cmc_flex: clamp(CMC_RANGE, jitter(t.cmc_flex, 1.0)),
                cmc_abd: clamp(CMC_RANGE, jitter(t.cmc_abd, 1.0)),
                mcp: clamp(THUMB_MCP_RANGE, jitter(t.mcp, 1.0)),
                ip: clamp(THUMB_IP_RANGE, jitter(t.ip, 1.0)),
            };
            Posture { fingers, thumb }
        })
        .collect()
}

/// PCA of 45-D poses: (mean [45], components [45 × 45], row i = √λ_i · e_i). Rows are the
/// eigenvectors of the sample covariance in decreasing order of eigenvalue, each scaled by its
/// standard deviation, so coefficients ~ N(0, I) reproduce the distribution (not orthonormal,
/// like MANO's). Sign: each row's largest-magnitude entry is positive.
pub(crate) fn pca(samples: &[[f64; HAND_POSE_DIM]]) -> (Vec<f64>, Vec<f64>) {
    let n = samples.len() as f64;
    let d = HAND_POSE_DIM;
    let mut mean = vec![0.0; d];
    for s in samples {
        for k in 0..d {
            mean[k] += s[k] / n;
        }
    }
    let cov = faer::Mat::<f64>::from_fn(d, d, |i, j| {
        samples.iter().map(|s| (s[i] - mean[i]) * (s[j] - mean[j])).sum::<f64>() / (n - 1.0)
    });
    let eig = cov
        .self_adjoint_eigen(faer::Side::Lower)
        .expect("covariance eigendecomposition");
    let (u, s) = (eig.U(), eig.S());
    let mut order: Vec<usize> = (0..d).collect();
    order.sort_by(|&a, &b| s[b].partial_cmp(&s[a]).unwrap());
    let mut comps = Vec::with_capacity(d * d);
    for &c in &order {
        let sd = s[c].max(0.0).sqrt();
        let col: Vec<f64> = (0..d).map(|r| u[(r, c)]).collect();
        let big = col
            .iter()
            .cloned()
            .fold(0.0f64, |m, x| if x.abs() > m.abs() { x } else { m });
        let sign = if big < 0.0 { -1.0 } else { 1.0 };
        comps.extend(col.iter().map(|x| sign * sd * x));
    }
    (mean, comps)
}

/// Random PCA coefficients ~ N(0, 1) for `k` components (seeded).
pub fn random_pca_coefficients(k: usize, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, 1.0).expect("valid normal");
    (0..k).map(|_| normal.sample(&mut rng)).collect()
}
