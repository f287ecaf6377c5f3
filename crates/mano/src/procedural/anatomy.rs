//! Proportions of the procedural hand and the digits' axes (docs/method.md "Hand anatomy").

use super::vec3::*;

/// Angle (radians) of vertex k on a finger ring: 162°, 126°, …, 18° across the back (left to
/// right), then −18°, …, −162° across the palm; cos along the finger's side axis (+z), sin
/// along its dorsal axis.
pub(crate) fn finger_angle(k: usize) -> f64 {
    let deg = if k < 5 {
        162.0 - 36.0 * k as f64
    } else {
        -18.0 - 36.0 * (k - 5) as f64
    };
    deg.to_radians()
}

/// Digit order inside the builder: index, middle, ring, little, thumb.
pub(crate) const THUMB: usize = 4;
/// MANO joint ids (first, second, third joint) of each digit in builder order.
pub(crate) const DIGIT_JOINTS: [[usize; 3]; 5] = [[1, 2, 3], [4, 5, 6], [10, 11, 12], [7, 8, 9], [13, 14, 15]];
/// Builder digit of each name in [`crate::model::FINGER_NAMES`] order (thumb, index, middle, ring, pinky).
pub(crate) const DIGIT_OF_FINGER: [usize; 5] = [THUMB, 0, 1, 2, 3];

/// Soft tissue beyond the last bone, metres.
const TIP_TISSUE: f64 = 0.004;

/// Anatomical shape parameters of the procedural hand: each is a factor (1 = the mean adult
/// hand) except `index_ring_balance`, an additive shift of index against ring length. β maps to
/// these as `parameter = mean + σ·β` ([`SHAPE_COMPONENTS`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandShape {
    /// Overall size (uniform scale).
    pub size: f64,
    /// Breadth of the palm (knuckle spacing and wrist width).
    pub palm_width: f64,
    /// Length of the four fingers' phalanges.
    pub finger_length: f64,
    /// Radius of the four fingers.
    pub finger_thickness: f64,
    /// Thickness of the palm (dorsal–palmar).
    pub palm_thickness: f64,
    /// Length of the thumb's bones.
    pub thumb_length: f64,
    /// Index longer and ring shorter (positive) or the reverse, as a fraction of their length.
    pub index_ring_balance: f64,
    /// Length of the little finger.
    pub pinky_length: f64,
    /// Length of the palm (wrist to knuckles).
    pub palm_length: f64,
    /// Radius of the thumb.
    pub thumb_thickness: f64,
}

impl Default for HandShape {
    fn default() -> Self {
        HandShape {
            size: 1.0,
            palm_width: 1.0,
            finger_length: 1.0,
            finger_thickness: 1.0,
            palm_thickness: 1.0,
            thumb_length: 1.0,
            index_ring_balance: 0.0,
            pinky_length: 1.0,
            palm_length: 1.0,
            thumb_thickness: 1.0,
        }
    }
}

/// The 10 shape components: (name, standard deviation across adults). β_i = 1 moves the hand
/// by one standard deviation of that trait, so β ~ N(0, I) spans adult variation (hand length
/// varies by about 5 % (1 σ) between adults, breadth by about 5 %).
pub const SHAPE_COMPONENTS: [(&str, f64); 10] = [
    ("size", 0.05),
    ("palm_width", 0.04),
    ("finger_length", 0.04),
    ("finger_thickness", 0.06),
    ("palm_thickness", 0.06),
    ("thumb_length", 0.05),
    ("index_ring_balance", 0.03),
    ("pinky_length", 0.05),
    ("palm_length", 0.04),
    ("thumb_thickness", 0.06),
];

impl HandShape {
    /// The shape at `mean + σ_i` along component `i` by `amount` standard deviations.
    pub fn moved(mut self, i: usize, amount: f64) -> Self {
        let d = SHAPE_COMPONENTS[i].1 * amount;
        let field = match i {
            0 => &mut self.size,
            1 => &mut self.palm_width,
            2 => &mut self.finger_length,
            3 => &mut self.finger_thickness,
            4 => &mut self.palm_thickness,
            5 => &mut self.thumb_length,
            6 => &mut self.index_ring_balance,
            7 => &mut self.pinky_length,
            8 => &mut self.palm_length,
            _ => &mut self.thumb_thickness,
        };
        *field += d;
        self
    }

