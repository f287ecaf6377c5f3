//! The two object-side tensors that cross crate boundaries (docs/method.md "Types at the boundaries"):
//! [`ObjectPoints`], what both networks read, and [`ContactMap`], what ContactNet predicts and
//! what a hand induces. Their constructors check shapes, so a wrong layout fails where it is
//! made.

use std::collections::HashMap;

use candle_core::{DType, Device, Result, Tensor};
use grasptta_geometry::frame::{canonical_frame, HalfTurn, RigidMotion};
use grasptta_geometry::sampling::sample_surface;
use grasptta_geometry::Mesh;
use serde::{Deserialize, Serialize};

use crate::{Checkpoint, CheckpointError};

/// The frame in which a network sees objects (and their hands). A network is trained in one,
/// records it in its weights ([`ObjectFrame::KEY`]), and must be given objects in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObjectFrame {
    /// The object's bounding box centred at the origin, its orientation as given: the
    /// reference's convention, and what weights without the key were trained in.
    #[default]
    Centred,
    /// The object's canonical frame ([`canonical_frame`]: principal axes, longest along x,
    /// then the bounding box of its points centred): its given orientation no longer matters.
    Canonical,
}

impl ObjectFrame {
    /// The safetensors metadata key that records a network's frame.
    pub const KEY: &'static str = "grasptta.object_frame";

    /// `centred` or `canonical`.
    pub fn name(self) -> &'static str {
        match self {
            ObjectFrame::Centred => "centred",
            ObjectFrame::Canonical => "canonical",
        }
    }

    /// Parses [`name`](Self::name).
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "centred" => Some(ObjectFrame::Centred),
            "canonical" => Some(ObjectFrame::Canonical),
            _ => None,
        }
    }

    /// The frame `checkpoint` was trained in (centred when it does not say).
    pub fn of_checkpoint(checkpoint: &Checkpoint) -> std::result::Result<Self, CheckpointError> {
        match checkpoint.metadata.get(Self::KEY) {
            None => Ok(ObjectFrame::Centred),
            Some(v) => Self::parse(v).ok_or_else(|| CheckpointError::Mismatch {
                file: checkpoint.path.clone(),
                reason: format!("unknown {} '{v}' (centred or canonical)", Self::KEY),
            }),
        }
    }

    /// The metadata that records this frame in saved weights.
    pub fn metadata(self) -> HashMap<String, String> {
        HashMap::from([(Self::KEY.to_string(), self.name().to_string())])
    }

    /// The motion from an object's own frame into this one, given points on its surface
    /// (metres): the translation to the points' bounding-box centre, or [`canonical_frame`].
    pub fn motion_of_points(self, points: &[[f32; 3]]) -> RigidMotion {
        match self {
            ObjectFrame::Canonical => canonical_frame(points),
            ObjectFrame::Centred => RigidMotion::centring(points),
        }
    }

    /// `mesh` (metres, its own frame) placed in this frame with `n` surface points drawn with
    /// `seed`, as a batch of one: centred by the mesh's bounding box, or turned into the
    /// canonical frame of the drawn points. The scale channel is the placed mesh's
    /// bounding-box diagonal.
    pub fn place(self, mesh: &Mesh, n: usize, seed: u64, dtype: DType, device: &Device) -> Result<PlacedObject> {
        let motion = match self {
            ObjectFrame::Centred => RigidMotion::centring(&mesh.vertices),
            ObjectFrame::Canonical => canonical_frame(&sample_surface(mesh, n, seed).points),
        };
        let placed = Mesh {
            vertices: mesh.vertices.iter().map(|v| motion.apply_f32(*v)).collect(),
            triangles: mesh.triangles.clone(),
        };
        let points = ObjectPoints::sample(&placed, n, seed, dtype, device)?;
        Ok(PlacedObject {
            mesh: placed,
            points,
            motion,
        })
    }
}

/// An object placed in the networks' frame by [`ObjectFrame::place`].
#[derive(Debug, Clone)]
pub struct PlacedObject {
    /// The mesh in the networks' frame, metres.
    pub mesh: Mesh,
    /// Its sampled points and scale, [1, N, 3] and `[1]`.
    pub points: ObjectPoints,
    /// The motion from the mesh's own frame into the networks' (its inverse brings hands back).
    pub motion: RigidMotion,
}

