//! The procedural hand's rig: joint regressor, skinning weights and vertex regions, all from
//! the surface's labels.

use std::collections::BTreeMap;

use super::anatomy::{Digit, DIGIT_JOINTS, DIGIT_OF_FINGER, THUMB};
use super::surface::{joint_ring_index, thumb_cmc_weights, Part, Surface};
use super::vec3::*;
use crate::model::{FINGER_NAMES, NUM_JOINTS, REGION_NAMES};

/// Half-widths (metres at size 1) of the blend zones across each digit's three joints: wide at
/// the knuckles (flesh moves with both bones), narrow at the finger joints.
const FINGER_BLEND: [f64; 3] = [0.012, 0.006, 0.005];
const THUMB_BLEND: [f64; 3] = [0.010, 0.008, 0.006];

/// Joint regressor [16][V]: each joint is the uniform mean of the ring that sits on it (the
/// wrist ring for the wrist, the knuckle rings for the knuckles), except the thumb's CMC, which
/// is inside the palm ([`thumb_cmc_weights`]). Shape changes move rings, hence joints.
pub(crate) fn regressor(surface: &Surface) -> Vec<f64> {
    let v = surface.positions.len();
    let mut j = vec![0.0; NUM_JOINTS * v];
    let mut set = |joint: usize, ids: &[u32]| {
        for &i in ids {
            j[joint * v + i as usize] += 1.0 / ids.len() as f64;
        }
    };
    let wrist: Vec<u32> = surface.palm[1]
        .iter()
        .map(|c| c.expect("wrist ring is whole"))
        .collect();
    set(0, &wrist);
    for (dgt, d) in surface.digits.iter().enumerate() {
        let ids = DIGIT_JOINTS[dgt];
        if dgt != THUMB {
            set(ids[0], &surface.digit_rings[dgt][0]);
        }
        set(ids[1], &surface.digit_rings[dgt][joint_ring_index(d, 1)]);
        set(ids[2], &surface.digit_rings[dgt][joint_ring_index(d, 2)]);
    }
    for (i, w) in thumb_cmc_weights(&surface.palm) {
        j[DIGIT_JOINTS[THUMB][0] * v + i as usize] += w;
    }
    j
}

/// Weights along a digit: the wrist, then its three joints, with smoothstep transitions of
/// half-width `h[k]` centred on each joint (at most two non-zero at any point).
fn chain_weights(s: f64, d: &Digit, h: [f64; 3]) -> [f64; 4] {
    let u: Vec<f64> = (0..3)
        .map(|k| smoothstep((s - d.joint_s[k] + h[k]) / (2.0 * h[k])))
        .collect();
    [
        1.0 - u[0],
        u[0] * (1.0 - u[1]),
        u[0] * u[1] * (1.0 - u[2]),
        u[0] * u[1] * u[2],
    ]
}

/// Skinning weights [V][16]: digits along their chain; palm vertices between the wrist, the
/// knuckle of their column's finger, and (near the thumb) the thumb's CMC. Rows sum to one,
/// at most three influences each.
pub(crate) fn weights(surface: &Surface, size: f64) -> Vec<f64> {
    let v = surface.positions.len();
    let mut w = vec![0.0; v * NUM_JOINTS];
    let blend = |dgt: usize| (if dgt == THUMB { THUMB_BLEND } else { FINGER_BLEND }).map(|h| h * size);
    let thumb = &surface.digits[THUMB];
    for (i, part) in surface.parts.iter().enumerate() {
        let row = &mut w[i * NUM_JOINTS..(i + 1) * NUM_JOINTS];
        match *part {
            Part::Digit { digit, s, .. } | Part::Tip { digit, s, .. } => {
                let cw = chain_weights(s, &surface.digits[digit], blend(digit));
                let ids = DIGIT_JOINTS[digit];
                row[0] += cw[0];
                for k in 0..3 {
                    row[ids[k]] += cw[k + 1];
                }
            }
            Part::Palm { col, .. } => {
                let p = surface.positions[i];
                let finger = if col < 20 { col / 5 } else { (39 - col) / 5 };
                let d = &surface.digits[finger];
                let wf = chain_weights(dot(sub(p, d.base), d.dir), d, blend(finger))[1];
                // The thenar region follows the thumb's CMC near the thumb's axis.
                let rel = sub(p, thumb.base);
                let st = dot(rel, thumb.dir);
                let rho = norm(sub(rel, scale(thumb.dir, st)));
                let along = smoothstep((st + 0.015 * size) / (0.03 * size));
                let near = 1.0 - smoothstep((rho - thumb.radius.0) / (0.02 * size));
                let wt = along * near;
                let total = wf + wt;
                let (wf, wt) = if total > 1.0 {
                    (wf / total, wt / total)
                } else {
                    (wf, wt)
                };
                row[0] += 1.0 - wf - wt;
                row[DIGIT_JOINTS[finger][0]] += wf;
                row[DIGIT_JOINTS[THUMB][0]] += wt;
            }
        }
    }
    w
}

/// Contact-prior regions (as on MANO: the palmar side of each digit's last one and a half
/// segments, and a patch at the centre of the palm) and the finger sets (every vertex of each
/// digit beyond its base ring).
pub(crate) fn regions(surface: &Surface) -> (BTreeMap<String, Vec<u32>>, BTreeMap<String, Vec<u32>>) {
    let mut prior: BTreeMap<String, Vec<u32>> = BTreeMap::new();
    let mut fingers: BTreeMap<String, Vec<u32>> = BTreeMap::new();
    for (name_idx, name) in FINGER_NAMES.iter().enumerate() {
        let dgt = DIGIT_OF_FINGER[name_idx];
        let d = &surface.digits[dgt];
        let from = d.joint_s[1] + 0.5 * d.bones[1];
        let mut pad = Vec::new();
        let mut all = Vec::new();
        for (i, part) in surface.parts.iter().enumerate() {
            let (digit, s, tip) = match *part {
                Part::Digit { digit, s, .. } => (digit, s, false),
                Part::Tip { digit, s, .. } => (digit, s, true),
                Part::Palm { .. } => continue,
            };
            if digit != dgt {
                continue;
            }
            all.push(i as u32);
            let p = surface.positions[i];
            let rel = sub(p, add(d.base, scale(d.dir, s)));
            let palmar = dot(rel, d.up) < 0.35 * norm(rel).max(1e-9);
            if s >= from && (palmar || tip) {
                pad.push(i as u32);
            }
        }
        prior.insert(name.to_string(), pad);
        fingers.insert(name.to_string(), all);
    }
    // Palm centre: palmar columns 28–31 of palm rings 3 and 4.
    let palm: Vec<u32> = [3, 4]
        .iter()
        .flat_map(|&r| (28..32).map(move |c| (r, c)))
        .map(|(r, c)| surface.palm[r][c].unwrap())
        .collect();
    prior.insert(REGION_NAMES[5].to_string(), palm);
    (prior, fingers)
}

/// Fingertip vertices in [`FINGER_NAMES`] order.
pub(crate) fn fingertips(surface: &Surface) -> [u32; 5] {
    DIGIT_OF_FINGER.map(|d| surface.tips[d][0])
}
