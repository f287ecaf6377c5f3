//! The differentiable MANO layer: shape blend shapes, joint regression, pose correctives,
//! forward kinematics and linear blend skinning (docs/method.md "Hand model"), in candle.
//!
//! Laid out for few, large operations: everything linear in β (template, blend shapes, joints,
//! bone offsets) is one matrix product against tables precomputed at construction; the
//! kinematic chain is evaluated one tree level at a time (MANO's tree has three levels below the
//! wrist, five joints each) instead of joint by joint; skinning is one product of the weights with
//! all joint transforms (on CPU, fused kernels with their own backward passes). Pose correctives are skipped when a model has none (the procedural
//! hand), which is exact.

use std::sync::Arc;

use candle_core::{DType, Device, Tensor, D};

use crate::fused::{vertex_stage_tensor_ops, Chain, VertexConstants, VertexStage};
use crate::model::{ManoModel, HAND_POSE_DIM, NUM_JOINTS, POSEDIRS_DIM};
use crate::rodrigues::rodrigues;
use crate::ManoError;

/// How `hand_pose` is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseSpace {
    /// 45 axis-angle values (15 joints × 3), radians.
    AxisAngle,
    /// The first k PCA coefficients (1 ≤ k ≤ 45) on `hands_components`. k = 45 stays PCA.
    Pca(usize),
}

impl PoseSpace {
    /// Length of `hand_pose` in this space.
    pub fn dim(self) -> usize {
        match self {
            PoseSpace::AxisAngle => HAND_POSE_DIM,
            PoseSpace::Pca(k) => k,
        }
    }
}

/// Options of a [`ManoLayer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerOptions {
    /// How `hand_pose` is read.
    pub pose_space: PoseSpace,
    /// When true the zero pose is the flat hand; when false `hands_mean` is added to the
    /// 45-D axis-angle pose (MANO's default).
    pub flat_hand_mean: bool,
    /// Reference compatibility: ignore β and always use the mean shape, as the reference's MANO
    /// fork does (docs/method.md "Hand model").
    pub ignore_betas: bool,
    /// Output 21 joints (16 MANO joints, then the fingertip vertices thumb, index, middle, ring,
    /// pinky) instead of 16.
    pub with_fingertips: bool,
}

impl LayerOptions {
    /// The layout of the reference checkpoints: PCA with all 45 components, flat hand mean,
    /// β used, 21 joints.
    pub fn reference() -> Self {
        LayerOptions {
            pose_space: PoseSpace::Pca(45),
            flat_hand_mean: true,
            ignore_betas: false,
            with_fingertips: true,
        }
    }
}

/// The reference checkpoints' 61-D parameter vector (docs/method.md "Hand model"): where each part lies.
pub mod reference_layout {
    use std::ops::Range;

    use grasptta_geometry::frame::RigidMotion;

    use crate::rodrigues::{axis_angle_to_matrix, mat3_mul, matrix_to_axis_angle};
    use crate::ManoModel;
    /// Shape coefficients β.
    pub const BETAS: Range<usize> = 0..10;
    /// Global rotation, axis-angle, radians.
    pub const GLOBAL_ORIENT: Range<usize> = 10..13;
    /// 45 PCA pose coefficients (flat hand mean, all components).
    pub const HAND_POSE: Range<usize> = 13..58;
    /// Translation, metres.
    pub const TRANSL: Range<usize> = 58..61;
    /// Length of the vector.
    pub const LEN: usize = 61;

    /// The vector from its parts: β (10), global rotation (axis-angle), the first 45 PCA
    /// coefficients, translation (m).
    pub fn pack(betas: &[f64; 10], global_orient: &[f64; 3], pca: &[f64], transl: &[f64; 3]) -> [f32; LEN] {
        let mut p = [0f32; LEN];
        let parts = betas
            .iter()
            .chain(global_orient)
            .chain(pca.iter().take(45))
            .chain(transl);
        for (slot, v) in p.iter_mut().zip(parts) {
            *slot = *v as f32;
        }
        p
    }

