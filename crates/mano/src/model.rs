//! The MANO model's data: what every hand file holds, whether it came from the licensed
//! MANO pickle or from the procedural builder.

use std::collections::BTreeMap;

use crate::ManoError;

/// Number of joints in MANO's kinematic tree.
pub const NUM_JOINTS: usize = 16;
/// Axis-angle pose dimensions of the 15 finger joints.
pub const HAND_POSE_DIM: usize = 45;
/// Pose-corrective inputs: 15 joints × 9 rotation-matrix entries.
pub const POSEDIRS_DIM: usize = 135;
/// Parents in MANO's joint order (docs/method.md "Hand model"); the root's parent is -1.
pub const MANO_PARENTS: [i64; NUM_JOINTS] = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14];
/// Joint names in MANO's order.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "wrist", "index1", "index2", "index3", "middle1", "middle2", "middle3", "pinky1", "pinky2", "pinky3", "ring1",
    "ring2", "ring3", "thumb1", "thumb2", "thumb3",
];
/// Finger names in the order of `fingertips` and of the 21-joint output's last five joints.
pub const FINGER_NAMES: [&str; 5] = ["thumb", "index", "middle", "ring", "pinky"];
/// Contact-prior region names (the five fingers' pads and the palm).
pub const REGION_NAMES: [&str; 6] = ["thumb", "index", "middle", "ring", "pinky", "palm"];

/// Which hand a model is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Right hand (MANO_RIGHT.pkl, the procedural hand).
    Right,
    /// Left hand (MANO_LEFT.pkl).
    Left,
}

impl Side {
    /// "right" or "left".
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Right => "right",
            Side::Left => "left",
        }
    }
}

/// A MANO-format hand model. Arrays are row-major f64 in the layout named on each field, in
/// metres in the model's canonical frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ManoModel {
    /// Short name, e.g. "mano_right" or "procedural_right".
    pub name: String,
    /// Which hand.
    pub side: Side,
    /// Where the data came from (file name, builder version).
    pub source: String,
    /// Licence note that travels with the data.
    pub licence: String,
    /// Rest-pose template, [V, 3], metres.
    pub v_template: Vec<f64>,
    /// Triangles, [F, 3], outward (counter-clockwise) orientation.
    pub faces: Vec<[u32; 3]>,
    /// Shape blend shapes, [V, 3, S], metres per unit β.
    pub shapedirs: Vec<f64>,
    /// Number of shape components S.
    pub num_betas: usize,
    /// Pose correctives, [V, 3, 135], metres per unit of (R − I) entries.
    pub posedirs: Vec<f64>,
    /// Joint regressor, [16, V], dense; each row sums to one.
    pub j_regressor: Vec<f64>,
    /// Skinning weights, [V, 16]; each row sums to one.
    pub weights: Vec<f64>,
    /// Parent of each joint, `[16]`; -1 for the root.
    pub parents: [i64; NUM_JOINTS],
    /// PCA pose basis, [45, 45], row i is component i in axis-angle space (not orthonormal).
    pub hands_components: Vec<f64>,
    /// Mean hand pose, `[45]`, axis-angle, radians.
    pub hands_mean: Vec<f64>,
    /// Fingertip vertex ids in the order of [`FINGER_NAMES`].
    pub fingertips: [u32; 5],
    /// Contact-prior regions (names of [`REGION_NAMES`]): vertex ids.
    pub regions: BTreeMap<String, Vec<u32>>,
    /// Finger vertex sets for the finger-count metric (names of [`FINGER_NAMES`]): vertex ids.
    pub fingers: BTreeMap<String, Vec<u32>>,
}

impl ManoModel {
    /// The wrist joint (joint 0) of the rest hand with shape `betas`, metres: MANO rotates the
    /// whole hand about it, so moving a hand rigidly has to account for it.
    pub fn rest_wrist(&self, betas: &[f32]) -> [f64; 3] {
        let v = self.num_vertices();
        let s = self.num_betas;
        let mut j = [0f64; 3];
        for (i, w) in self.j_regressor[..v].iter().enumerate() {
            if *w == 0.0 {
                continue;
            }
            for (k, jk) in j.iter_mut().enumerate() {
                let base = (i * 3 + k) * s;
                let shaped = self.v_template[i * 3 + k]
                    + betas
                        .iter()
                        .take(s)
                        .enumerate()
                        .map(|(b, &x)| self.shapedirs[base + b] * x as f64)
                        .sum::<f64>();
                *jk += w * shaped;
            }
        }
        j
    }

    /// Number of vertices V.
    pub fn num_vertices(&self) -> usize {
        self.v_template.len() / 3
    }

    /// The contact-prior vertices in the reference's order (thumb, index, middle, ring, pinky, palm).
    pub fn contact_prior_vertices(&self) -> Vec<u32> {
        REGION_NAMES
            .iter()
            .flat_map(|n| self.regions.get(*n).into_iter().flatten().copied())
            .collect()
    }

