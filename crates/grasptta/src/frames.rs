//! The frames the networks see an object in, grasp by grasp, and the way back from each into the
//! mesh's own frame.

use candle_core::DType;
use grasptta_geometry::frame::{HalfTurn, RigidMotion};
use grasptta_geometry::query::MeshQuery;
use grasptta_geometry::Mesh;
use grasptta_mano::{ManoLayer, ManoModel, ManoParams};
use grasptta_pointnet::{ObjectFrame, ObjectPoints, PlacedObject};
use rand::seq::SliceRandom;
use rand::SeedableRng;

use crate::error::{Error, Result};

/// In which frames the networks see an object, grasp by grasp. The canonical frame fixes the
/// object's axes, but their signs only by third moments, which sampling decides on a nearly
/// symmetric object; and the GraspCVAE puts every grasp of one frame in about one place
/// (docs/experiments/generator.md "The prior stage collapses the placement"). The four sign choices
/// ([`HalfTurn`]) are equally canonical, and the network grasps as well in each.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Frames {
    /// Each grasp in one of the four sign choices, as evenly as the number of grasps allows,
    /// in an order drawn from the seed: up to four placements per object.
    #[default]
    PerGrasp,
    /// Every grasp in the sign choice that [`grasptta_geometry::frame::canonical_frame`] picks.
    Fixed,
}

impl Frames {
    /// The turn after the canonical frame of each of `k` grasps drawn with `seed`; no turns for
    /// networks trained in the `centred` frame, which saw objects in every orientation.
    pub fn turns(self, frame: ObjectFrame, k: usize, seed: u64) -> Vec<HalfTurn> {
        if self == Frames::Fixed || frame != ObjectFrame::Canonical {
            return vec![HalfTurn::None; k];
        }
        let mut turns: Vec<HalfTurn> = (0..k).map(|i| HalfTurn::ALL[i % 4]).collect();
        // A stream of its own (the latents and the TTA batch use the seed itself).
        turns.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x7475_726e));
        turns
    }
}

/// One object as each of K grasps sees it: the object in each frame used, and which frame each
/// grasp is in.
pub(crate) struct GraspFrames {
    /// The object placed in each frame used (the base placement turned).
    pub frames: Vec<PlacedObject>,
    /// For each grasp, its frame's index in `frames`.
    rows: Vec<usize>,
}

impl GraspFrames {
    pub fn new(placed: &PlacedObject, turns: &[HalfTurn]) -> Result<Self> {
        let used: Vec<HalfTurn> = HalfTurn::ALL.into_iter().filter(|t| turns.contains(t)).collect();
        let rows = turns
            .iter()
            .map(|t| used.iter().position(|u| u == t).expect("every turn is used"))
            .collect();
        let frames = used
            .iter()
            .map(|&t| placed.turned(t))
            .collect::<candle_core::Result<_>>()?;
        Ok(GraspFrames { frames, rows })
    }

    /// The points the networks see: a batch of one when every grasp shares a frame, else one
    /// row per grasp.
    pub fn points(&self) -> Result<ObjectPoints> {
        if let [one] = &self.frames[..] {
            return Ok(one.points.clone());
        }
        let clouds: Vec<&ObjectPoints> = self.frames.iter().map(|f| &f.points).collect();
        Ok(ObjectPoints::cat(&clouds)?.rows(&self.rows)?)
    }

    /// Each of `surfaces` (one per frame) as [`Self::points`] lays them out.
    pub fn per_grasp<'a>(&self, surfaces: &'a [MeshQuery]) -> Vec<&'a MeshQuery> {
        match surfaces {
            [one] => vec![one],
            _ => self.rows.iter().map(|&r| &surfaces[r]).collect(),
        }
    }

    /// For each grasp, the motion from its frame back into the mesh's own.
    pub fn backs(&self) -> Vec<RigidMotion> {
        self.rows.iter().map(|&r| self.frames[r].motion.inverse()).collect()
    }
}