    /// The parameters of `model`'s hand `params` moved rigidly by `motion` (x ↦ R·x + d): MANO
    /// rotates about the shaped rest wrist J₀, so the global rotation becomes R·R_g and the
    /// translation R·(J₀ + t) − J₀ + d. Shape and finger pose are unchanged.
    pub fn moved(params: &[f32; LEN], model: &ManoModel, motion: &RigidMotion) -> [f32; LEN] {
        let mut out = *params;
        let wrist = model.rest_wrist(&params[BETAS]);
        let global = axis_angle_to_matrix([0, 1, 2].map(|k| params[GLOBAL_ORIENT.start + k] as f64));
        let new_global = matrix_to_axis_angle(&mat3_mul(&motion.rotation, &global));
        let t = [0, 1, 2].map(|k| params[TRANSL.start + k] as f64);
        let moved_wrist = motion.apply([0, 1, 2].map(|k| wrist[k] + t[k]));
        for k in 0..3 {
            out[GLOBAL_ORIENT.start + k] = new_global[k] as f32;
            out[TRANSL.start + k] = (moved_wrist[k] - wrist[k]) as f32;
        }
        out
    }
}

/// MANO parameters for a batch of B hands. Angles in radians, translation in metres.
#[derive(Debug, Clone)]
pub struct ManoParams {
    /// Shape coefficients, [B, S].
    pub betas: Tensor,
    /// Global rotation about the wrist joint: [B, 3] axis-angle (radians) or [B, 9] a
    /// row-major rotation matrix (what a network with a continuous rotation output gives,
    /// [`crate::rodrigues::six_d_to_matrix`]).
    pub global_orient: Tensor,
    /// Finger pose, [B, 45] axis-angle or [B, k] PCA coefficients.
    pub hand_pose: Tensor,
    /// Translation added to every vertex and joint, [B, 3], metres.
    pub transl: Tensor,
    /// The space `hand_pose` is in.
    pub pose_space: PoseSpace,
}

impl ManoParams {
    /// Builds parameters, checking that all tensors share batch size, dtype and device and
    /// have the widths their names promise.
    pub fn new(
        betas: Tensor,
        global_orient: Tensor,
        hand_pose: Tensor,
        transl: Tensor,
        pose_space: PoseSpace,
    ) -> Result<Self, ManoError> {
        let b = match *global_orient.dims() {
            [b, 3] | [b, 9] => b,
            _ => {
                return Err(bad(format!(
                    "global_orient must be [B, 3] (axis-angle) or [B, 9] (rotation matrix), got {:?}",
                    global_orient.dims()
                )))
            }
        };
        for (name, t, width) in [
            ("global_orient", &global_orient, None),
            ("transl", &transl, Some(3)),
            ("hand_pose", &hand_pose, Some(pose_space.dim())),
            ("betas", &betas, None),
        ] {
            let ok = t.rank() == 2 && t.dims()[0] == b && width.is_none_or(|w| t.dims()[1] == w);
            if !ok {
                return Err(bad(format!(
                    "{name} has shape {:?}, expected [{b}, {}]",
                    t.dims(),
                    width.map(|w| w.to_string()).unwrap_or_else(|| "S".into())
                )));
            }
            if t.dtype() != global_orient.dtype() || !t.device().same_device(global_orient.device()) {
                return Err(bad(format!("{name} is on another dtype or device than global_orient")));
            }
        }
        Ok(ManoParams {
            betas,
            global_orient,
            hand_pose,
            transl,
            pose_space,
        })
    }

    /// Zero parameters (mean shape, zero pose, no translation) for `batch` hands.
    pub fn zeros(
        batch: usize,
        num_betas: usize,
        pose_space: PoseSpace,
        dtype: DType,
        device: &Device,
    ) -> Result<Self, ManoError> {
        let z = |w: usize| Tensor::zeros((batch, w), dtype, device);
        Self::new(z(num_betas)?, z(3)?, z(pose_space.dim())?, z(3)?, pose_space)
    }