    /// Checks every array's shape and the numbers that must hold (finite values, indices in
    /// range, tree order). Called by every loader, so a malformed file is refused where it is read.
    pub fn validate(&self) -> Result<(), ManoError> {
        let bad = |what: String| Err(ManoError::Invalid(what));
        let v = self.num_vertices();
        if v == 0 || self.v_template.len() != 3 * v {
            return bad(format!(
                "v_template has {} values, not a multiple of 3",
                self.v_template.len()
            ));
        }
        let expect = [
            ("shapedirs", self.shapedirs.len(), v * 3 * self.num_betas),
            ("posedirs", self.posedirs.len(), v * 3 * POSEDIRS_DIM),
            ("J_regressor", self.j_regressor.len(), NUM_JOINTS * v),
            ("weights", self.weights.len(), v * NUM_JOINTS),
            (
                "hands_components",
                self.hands_components.len(),
                HAND_POSE_DIM * HAND_POSE_DIM,
            ),
            ("hands_mean", self.hands_mean.len(), HAND_POSE_DIM),
        ];
        for (name, got, want) in expect {
            if got != want {
                return bad(format!("{name} has {got} values, expected {want} for {v} vertices"));
            }
        }
        for (name, a) in [
            ("v_template", &self.v_template),
            ("shapedirs", &self.shapedirs),
            ("posedirs", &self.posedirs),
            ("J_regressor", &self.j_regressor),
            ("weights", &self.weights),
            ("hands_components", &self.hands_components),
            ("hands_mean", &self.hands_mean),
        ] {
            if a.iter().any(|x| !x.is_finite()) {
                return bad(format!("{name} holds NaN or infinite values"));
            }
        }
        if let Some(t) = self.faces.iter().find(|t| t.iter().any(|&i| i as usize >= v)) {
            return bad(format!("face {t:?} refers to a vertex beyond {v}"));
        }
        for (j, &p) in self.parents.iter().enumerate() {
            if (j == 0 && p != -1) || (j > 0 && !(0..j as i64).contains(&p)) {
                return bad(format!(
                    "joint {j} has parent {p}: the root must be joint 0 and parents must come first"
                ));
            }
        }
        let ids = self
            .fingertips
            .iter()
            .chain(self.regions.values().flatten())
            .chain(self.fingers.values().flatten());
        if let Some(i) = ids.into_iter().find(|&&i| i as usize >= v) {
            return bad(format!("a region or fingertip refers to vertex {i} beyond {v}"));
        }
        Ok(())
    }

    /// The rest-pose mesh (f32).
    pub fn template_mesh(&self) -> grasptta_geometry::Mesh {
        grasptta_geometry::Mesh {
            vertices: self
                .v_template
                .chunks_exact(3)
                .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
                .collect(),
            triangles: self.faces.clone(),
        }
    }

    /// PCA coefficients c (flat hand mean) of a 45-D axis-angle finger pose: the minimum-norm
    /// least-squares solution of c · `hands_components` = pose (singular values below 1e-10 of
    /// the largest ignored), since a pose space can have fewer than 45 directions (the
    /// procedural hand's has about 20). MANO's components span all 45, so there the pose comes
    /// back exactly.
    pub fn pca_coefficients(&self, pose: &[f64; HAND_POSE_DIM]) -> Vec<f64> {
        let n = HAND_POSE_DIM;
        // A = componentsᵀ, so that A c = pose; c = V Σ⁺ Uᵀ pose.
        let a = faer::Mat::<f64>::from_fn(n, n, |i, j| self.hands_components[j * n + i]);
        let svd = a.thin_svd().expect("SVD of a 45 × 45 matrix");
        let (u, sv, v) = (svd.U(), svd.S().column_vector(), svd.V());
        let largest = (0..n).map(|i| sv[i]).fold(0.0, f64::max);
        let mut c = vec![0.0; n];
        for k in 0..n {
            if sv[k] <= 1e-10 * largest {
                continue;
            }
            let coeff = (0..n).map(|i| u[(i, k)] * pose[i]).sum::<f64>() / sv[k];
            for (j, cj) in c.iter_mut().enumerate() {
                *cj += v[(j, k)] * coeff;
            }
        }
        c
    }

    /// The 21 joints of a mesh with this model's topology (metres, the mesh's frame): the joint
    /// regressor applied to its vertices, then the fingertip vertices (thumb .. pinky), as the
    /// layer orders them with fingertips. For a posed mesh this is the usual regression of posed
    /// vertices; the layer's own joints come from the kinematic chain instead.
    pub fn joints_of(&self, vertices: &[[f32; 3]]) -> Vec<[f32; 3]> {
        let v = self.num_vertices();
        let mut joints: Vec<[f32; 3]> = self
            .j_regressor
            .chunks_exact(v)
            .map(|row| {
                let mut j = [0f64; 3];
                for (w, p) in row.iter().zip(vertices) {
                    for k in 0..3 {
                        j[k] += w * p[k] as f64;
                    }
                }
                j.map(|x| x as f32)
            })
            .collect();
        joints.extend(self.fingertips.iter().map(|&i| vertices[i as usize]));
        joints
    }
}

/// MANO's published vertex sets (contact priors, finger sets, fingertips) for the official
/// 778-vertex topology, from the GraspTTA evaluation: facts about the mesh, embedded here.
#[derive(Debug, serde::Deserialize)]
pub struct OfficialRegions {
    /// Six contact-prior regions.
    pub contact_prior_regions: BTreeMap<String, Vec<u32>>,
    /// Five finger sets for the finger-count metric.
    pub finger_vertices_for_finger_count_metric: BTreeMap<String, Vec<u32>>,
    /// Fingertip vertices in two conventions.
    pub fingertip_vertices: BTreeMap<String, Vec<u32>>,
}

impl OfficialRegions {
    /// The embedded copy (see `data/README.md` of this crate for its origin).
    pub fn load() -> Self {
        serde_json::from_str(include_str!("../data/mano_regions.json")).expect("embedded mano_regions.json is valid")
    }

    /// Fingertips in the manopth convention (thumb 745, index 317, middle 444, ring 556, pinky 673).
    pub fn fingertips(&self) -> [u32; 5] {
        let t = &self.fingertip_vertices["manopth_order_thumb_index_middle_ring_pinky"];
        [t[0], t[1], t[2], t[3], t[4]]
    }
}
