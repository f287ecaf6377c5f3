//! The procedural hand's surface: a closed 778-vertex mesh built from rings.
//!
//! Frame: x from the wrist towards the fingertips, y dorsal (back of the hand), z towards the
//! little finger; the wrist joint is the origin; metres. The palm is a tube of 7 rings of 40
//! vertices (20 across the back, 20 across the palm) from a cap behind the wrist to the knuckles,
//! whose last ring is the union of the four fingers' base rings, joined between fingers by web
//! quads. Each finger is a tube of 10-vertex rings (one ring exactly at each joint, so a
//! uniform average of that ring is the joint) closed at the tip by two vertices. The thumb
//! leaves the palm's radial side through a 10-vertex port cut into rings 2–4.

use super::anatomy::{finger_angle, Digit, HandShape, THUMB};
use super::vec3::*;

/// Vertices around a palm ring.
pub(crate) const PALM_COLUMNS: usize = 40;
/// Vertices around a digit ring.
pub(crate) const RING: usize = 10;
/// Palm rings: cap, wrist, four between, knuckles.
pub(crate) const PALM_RINGS: usize = 7;
/// Position of each palm ring between the wrist (0) and the knuckles (1); ring 0 is the cap.
const PALM_T: [f64; PALM_RINGS] = [-1.0, 0.0, 0.15, 0.27, 0.39, 0.65, 1.0];
/// Palm rings and columns of the thumb port (columns 38, 39, 0, 1 wrap around the radial side).
const PORT_RINGS: [usize; 3] = [2, 3, 4];
const PORT_COLUMNS: [usize; 4] = [38, 39, 0, 1];

/// What a vertex is, for weights, regions and the regressor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Part {
    /// Palm ring `ring`, column `col` (0–19 dorsal, left to right; 20–39 palmar, right to left).
    Palm { ring: usize, col: usize },
    /// A digit's ring `ring` (1-based; 0 is the shared base ring), vertex `k`; `s` is the distance
    /// along the digit's axis from its first joint, metres.
    Digit {
        digit: usize,
        ring: usize,
        k: usize,
        s: f64,
    },
    /// One of the two vertices closing a digit's tip.
    Tip { digit: usize, which: usize, s: f64 },
}

/// The surface for one shape: positions, plus the shape-independent topology and labels.
pub(crate) struct Surface {
    pub positions: Vec<V3>,
    pub faces: Vec<[u32; 3]>,
    pub parts: Vec<Part>,
    /// Vertex ids of each digit's rings (index 0: the base ring: knuckle columns or the port).
    pub digit_rings: Vec<Vec<Vec<u32>>>,
    /// Each digit's two tip vertices.
    pub tips: Vec<[u32; 2]>,
    /// Vertex ids of palm ring r, column c (None for the two removed by the thumb port).
    pub palm: Vec<Vec<Option<u32>>>,
    /// The rest joints of this shape (MANO order), for checking and for the regressor's targets.
    pub digits: Vec<Digit>,
}

/// Palm column of finger `f`'s base-ring vertex `k`.
fn knuckle_column(f: usize, k: usize) -> usize {
    if k < 5 {
        5 * f + k
    } else {
        30 - 5 * f + k
    }
}

fn spow(x: f64, p: f64) -> f64 {
    x.signum() * x.abs().powf(p)
}