    /// Reads the reference's 61-D vector [β 0:10 | global_orient 10:13 | 45 PCA 13:58 | transl
    /// 58:61], [B, 61] (docs/method.md "Hand model").
    pub fn from_reference_vector(v: &Tensor) -> Result<Self, ManoError> {
        use reference_layout as l;
        let (_, w) = v.dims2()?;
        if w != l::LEN {
            return Err(bad(format!(
                "reference parameter vectors are [B, 61], got {:?}",
                v.dims()
            )));
        }
        let part = |r: std::ops::Range<usize>| v.narrow(1, r.start, r.len());
        Self::new(
            part(l::BETAS)?,
            part(l::GLOBAL_ORIENT)?,
            part(l::HAND_POSE)?,
            part(l::TRANSL)?,
            PoseSpace::Pca(45),
        )
    }

    /// The reference's 61-D layout, [B, 61]; requires 10 betas and PCA-45. A rotation given
    /// as a matrix is converted to axis-angle on the CPU in f64, outside the graph (no
    /// gradient flows back through it).
    pub fn to_reference_vector(&self) -> Result<Tensor, ManoError> {
        if self.pose_space != PoseSpace::Pca(45) || self.betas.dims()[1] != 10 {
            return Err(bad("the 61-D layout needs 10 betas and PCA-45 poses".into()));
        }
        Ok(Tensor::cat(
            &[&self.betas, &self.axis_angle()?, &self.hand_pose, &self.transl],
            1,
        )?)
    }

    /// The global rotation as axis-angle, [B, 3], radians (converted without gradient when it
    /// is given as a matrix).
    pub fn axis_angle(&self) -> Result<Tensor, ManoError> {
        if self.global_orient.dims()[1] == 3 {
            return Ok(self.global_orient.clone());
        }
        let rows: Vec<Vec<f64>> = self.global_orient.to_dtype(DType::F64)?.to_vec2()?;
        let aa: Vec<f64> = rows
            .iter()
            .flat_map(|m| crate::rodrigues::matrix_to_axis_angle(&std::array::from_fn(|k| m[k])))
            .collect();
        let device = self.global_orient.device();
        Ok(Tensor::from_vec(aa, (rows.len(), 3), device)?.to_dtype(self.global_orient.dtype())?)
    }

    /// The global rotation as row-major matrices, [B, 9] (differentiable either way).
    pub fn rotation_matrix(&self) -> Result<Tensor, ManoError> {
        Ok(if self.global_orient.dims()[1] == 9 {
            self.global_orient.clone()
        } else {
            rodrigues(&self.global_orient)?
        })
    }

    /// Batch size B.
    pub fn batch(&self) -> usize {
        self.global_orient.dims()[0]
    }
}

fn bad(m: String) -> ManoError {
    ManoError::Params(m)
}

/// Output of [`ManoLayer::forward`], metres, in the model's frame plus `transl`.
#[derive(Debug, Clone)]
pub struct HandOutput {
    /// Posed vertices, [B, V, 3].
    pub vertices: Tensor,
    /// Posed joints, [B, 16, 3] in MANO's joint order, or [B, 21, 3] with the five fingertips
    /// (thumb, index, middle, ring, pinky) appended.
    pub joints: Tensor,
}

/// One level of the kinematic tree.
struct Level {
    /// Joints of this level, [n] (u32 indices into joint order).
    joints: Tensor,
    /// Row of each joint's parent in the concatenation of the previous levels' outputs, [n].
    parent_rows: Tensor,
}

/// The differentiable MANO layer. Build once per model, dtype and device; `forward` takes any
/// batch size.
pub struct ManoLayer {
    options: LayerOptions,
    num_betas: usize,
    /// [1, 96]: rest joints (16 × 3), then rest bone offsets J_j − J_parent (16 × 3).
    joint_rest: Tensor,
    /// [S, 96]: their derivatives with respect to β (zero with `ignore_betas`).
    joint_dirs: Tensor,
    /// Whether the model has pose correctives (the procedural hand has none; skipping is exact).
    has_posedirs: bool,
    /// Vertex-stage constants for the fused CPU kernel.
    vertex_constants: Arc<VertexConstants>,
    /// The same constants as tensors for other devices: [C, V·3] blend directions (β rows,
    /// then the 135 pose-corrective rows), [1, V·3] template, [V, 16] weights.
    vertex_dirs: Tensor,
    template: Tensor,
    weights: Tensor,
    /// [45, 45] PCA rows (first k used).
    components: Tensor,
    /// [1, 45].
    hands_mean: Tensor,
    /// [1, 9] identity.
    eye: Tensor,
    levels: Vec<Level>,
    /// Parent of each joint (root: 0, unused), for the fused chain.
    parents: [usize; NUM_JOINTS],
    /// Maps the level-ordered joint rows back to MANO's joint order, [16].
    level_to_joint: Tensor,
    /// Fingertip vertex ids, [5].
    fingertips: Tensor,
    faces: Vec<[u32; 3]>,
}