impl PlacedObject {
    /// The same object and points after `turn` (one of the canonical frame's other sign
    /// choices, [`HalfTurn`]): mesh and points rotated, the scale unchanged, the motion from the
    /// mesh's own frame followed by the turn.
    pub fn turned(&self, turn: HalfTurn) -> Result<PlacedObject> {
        let r = turn.motion();
        let mesh = Mesh {
            vertices: self.mesh.vertices.iter().map(|v| r.apply_f32(*v)).collect(),
            triangles: self.mesh.triangles.clone(),
        };
        let xyz = self.points.xyz();
        let diagonal: Vec<f64> = [0, 4, 8].map(|k| r.rotation[k]).to_vec();
        let signs = Tensor::new(diagonal, xyz.device())?.to_dtype(xyz.dtype())?;
        let points = ObjectPoints::new(xyz.broadcast_mul(&signs)?, self.points.scale().clone())?;
        Ok(PlacedObject {
            mesh,
            points,
            motion: r.after(&self.motion),
        })
    }
}

/// Object point clouds: xyz [B, N, 3] in metres in the frame the networks see, and each
/// object's scale `[B]` (its bounding-box diagonal, metres), the object encoder's 4th channel.
#[derive(Debug, Clone)]
pub struct ObjectPoints {
    xyz: Tensor,
    scale: Tensor,
}

impl ObjectPoints {
    /// Checks `xyz` [B, N, 3] and `scale` `[B]` (same dtype and device, N ≥ 1).
    pub fn new(xyz: Tensor, scale: Tensor) -> Result<Self> {
        let (b, n, c) = xyz.dims3()?;
        if c != 3 || n == 0 {
            candle_core::bail!("object points must be [B, N ≥ 1, 3], got {:?}", xyz.dims());
        }
        if scale.dims() != [b] {
            candle_core::bail!("object scale must be [{b}], got {:?}", scale.dims());
        }
        let scale = scale.to_dtype(xyz.dtype())?;
        if !scale.device().same_device(xyz.device()) {
            candle_core::bail!("object points and scale are on different devices");
        }
        Ok(ObjectPoints { xyz, scale })
    }

    /// Clouds whose scale is their own bounding-box diagonal (when no mesh is at hand).
    pub fn from_xyz(xyz: Tensor) -> Result<Self> {
        let scale = bounding_box_diagonal(&xyz)?;
        Self::new(xyz, scale)
    }

    /// `n` surface points of `mesh` drawn with `seed`, the scale from the mesh's own bounding
    /// box (as the grasp sets store it), as a batch of one: [1, n, 3] in `dtype`.
    pub fn sample(mesh: &Mesh, n: usize, seed: u64, dtype: DType, device: &Device) -> Result<Self> {
        let points: Vec<f32> = sample_surface(mesh, n, seed).points.into_iter().flatten().collect();
        let xyz = Tensor::from_vec(points, (1, n, 3), device)?.to_dtype(dtype)?;
        let scale = Tensor::new(&[mesh.bounding_box_diagonal()], device)?.to_dtype(dtype)?;
        Self::new(xyz, scale)
    }

    /// Object points, [B, N, 3], metres.
    pub fn xyz(&self) -> &Tensor {
        &self.xyz
    }

    /// Object scales, `[B]`, metres.
    pub fn scale(&self) -> &Tensor {
        &self.scale
    }

    /// Batch size B.
    pub fn batch(&self) -> usize {
        self.xyz.dims()[0]
    }

    /// Points per object N.
    pub fn len(&self) -> usize {
        self.xyz.dims()[1]
    }

    /// Never true: a cloud has at least one point.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// An encoder's input with `channels` per point: 3 → xyz; 4 → xyz and the scale
    /// repeated on every point (docs/method.md "Networks"), [B, N, channels].
    pub fn input(&self, channels: usize) -> Result<Tensor> {
        match channels {
            3 => Ok(self.xyz.clone()),
            4 => {
                let (b, n, _) = self.xyz.dims3()?;
                let s = self.scale.reshape((b, 1, 1))?.broadcast_as((b, n, 1))?;
                Tensor::cat(&[&self.xyz, &s], 2)
            }
            c => candle_core::bail!("object encoders take 3 (xyz) or 4 (xyz, scale) channels, not {c}"),
        }
    }