/// Builds the surface of `shape`.
pub(crate) fn build(shape: &HandShape) -> Surface {
    let mut digits = shape.digits();
    let mut positions: Vec<V3> = Vec::new();
    let mut parts: Vec<Part> = Vec::new();
    let push = |p: V3, part: Part, positions: &mut Vec<V3>, parts: &mut Vec<Part>| -> u32 {
        positions.push(p);
        parts.push(part);
        (positions.len() - 1) as u32
    };

    // Knuckle ring points from the four fingers' base ellipses.
    let mut knuckle = vec![[0.0; 3]; PALM_COLUMNS];
    for (f, d) in digits.iter().take(4).enumerate() {
        for k in 0..RING {
            knuckle[knuckle_column(f, k)] = d.base_ring_point(k, shape);
        }
    }
    // Wrist profile: a rounded rectangle, 20 points across the back and 20 across the palm.
    let (w, h) = (shape.wrist_width(), shape.wrist_thickness());
    let wrist_point = |col: usize| -> V3 {
        let psi = if col < 20 {
            (180.0 - (col as f64 + 0.5) * 9.0).to_radians()
        } else {
            -(180.0 - ((39 - col) as f64 + 0.5) * 9.0).to_radians()
        };
        [0.0, h / 2.0 * spow(psi.sin(), 0.7), w / 2.0 * spow(psi.cos(), 0.7)]
    };
    let mut palm: Vec<Vec<Option<u32>>> = vec![vec![None; PALM_COLUMNS]; PALM_RINGS];
    for (r, &t) in PALM_T.iter().enumerate() {
        for col in 0..PALM_COLUMNS {
            if r == PORT_RINGS[1] && (col == PORT_COLUMNS[1] || col == PORT_COLUMNS[2]) {
                continue; // inside the thumb port
            }
            let p = if r == 0 {
                let wp = wrist_point(col);
                [-shape.wrist_cap_depth(), 0.8 * wp[1], 0.8 * wp[2]]
            } else {
                let (wp, kp) = (wrist_point(col), knuckle[col]);
                let mut p = lerp(wp, kp, t);
                p[0] = t * kp[0];
                // A palm that is a little fuller between wrist and knuckles, more on the palmar side.
                let bulge = (std::f64::consts::PI * t).sin() * shape.palm_thickness_factor();
                p[1] += if col < 20 { 0.002 * bulge } else { -0.004 * bulge };
                p
            };
            palm[r][col] = Some(push(p, Part::Palm { ring: r, col }, &mut positions, &mut parts));
        }
    }
    let pv = |r: usize, c: usize| palm[r][c].expect("palm vertex exists");
    // The thumb's first joint (CMC) sits inside the palm: halfway between the port's centre
    // and four palm vertices further in (the regressor uses the same weights).
    let cmc = thumb_cmc_weights(&palm)
        .iter()
        .fold([0.0; 3], |acc, &(i, w)| add(acc, scale(positions[i as usize], w)));
    digits[THUMB] = shape.thumb(cmc);

    // Base rings: finger knuckle columns; the thumb port's boundary, in cyclic order.
    let port: Vec<u32> = thumb_cmc_weights(&palm).iter().take(RING).map(|&(i, _)| i).collect();
    let mut digit_rings: Vec<Vec<Vec<u32>>> = Vec::new();
    let mut tips: Vec<[u32; 2]> = Vec::new();
    for (dgt, d) in digits.iter().enumerate() {
        let base: Vec<u32> = if dgt == THUMB {
            port.clone()
        } else {
            (0..RING).map(|k| pv(6, knuckle_column(dgt, k))).collect()
        };
        // Ring angles around the digit axis: fixed for fingers; for the thumb, those of the port
        // boundary, blended to uniform spacing by its second ring (so no twist, and rings at
        // the joints are symmetric about the axis).
        let angles: Vec<Vec<f64>> = if dgt == THUMB {
            let raw: Vec<f64> = base.iter().map(|&i| d.angle_of(positions[i as usize])).collect();
            let mut unwrapped = vec![raw[0]];
            for k in 1..RING {
                let mut a = raw[k];
                while a - unwrapped[k - 1] > std::f64::consts::PI {
                    a -= 2.0 * std::f64::consts::PI;
                }
                while a - unwrapped[k - 1] < -std::f64::consts::PI {
                    a += 2.0 * std::f64::consts::PI;
                }
                unwrapped.push(a);
            }
            let dir = (unwrapped[RING - 1] - unwrapped[0]).signum();
            let uniform: Vec<f64> = (0..RING)
                .map(|k| raw[0] + dir * 2.0 * std::f64::consts::PI * k as f64 / RING as f64)
                .collect();
            let blended: Vec<f64> = unwrapped.iter().zip(&uniform).map(|(a, u)| 0.5 * (a + u)).collect();
            vec![blended, uniform]
        } else {
            vec![(0..RING).map(finger_angle).collect()]
        };
        let mut rings = vec![base];
        for (ri, &s) in d.stations.iter().enumerate() {
            let ring_angles = &angles[ri.min(angles.len() - 1)];
            let ring: Vec<u32> = (0..RING)
                .map(|k| {
                    let p = d.ring_point(s, ring_angles[k], shape);
                    push(
                        p,
                        Part::Digit {
                            digit: dgt,
                            ring: ri + 1,
                            k,
                            s,
                        },
                        &mut positions,
                        &mut parts,
                    )
                })
                .collect();
            rings.push(ring);
        }
        // Two tip vertices, split across the finger's width, just short of the end.
        let tip = [0, 1].map(|which| {
            let (p, s) = d.tip_point(which, shape);
            push(p, Part::Tip { digit: dgt, which, s }, &mut positions, &mut parts)
        });
        tips.push(tip);
        digit_rings.push(rings);
    }

    // Faces.
    let mut faces: Vec<[u32; 3]> = Vec::new();
    let quad = |a: u32, b: u32, c: u32, d: u32, faces: &mut Vec<[u32; 3]>| {
        faces.push([a, b, c]);
        faces.push([a, c, d]);
    };
    for i in 0..19 {
        quad(pv(0, i), pv(0, i + 1), pv(0, 38 - i), pv(0, 39 - i), &mut faces);
    }
    for r in 0..PALM_RINGS - 1 {
        for c in 0..PALM_COLUMNS {
            let c1 = (c + 1) % PALM_COLUMNS;
            let in_port =
                (r == PORT_RINGS[0] || r == PORT_RINGS[1]) && PORT_COLUMNS.windows(2).any(|w| w[0] == c && w[1] == c1);
            if !in_port {
                quad(pv(r, c), pv(r, c1), pv(r + 1, c1), pv(r + 1, c), &mut faces);
            }
        }
    }
    for f in 0..3 {
        quad(
            pv(6, 5 * f + 4),
            pv(6, 5 * f + 5),
            pv(6, 34 - 5 * f),
            pv(6, 35 - 5 * f),
            &mut faces,
        );
    }
    for (dgt, rings) in digit_rings.iter().enumerate() {
        for pair in rings.windows(2) {
            for k in 0..RING {
                let k1 = (k + 1) % RING;
                quad(pair[0][k], pair[0][k1], pair[1][k1], pair[1][k], &mut faces);
            }
        }
        // Tip closure: vertex A fans over ring edges 7→2 (through 0), B over 2→7, and the
        // two triangles (A, 2, B), (B, 7, A) share the edge A–B.
        let last = rings.last().unwrap();
        let [a, b] = tips[dgt];
        for k in [7, 8, 9, 0, 1] {
            faces.push([last[k], last[(k + 1) % RING], a]);
        }
        for k in [2, 3, 4, 5, 6] {
            faces.push([last[k], last[k + 1], b]);
        }
        faces.push([a, last[2], b]);
        faces.push([b, last[7], a]);
    }
    orient_outward(&positions, &mut faces);
    Surface {
        positions,
        faces,
        parts,
        digit_rings,
        tips,
        palm,
        digits,
    }
}