/// Hand meshes of K parameter vectors (networks' frame), hand i moved by `backs[i]` into the
/// mesh's frame.
pub(crate) fn hand_meshes(layer: &ManoLayer, params: &ManoParams, backs: &[RigidMotion]) -> Result<Vec<Mesh>> {
    let mut meshes = layer.forward(params)?.to_meshes(layer.faces())?;
    for (m, back) in meshes.iter_mut().zip(backs) {
        for v in &mut m.vertices {
            *v = back.apply_f32(*v);
        }
    }
    Ok(meshes)
}

/// Rows of a [K, 61] parameter tensor (networks' frame), row i moved by `backs[i]` into the
/// mesh's frame: they give the hands of [`hand_meshes`].
pub(crate) fn parameter_rows(params: &ManoParams, model: &ManoModel, backs: &[RigidMotion]) -> Result<Vec<Vec<f32>>> {
    use grasptta_mano::reference_layout::{moved, LEN};
    let rows: Vec<Vec<f32>> = params.to_reference_vector()?.to_dtype(DType::F32)?.to_vec2()?;
    rows.into_iter()
        .zip(backs)
        .map(|(r, back)| {
            let r: [f32; LEN] = r
                .try_into()
                .map_err(|_| Error::Invalid("a parameter row is not 61 long".into()))?;
            Ok(moved(&r, model, back).to_vec())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn per_grasp_frames_are_balanced_seeded_and_only_for_canonical_weights() {
        let count = |t: &[HalfTurn], h: HalfTurn| t.iter().filter(|&&x| x == h).count();
        let turns = Frames::PerGrasp.turns(ObjectFrame::Canonical, 10, 3);
        for h in HalfTurn::ALL {
            assert!((2..=3).contains(&count(&turns, h)), "{turns:?}");
        }
        assert_eq!(turns, Frames::PerGrasp.turns(ObjectFrame::Canonical, 10, 3));
        assert_ne!(turns, Frames::PerGrasp.turns(ObjectFrame::Canonical, 10, 4));
        for (frames, frame) in [
            (Frames::Fixed, ObjectFrame::Canonical),
            (Frames::PerGrasp, ObjectFrame::Centred),
        ] {
            assert_eq!(frames.turns(frame, 5, 3), vec![HalfTurn::None; 5]);
        }
    }

    #[test]
    fn each_grasps_points_go_back_to_the_same_samples_of_the_mesh() {
        let mesh = grasptta_geometry::shapes::uv_sphere([0.3, -0.1, 0.2], 0.04, 8, 16);
        let placed = ObjectFrame::Canonical
            .place(&mesh, 32, 1, DType::F32, &Device::Cpu)
            .unwrap();
        let turns = [HalfTurn::Z, HalfTurn::None, HalfTurn::Z, HalfTurn::X];
        let frames = GraspFrames::new(&placed, &turns).unwrap();
        assert_eq!(frames.frames.len(), 3);
        let points: Vec<Vec<Vec<f32>>> = frames.points().unwrap().xyz().to_vec3().unwrap();
        let samples: Vec<Vec<f32>> = placed.points.xyz().squeeze(0).unwrap().to_vec2().unwrap();
        let base_back = placed.motion.inverse();
        for (i, back) in frames.backs().iter().enumerate() {
            // Row i is turned as grasp i's turn says (x and y negated by a half-turn about z).
            let sign = turns[i].motion().rotation;
            for (p, q) in points[i].iter().zip(&samples) {
                assert!((0..3).all(|k| p[k] == sign[4 * k] as f32 * q[k]), "grasp {i}");
                let (a, b) = (
                    back.apply_f32([p[0], p[1], p[2]]),
                    base_back.apply_f32([q[0], q[1], q[2]]),
                );
                assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-6), "grasp {i}: {a:?} vs {b:?}");
            }
        }
        let one = GraspFrames::new(&placed, &[HalfTurn::None; 3]).unwrap();
        assert_eq!(one.points().unwrap().batch(), 1);
    }
}