impl ManoLayer {
    /// Builds the layer's constant tables from `model` on `device` in `dtype` (F32 or F64).
    pub fn new(model: &ManoModel, options: LayerOptions, dtype: DType, device: &Device) -> Result<Self, ManoError> {
        model.validate()?;
        if let PoseSpace::Pca(k) = options.pose_space {
            if !(1..=HAND_POSE_DIM).contains(&k) {
                return Err(bad(format!("PCA pose space needs 1 ≤ k ≤ 45 components, got {k}")));
            }
        }
        let v = model.num_vertices();
        let s = model.num_betas;
        let t = |data: &[f64], shape: (usize, usize)| -> Result<Tensor, ManoError> {
            Ok(Tensor::from_slice(data, shape, device)?.to_dtype(dtype)?)
        };
        // Joints and bone offsets are linear in the shaped vertices, hence in β: tabulate them.
        let regress = |verts: &dyn Fn(usize, usize) -> f64| -> Vec<f64> {
            let mut joints = vec![0.0; NUM_JOINTS * 3];
            for j in 0..NUM_JOINTS {
                for i in 0..v {
                    let w = model.j_regressor[j * v + i];
                    if w != 0.0 {
                        for c in 0..3 {
                            joints[3 * j + c] += w * verts(i, c);
                        }
                    }
                }
            }
            let mut offsets = joints.clone();
            for j in 1..NUM_JOINTS {
                let p = model.parents[j] as usize;
                for c in 0..3 {
                    offsets[3 * j + c] -= joints[3 * p + c];
                }
            }
            joints.extend(offsets);
            joints
        };
        // With `ignore_betas` the shape directions are taken as zero: β then has no effect.
        let shape_dir = |i: usize, c: usize, b: usize| {
            if options.ignore_betas {
                0.0
            } else {
                model.shapedirs[(3 * i + c) * s + b]
            }
        };
        let joint_rest = regress(&|i, c| model.v_template[3 * i + c]);
        let mut joint_dirs = Vec::with_capacity(s * 6 * NUM_JOINTS);
        let mut vertex_dirs = Vec::with_capacity((s + POSEDIRS_DIM) * 3 * v);
        for b in 0..s {
            joint_dirs.extend(regress(&|i, c| shape_dir(i, c, b)));
            vertex_dirs.extend((0..3 * v).map(|k| shape_dir(k / 3, k % 3, b)));
        }
        let has_posedirs = model.posedirs.iter().any(|&x| x != 0.0);
        if has_posedirs {
            // [V, 3, 135] -> rows of [135, V·3]
            for p in 0..POSEDIRS_DIM {
                vertex_dirs.extend((0..3 * v).map(|k| model.posedirs[k * POSEDIRS_DIM + p]));
            }
        }
        let num_coeffs = s + if has_posedirs { POSEDIRS_DIM } else { 0 };
        let vertex_tensor = t(&vertex_dirs, (num_coeffs, 3 * v))?;
        let vertex_constants = Arc::new(VertexConstants::new(
            vertex_dirs,
            num_coeffs,
            model.v_template.clone(),
            &model.weights,
        ));
        // Tree levels: depth of each joint, then per level the parents' rows in level order.
        let mut depth = [0usize; NUM_JOINTS];
        for j in 1..NUM_JOINTS {
            depth[j] = depth[model.parents[j] as usize] + 1;
        }
        let max_depth = *depth.iter().max().unwrap();
        let mut order: Vec<usize> = vec![0];
        let mut levels = Vec::new();
        for d in 1..=max_depth {
            let joints: Vec<u32> = (0..NUM_JOINTS).filter(|&j| depth[j] == d).map(|j| j as u32).collect();
            let parent_rows: Vec<u32> = joints
                .iter()
                .map(|&j| {
                    order
                        .iter()
                        .position(|&o| o as i64 == model.parents[j as usize])
                        .unwrap() as u32
                })
                .collect();
            order.extend(joints.iter().map(|&j| j as usize));
            levels.push(Level {
                parent_rows: Tensor::from_slice(&parent_rows, parent_rows.len(), device)?,
                joints: Tensor::from_slice(&joints, joints.len(), device)?,
            });
        }
        let level_to_joint: Vec<u32> = (0..NUM_JOINTS)
            .map(|j| order.iter().position(|&o| o == j).unwrap() as u32)
            .collect();
        Ok(ManoLayer {
            options,
            num_betas: s,
            joint_rest: t(&joint_rest, (1, 6 * NUM_JOINTS))?,
            joint_dirs: t(&joint_dirs, (s, 6 * NUM_JOINTS))?,
            has_posedirs,
            vertex_constants,
            vertex_dirs: vertex_tensor,
            template: t(&model.v_template, (1, 3 * v))?,
            weights: t(&model.weights, (v, NUM_JOINTS))?,
            components: t(&model.hands_components, (HAND_POSE_DIM, HAND_POSE_DIM))?,
            hands_mean: t(&model.hands_mean, (1, HAND_POSE_DIM))?,
            eye: t(&[1., 0., 0., 0., 1., 0., 0., 0., 1.], (1, 9))?,
            levels,
            parents: model.parents.map(|p| p.max(0) as usize),
            level_to_joint: Tensor::from_slice(&level_to_joint, NUM_JOINTS, device)?,
            fingertips: Tensor::from_slice(&model.fingertips, 5, device)?,
            faces: model.faces.clone(),
        })
    }