    pub(crate) fn wrist_width(&self) -> f64 {
        0.060 * self.size * self.palm_width
    }
    pub(crate) fn wrist_thickness(&self) -> f64 {
        0.036 * self.size * self.palm_thickness
    }
    pub(crate) fn wrist_cap_depth(&self) -> f64 {
        0.010 * self.size
    }
    pub(crate) fn palm_thickness_factor(&self) -> f64 {
        self.size * self.palm_thickness
    }

    /// The five digits (index, middle, ring, little, thumb) of this shape.
    pub(crate) fn digits(&self) -> Vec<Digit> {
        let s = self.size;
        // Knuckle (MCP) positions (x, z), bones (proximal, middle, distal), base radius, splay.
        let fingers = [
            (
                0.088,
                -0.0315,
                [0.040, 0.023, 0.016],
                0.0095,
                -0.05,
                1.0 + self.index_ring_balance,
                self.finger_length,
            ),
            (
                0.092,
                -0.0105,
                [0.045, 0.028, 0.017],
                0.0095,
                0.00,
                1.0,
                self.finger_length,
            ),
            (
                0.087,
                0.0095,
                [0.042, 0.027, 0.017],
                0.0088,
                0.04,
                1.0 - self.index_ring_balance,
                self.finger_length,
            ),
            (
                0.079,
                0.0290,
                [0.033, 0.019, 0.015],
                0.0080,
                0.10,
                1.0,
                self.pinky_length,
            ),
        ];
        let mut digits: Vec<Digit> = fingers
            .iter()
            .enumerate()
            .map(|(f, &(x, z, bones, r, splay, own, length))| {
                let l = s * own * length;
                let [p, m, d] = bones.map(|b| b * l);
                let dir = unit([1.0, 0.0, splay]);
                let radius = r * s * self.finger_thickness;
                let stations = if f == 3 {
                    vec![0.5 * p, p, p + 0.3 * m, p + 0.7 * m, p + m]
                } else {
                    vec![0.35 * p, 0.75 * p, p, p + 0.3 * m, p + 0.7 * m, p + m]
                };
                Digit::new(
                    [x * s * self.palm_length, 0.0, z * s * self.palm_width],
                    dir,
                    [0.0, 1.0, 0.0],
                    [p, m, d],
                    radius,
                    stations,
                    s,
                    false,
                )
            })
            .collect();
        // The thumb: its first joint (CMC) is placed by the palm builder (see `thumb`).
        digits.push(self.thumb([0.0; 3]));
        digits
    }

    /// The thumb digit with its first joint (CMC) at `cmc`.
    pub(crate) fn thumb(&self, cmc: V3) -> Digit {
        let s = self.size;
        let l = s * self.thumb_length;
        let [p, m, d] = [0.046, 0.032, 0.024].map(|b| b * l);
        let dir = unit([0.77, -0.2, -0.6]);
        // The pad faces mostly palmar, a little towards the fingers; the nail the opposite way.
        let nail = orthogonal_unit([0.0, 1.0, -0.35], dir);
        // Rings from the port: two on the metacarpal, one on each joint, two between.
        let stations = vec![0.65 * p, 0.85 * p, p, p + 0.35 * m, p + 0.7 * m, p + m];
        Digit::new(
            cmc,
            dir,
            nail,
            [p, m, d],
            0.0105 * s * self.thumb_thickness,
            stations,
            s,
            true,
        )
    }
}