    /// The clouds repeated `k` times along the batch: [B·k, N, 3] (each cloud's copies adjacent).
    pub fn repeat(&self, k: usize) -> Result<Self> {
        let (b, n, _) = self.xyz.dims3()?;
        let xyz = self
            .xyz
            .unsqueeze(1)?
            .broadcast_as((b, k, n, 3))?
            .reshape((b * k, n, 3))?;
        let scale = self.scale.unsqueeze(1)?.broadcast_as((b, k))?.reshape(b * k)?;
        Self::new(xyz, scale)
    }

    /// The clouds at `rows` in that order (a row may repeat): [rows.len(), N, 3].
    pub fn rows(&self, rows: &[usize]) -> Result<Self> {
        let b = self.batch();
        if let Some(&r) = rows.iter().find(|&&r| r >= b) {
            candle_core::bail!("row {r} of a batch of {b} clouds");
        }
        let ids = Tensor::from_vec(
            rows.iter().map(|&r| r as u32).collect::<Vec<_>>(),
            rows.len(),
            self.xyz.device(),
        )?;
        Self::new(self.xyz.index_select(&ids, 0)?, self.scale.index_select(&ids, 0)?)
    }

    /// The batches of `clouds` one after another (same N, dtype and device).
    pub fn cat(clouds: &[&ObjectPoints]) -> Result<Self> {
        let xyz: Vec<&Tensor> = clouds.iter().map(|c| &c.xyz).collect();
        let scale: Vec<&Tensor> = clouds.iter().map(|c| &c.scale).collect();
        Self::new(Tensor::cat(&xyz, 0)?, Tensor::cat(&scale, 0)?)
    }

    /// Every cloud moved by its own offset `t` [B, 3] (metres); the scale is unchanged.
    pub fn translated(&self, t: &Tensor) -> Result<Self> {
        let b = self.batch();
        if t.dims() != [b, 3] {
            candle_core::bail!("translations must be [{b}, 3], got {:?}", t.dims());
        }
        let xyz = self.xyz.broadcast_add(&t.to_dtype(self.xyz.dtype())?.unsqueeze(1)?)?;
        Self::new(xyz, self.scale.clone())
    }
}

/// Contact maps: one value in [0, 1] per object point, [B, N] (1 at contact).
#[derive(Debug, Clone)]
pub struct ContactMap(Tensor);

impl ContactMap {
    /// Checks that `values` is [B, N] with every value finite and in [0, 1].
    pub fn new(values: Tensor) -> Result<Self> {
        values.dims2()?;
        let lo = values.min_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        let hi = values.max_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        // The sum is NaN when any value is, whatever min and max make of NaN.
        let sum = values.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        if !(lo >= 0.0 && hi <= 1.0 && sum.is_finite()) {
            candle_core::bail!("a contact map's values lie in [0, 1], got [{lo}, {hi}]");
        }
        Ok(ContactMap(values))
    }

    /// The values, [B, N].
    pub fn values(&self) -> &Tensor {
        &self.0
    }

    /// Each map divided by its own maximum (docs/method.md "Contact quantities": the TTA target), no
    /// gradient; an all-zero map stays zero.
    pub fn normalised(&self) -> Result<ContactMap> {
        let max = self.0.detach().max_keepdim(1)?.clamp(1e-12, f64::INFINITY)?;
        Ok(ContactMap(self.0.detach().broadcast_div(&max)?))
    }
}