/// Regressor weights of the thumb's CMC joint: half on the port boundary, half on four palm
/// vertices of ring 3 about 2.5 cm inwards (columns 4 and 5 dorsal, 34 and 35 palmar).
pub(crate) fn thumb_cmc_weights(palm: &[Vec<Option<u32>>]) -> Vec<(u32, f64)> {
    let pv = |r: usize, c: usize| palm[r][c].expect("palm vertex exists");
    let mut w: Vec<(u32, f64)> = [
        (2, 38),
        (2, 39),
        (2, 0),
        (2, 1),
        (3, 1),
        (4, 1),
        (4, 0),
        (4, 39),
        (4, 38),
        (3, 38),
    ]
    .iter()
    .map(|&(r, c)| (pv(r, c), 0.05))
    .collect();
    w.extend(
        [(3, 4), (3, 5), (3, 34), (3, 35)]
            .iter()
            .map(|&(r, c)| (pv(r, c), 0.125)),
    );
    w
}

/// Makes every triangle agree with its neighbours (flood fill over shared edges), then flips
/// all of them if the enclosed volume comes out negative.
fn orient_outward(positions: &[V3], faces: &mut [[u32; 3]]) {
    use std::collections::HashMap;
    let mut by_edge: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (fi, f) in faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(fi);
        }
    }
    let has_directed = |f: &[u32; 3], a: u32, b: u32| (0..3).any(|k| f[k] == a && f[(k + 1) % 3] == b);
    let mut seen = vec![false; faces.len()];
    let mut stack = vec![0usize];
    seen[0] = true;
    while let Some(fi) = stack.pop() {
        let f = faces[fi];
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            for &g in &by_edge[&(a.min(b), a.max(b))] {
                if !seen[g] {
                    // A consistent neighbour traverses the shared edge the other way.
                    if has_directed(&faces[g], a, b) {
                        faces[g].swap(1, 2);
                    }
                    seen[g] = true;
                    stack.push(g);
                }
            }
        }
    }
    let volume: f64 = faces
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| positions[i as usize]);
            dot(a, cross(b, c)) / 6.0
        })
        .sum();
    if volume < 0.0 {
        for f in faces.iter_mut() {
            f.swap(1, 2);
        }
    }
}

/// Ring index (within `Surface::digit_rings[d]`) that sits on the digit's joint `joint` (1 or 2).
pub(crate) fn joint_ring_index(d: &Digit, joint: usize) -> usize {
    let target = d.joint_s[joint];
    1 + d
        .stations
        .iter()
        .position(|&s| (s - target).abs() < 1e-12)
        .expect("a ring sits on each joint")
}