/// One digit: a straight axis at rest with rings at `stations`.
#[derive(Debug, Clone)]
pub(crate) struct Digit {
    /// First joint (MCP, or CMC for the thumb), metres.
    pub base: V3,
    /// Unit axis towards the tip.
    pub dir: V3,
    /// Unit dorsal (nail) direction, orthogonal to `dir`.
    pub up: V3,
    /// Unit side direction `dir × up` (towards the little finger for fingers).
    pub side: V3,
    /// Bone lengths (first–second joint, second–third, third–bone end).
    pub bones: [f64; 3],
    /// Distance along the axis of the three joints from `base`: 0, bones[0], bones[0]+bones[1].
    pub joint_s: [f64; 3],
    /// Ring radius at the base and at the tip.
    pub radius: (f64, f64),
    /// Axial positions of the rings after the base ring (cylindrical ones, then the tip cap).
    pub stations: Vec<f64>,
    /// Where the tip's rounded cap is centred and its radius.
    pub cap: (f64, f64),
    pub is_thumb: bool,
}

impl Digit {
    #[allow(clippy::too_many_arguments)]
    fn new(
        base: V3,
        dir: V3,
        up: V3,
        bones: [f64; 3],
        radius: f64,
        mut stations: Vec<f64>,
        size: f64,
        is_thumb: bool,
    ) -> Self {
        let joint_s = [0.0, bones[0], bones[0] + bones[1]];
        let end = joint_s[2] + bones[2] + TIP_TISSUE * size;
        let r_tip = 0.78 * radius;
        let cap_c = end - r_tip;
        // On the distal bone: two rings before the cap, then the cap at 35° and 62°.
        stations.extend([joint_s[2] + 0.3 * bones[2], joint_s[2] + 0.62 * bones[2]]);
        for deg in [35.0f64, 62.0] {
            stations.push(cap_c + r_tip * deg.to_radians().sin());
        }
        Digit {
            base,
            dir,
            up,
            side: cross(dir, up),
            bones,
            joint_s,
            radius: (radius, r_tip),
            stations,
            cap: (cap_c, r_tip),
            is_thumb,
        }
    }

    /// Ring radius at axial position `s`: linear taper, then the spherical cap.
    fn radius_at(&self, s: f64) -> f64 {
        let (c, r) = self.cap;
        if s > c {
            (r * r - (s - c) * (s - c)).max(0.0).sqrt()
        } else {
            let t = (s / c).clamp(0.0, 1.0);
            self.radius.0 + (self.radius.1 - self.radius.0) * t
        }
    }

    /// A point on the ring at `s` at `angle` (cos along `side`, sin along `up`). Fingers are a
    /// little flatter dorsally–palmarly than wide.
    pub(crate) fn ring_point(&self, s: f64, angle: f64, _shape: &HandShape) -> V3 {
        let r = self.radius_at(s);
        let flat = if self.is_thumb { 0.9 } else { 0.88 };
        let c = add(self.base, scale(self.dir, s));
        add(
            c,
            add(
                scale(self.side, r * angle.cos()),
                scale(self.up, flat * r * angle.sin()),
            ),
        )
    }

    /// Point `k` of a finger's base (knuckle) ring: wider dorsally–palmarly than the finger,
    /// since the palm is thicker than the fingers at the knuckles.
    pub(crate) fn base_ring_point(&self, k: usize, shape: &HandShape) -> V3 {
        let a = finger_angle(k);
        let r = self.radius.0;
        let ry = 1.3 * r * shape.palm_thickness;
        add(
            self.base,
            add(scale(self.side, r * a.cos()), scale(self.up, ry * a.sin())),
        )
    }

    /// One of the two tip vertices (0: towards −side, 1: towards +side) and its axial position.
    pub(crate) fn tip_point(&self, which: usize, _shape: &HandShape) -> (V3, f64) {
        let (c, r) = self.cap;
        let lateral = if which == 0 { -0.25 * r } else { 0.25 * r };
        let s = c + (r * r - lateral * lateral).sqrt();
        (add(add(self.base, scale(self.dir, s)), scale(self.side, lateral)), s)
    }

    /// Angle of point `p` around the axis (same convention as `ring_point`).
    pub(crate) fn angle_of(&self, p: V3) -> f64 {
        let d = sub(p, self.base);
        dot(d, self.up).atan2(dot(d, self.side))
    }
}