/// The bounding-box diagonal of each cloud `points` [B, N, 3] → `[B]`, metres.
pub fn bounding_box_diagonal(points: &Tensor) -> Result<Tensor> {
    (points.max(1)? - points.min(1)?)?.sqr()?.sum(1)?.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_channel_repeats_each_objects_diagonal() {
        let dev = Device::Cpu;
        let xyz = Tensor::new(&[[[0f32, 0., 0.], [0.3, 0.4, 0.]], [[1., 1., 1.], [1., 1., 2.]]], &dev).unwrap();
        let obj = ObjectPoints::from_xyz(xyz).unwrap();
        assert_eq!(obj.scale().to_vec1::<f32>().unwrap(), vec![0.5, 1.0]);
        let input: Vec<Vec<Vec<f32>>> = obj.input(4).unwrap().to_vec3().unwrap();
        assert_eq!(input[0][1], vec![0.3, 0.4, 0.0, 0.5]);
        assert_eq!(input[1][0], vec![1.0, 1.0, 1.0, 1.0]);
        assert!(obj.input(5).is_err());
        let moved = obj
            .translated(&Tensor::new(&[[1f32, 0., 0.], [0., 0., -1.]], &dev).unwrap())
            .unwrap();
        assert_eq!(moved.xyz().to_vec3::<f32>().unwrap()[1][1], vec![1.0, 1.0, 1.0]);
        let rep = obj.repeat(2).unwrap();
        assert_eq!(rep.scale().to_vec1::<f32>().unwrap(), vec![0.5, 0.5, 1.0, 1.0]);
        let picked = ObjectPoints::cat(&[&obj, &obj]).unwrap().rows(&[3, 0, 0]).unwrap();
        assert_eq!(picked.scale().to_vec1::<f32>().unwrap(), vec![1.0, 0.5, 0.5]);
        assert_eq!(picked.xyz().to_vec3::<f32>().unwrap()[0][1], vec![1.0, 1.0, 2.0]);
        assert!(obj.rows(&[2]).is_err());
        assert!(ObjectPoints::new(Tensor::zeros((2, 4, 4), DType::F32, &dev).unwrap(), obj.scale().clone()).is_err());
    }

    #[test]
    fn a_turned_object_keeps_its_samples_and_its_motion_says_where_they_came_from() {
        let dev = Device::Cpu;
        let mesh = Mesh {
            vertices: vec![[0.1, 0.0, 0.0], [0.2, 0.05, 0.0], [0.1, 0.0, 0.03], [0.15, 0.1, 0.02]],
            triangles: vec![[0, 1, 2], [0, 3, 1], [1, 3, 2], [0, 2, 3]],
        };
        let placed = ObjectFrame::Canonical.place(&mesh, 64, 3, DType::F32, &dev).unwrap();
        for turn in HalfTurn::ALL {
            let t = placed.turned(turn).unwrap();
            assert_eq!(
                t.points.scale().to_vec1::<f32>().unwrap(),
                placed.points.scale().to_vec1::<f32>().unwrap()
            );
            // Each turned point is the motion of the point the first placement drew, taken
            // back to the mesh's own frame: the turned frame's motion maps it there.
            let (a, b): (Vec<Vec<f32>>, Vec<Vec<f32>>) = (
                placed.points.xyz().squeeze(0).unwrap().to_vec2().unwrap(),
                t.points.xyz().squeeze(0).unwrap().to_vec2().unwrap(),
            );
            let (back, back_turned) = (placed.motion.inverse(), t.motion.inverse());
            for (p, q) in a.iter().zip(&b) {
                let (p, q) = (
                    back.apply_f32([p[0], p[1], p[2]]),
                    back_turned.apply_f32([q[0], q[1], q[2]]),
                );
                assert!((0..3).all(|k| (p[k] - q[k]).abs() < 1e-6), "{turn:?}: {p:?} vs {q:?}");
            }
            for (v, w) in mesh.vertices.iter().zip(&t.mesh.vertices) {
                let w = back_turned.apply_f32(*w);
                assert!((0..3).all(|k| (v[k] - w[k]).abs() < 1e-6), "{turn:?}: {v:?} vs {w:?}");
            }
        }
    }

    #[test]
    fn contact_maps_are_checked_and_normalised_per_sample() {
        let dev = Device::Cpu;
        assert!(ContactMap::new(Tensor::new(&[[0.5f32, 1.5]], &dev).unwrap()).is_err());
        assert!(ContactMap::new(Tensor::new(&[[0.5f32, f32::NAN]], &dev).unwrap()).is_err());
        let m = ContactMap::new(Tensor::new(&[[0.1f32, 0.4], [0.0, 0.0]], &dev).unwrap()).unwrap();
        let n: Vec<Vec<f32>> = m.normalised().unwrap().values().to_vec2().unwrap();
        assert_eq!(n, vec![vec![0.25, 1.0], vec![0.0, 0.0]]);
    }
}