    /// The layer's options.
    pub fn options(&self) -> LayerOptions {
        self.options
    }

    /// Triangles shared by every output hand.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }

    /// Number of shape coefficients S.
    pub fn num_betas(&self) -> usize {
        self.num_betas
    }

    /// The 45-D axis-angle finger pose of `params` (PCA expanded, mean added unless
    /// `flat_hand_mean`), [B, 45], radians.
    pub fn hand_pose_axis_angle(&self, params: &ManoParams) -> Result<Tensor, ManoError> {
        let pose = match self.options.pose_space {
            PoseSpace::AxisAngle => params.hand_pose.clone(),
            PoseSpace::Pca(k) => params.hand_pose.matmul(&self.components.narrow(0, 0, k)?)?,
        };
        Ok(if self.options.flat_hand_mean {
            pose
        } else {
            pose.broadcast_add(&self.hands_mean)?
        })
    }

    /// Poses a batch of hands. `params.pose_space` must equal the layer's (no silent switch).
    pub fn forward(&self, params: &ManoParams) -> Result<HandOutput, ManoError> {
        self.forward_impl(params, params.global_orient.device().is_cpu())
    }

    /// `forward` with the vertex stage chosen: the fused CPU kernel or tensor operations.
    fn forward_impl(&self, params: &ManoParams, fused: bool) -> Result<HandOutput, ManoError> {
        if params.pose_space != self.options.pose_space {
            return Err(bad(format!(
                "parameters are in {:?} but the layer expects {:?}",
                params.pose_space, self.options.pose_space
            )));
        }
        if params.betas.dims()[1] != self.num_betas && !self.options.ignore_betas {
            return Err(bad(format!(
                "{} betas given, the model has {}",
                params.betas.dims()[1],
                self.num_betas
            )));
        }
        let b = params.batch();
        let nj = NUM_JOINTS;
        let dtype = params.global_orient.dtype();
        if dtype != self.joint_rest.dtype() {
            return Err(bad(format!(
                "parameters are {dtype:?}, the layer was built for {:?}",
                self.joint_rest.dtype()
            )));
        }

        // 1. Shape: rest joints and bone offsets, linear in β.
        let joint_tab = params.betas.matmul(&self.joint_dirs)?.broadcast_add(&self.joint_rest)?;
        let joints_rest = joint_tab.narrow(1, 0, 3 * nj)?.reshape((b, nj, 3))?;
        let offsets = joint_tab.narrow(1, 3 * nj, 3 * nj)?.reshape((b, nj, 3, 1))?;

        // 2. Rotations of all 16 joints, [B, 16, 9].
        let fingers = rodrigues(&self.hand_pose_axis_angle(params)?.reshape((b * (nj - 1), 3))?)?;
        let rot = Tensor::cat(
            &[
                &params.rotation_matrix()?.unsqueeze(1)?,
                &fingers.reshape((b, nj - 1, 9))?,
            ],
            1,
        )?;

        // 3. Blend coefficients of the rest-pose vertices: β, then vec(R_1..15 − I) for the
        //    pose correctives (docs/method.md "Hand model").
        let coeffs = if self.has_posedirs {
            let feature = rot
                .narrow(1, 1, nj - 1)?
                .broadcast_sub(&self.eye)?
                .reshape((b, (nj - 1) * 9))?;
            Tensor::cat(&[&params.betas, &feature], 1)?
        } else {
            params.betas.contiguous()?
        };

        // 4. Forward kinematics and the skinning transforms A_j = [G_R | G_t − G_R·J_j], with
        //    G_child = G_parent · [R_j | J_j − J_parent; 0 0 0 1]; G_t are the posed joints.
        let (a, g_t) = if fused {
            let out = rot
                .contiguous()?
                .apply_op2(&joints_rest.contiguous()?, Chain(self.parents))?;
            (out.narrow(2, 0, 12)?.contiguous()?, out.narrow(2, 12, 3)?)
        } else {
            self.chain_tensor_ops(&rot, &joints_rest, &offsets)?
        };

        // 5. The vertex stage: v = Σ_j w_j A_j [template + coeffs · dirs; 1] + transl.
        let vertices = if fused {
            coeffs.contiguous()?.apply_op3(
                &a.contiguous()?,
                &params.transl.contiguous()?,
                VertexStage::new(self.vertex_constants.clone()),
            )?
        } else {
            vertex_stage_tensor_ops(
                &self.vertex_dirs,
                &self.template,
                &self.weights,
                &coeffs,
                &a,
                &params.transl,
            )?
        };
        let transl = params.transl.unsqueeze(1)?;

        // 6. Joints: the chain's joint positions, optionally with the fingertip vertices.
        let mut joints = g_t.broadcast_add(&transl)?;
        if self.options.with_fingertips {
            joints = Tensor::cat(&[&joints, &vertices.index_select(&self.fingertips, 1)?], 1)?;
        }
        Ok(HandOutput { vertices, joints })
    }
}

impl ManoLayer {
    /// Forward kinematics as tensor operations (any device), one tree level at a time:
    /// `rot` [B, 16, 9], `joints_rest` [B, 16, 3], `offsets` [B, 16, 3, 1] →
    /// (A [B, 16, 12], posed joints [B, 16, 3]).
    fn chain_tensor_ops(
        &self,
        rot: &Tensor,
        joints_rest: &Tensor,
        offsets: &Tensor,
    ) -> Result<(Tensor, Tensor), ManoError> {
        let (b, nj, _) = rot.dims3()?;
        let local = Tensor::cat(&[&rot.reshape((b, nj, 3, 3))?, offsets], 3)?; // [B, 16, 3, 4]
        let mut global = local.narrow(1, 0, 1)?.contiguous()?; // the root, [B, 1, 3, 4]
        for level in &self.levels {
            let parent = global.index_select(&level.parent_rows, 1)?;
            let child = local.index_select(&level.joints, 1)?;
            let p_rot = parent.narrow(3, 0, 3)?;
            let p_t = parent.narrow(3, 3, 1)?;
            let rotated = compose3x3(&p_rot, &child)?; // R_p · [R_j | t_j]
            let shift = Tensor::cat(
                &[
                    &Tensor::zeros((b, p_t.dims()[1], 3, 3), rot.dtype(), p_t.device())?,
                    &p_t,
                ],
                3,
            )?;
            global = Tensor::cat(&[&global, &(rotated + shift)?], 1)?;
        }
        let global = global.index_select(&self.level_to_joint, 1)?; // joint order
        let g_rot = global.narrow(3, 0, 3)?;
        let g_t = global.narrow(3, 3, 1)?.squeeze(3)?;
        let moved_rest = g_rot.broadcast_mul(&joints_rest.unsqueeze(2)?)?.sum(3)?;
        let a = Tensor::cat(&[&g_rot, &(&g_t - moved_rest)?.unsqueeze(3)?], 3)?.reshape((b, nj, 12))?;
        Ok((a, g_t))
    }
}

/// Batched product of 3×3 rotations with 3×4 transforms by broadcasting (cheaper than a
/// matrix-multiply call per tiny matrix): `r` [B, n, 3, 3], `m` [B, n, 3, 4] → [B, n, 3, 4].
fn compose3x3(r: &Tensor, m: &Tensor) -> candle_core::Result<Tensor> {
    // out[i, j] = Σ_k r[i, k] m[k, j]: r as [.., 3, 3, 1] times m as [.., 1, 3, 4], summed over k.
    r.unsqueeze(D::Minus1)?.broadcast_mul(&m.unsqueeze(2)?)?.sum(3)
}

impl HandOutput {
    /// The hands as CPU meshes (f32), one per batch element.
    pub fn to_meshes(&self, faces: &[[u32; 3]]) -> Result<Vec<grasptta_geometry::Mesh>, ManoError> {
        let verts: Vec<Vec<Vec<f32>>> = self.vertices.to_dtype(DType::F32)?.to_device(&Device::Cpu)?.to_vec3()?;
        Ok(verts
            .into_iter()
            .map(|vs| grasptta_geometry::Mesh {
                vertices: vs.into_iter().map(|p| [p[0], p[1], p[2]]).collect(),
                triangles: faces.to_vec(),
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    /// The fused CPU vertex stage and the tensor-operation form (used on other devices) agree
    /// in value and in the gradient of every parameter group.
    #[test]
    fn fused_and_tensor_op_vertex_stages_agree() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/mano/fake_MANO_RIGHT.pkl");
        let model = crate::import::import_pickle(&path, None).unwrap();
        let dev = Device::Cpu;
        for ignore_betas in [false, true] {
            let opts = LayerOptions {
                ignore_betas,
                ..LayerOptions::reference()
            };
            let layer = ManoLayer::new(&model, opts, DType::F64, &dev).unwrap();
            let vars: Vec<Var> = [10, 3, 45, 3]
                .iter()
                .map(|&w| Var::from_tensor(&(Tensor::randn(0f64, 1.0, (3, w), &dev).unwrap() * 0.5).unwrap()).unwrap())
                .collect();
            let t: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
            let p = ManoParams::new(
                t[0].clone(),
                t[1].clone(),
                t[2].clone(),
                t[3].clone(),
                PoseSpace::Pca(45),
            )
            .unwrap();
            let w = Tensor::randn(0f64, 1.0, (3, 778, 3), &dev).unwrap();
            let run = |fused: bool| {
                let out = layer.forward_impl(&p, fused).unwrap();
                let loss = (&out.vertices * &w).unwrap().sum_all().unwrap();
                let grads = loss.backward().unwrap();
                let g: Vec<Vec<f64>> = vars
                    .iter()
                    .map(|v| {
                        grads
                            .get(v.as_tensor())
                            .unwrap()
                            .flatten_all()
                            .unwrap()
                            .to_vec1()
                            .unwrap()
                    })
                    .collect();
                (out.vertices.flatten_all().unwrap().to_vec1::<f64>().unwrap(), g)
            };
            let (va, ga) = run(true);
            let (vb, gb) = run(false);
            for (a, b) in va.iter().zip(&vb) {
                assert!((a - b).abs() < 1e-12);
            }
            for (x, y) in ga.iter().flatten().zip(gb.iter().flatten()) {
                assert!((x - y).abs() < 1e-9 * (1.0 + y.abs()), "{x} vs {y}");
            }
        }
    }
}
