//! The JSON parameter file of `grasptta hand export` (one hand):
//!
//! ```json
//! { "betas": [10 numbers, or fewer: the rest are 0],
//!   "global_orient": [3], "hand_pose": [45 axis-angle or k PCA coefficients], "transl": [3],
//!   "pose_space": "axis_angle" | "pca", "flat_hand_mean": true }
//! ```
//! Radians and metres. Missing fields are zero (`pose_space` defaults to `axis_angle`,
//! `flat_hand_mean` to `false`, MANO's default).

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::lbs::{LayerOptions, ManoParams, PoseSpace};
use crate::ManoError;

/// Parameters of one hand as read from JSON.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamsFile {
    /// Shape coefficients.
    #[serde(default)]
    pub betas: Vec<f64>,
    /// Global rotation, axis-angle, radians.
    #[serde(default)]
    pub global_orient: Option<[f64; 3]>,
    /// Finger pose: 45 axis-angle values or k PCA coefficients.
    #[serde(default)]
    pub hand_pose: Vec<f64>,
    /// Translation, metres.
    #[serde(default)]
    pub transl: Option<[f64; 3]>,
    /// "axis_angle" or "pca".
    #[serde(default)]
    pub pose_space: PoseSpaceName,
    /// Whether the zero pose is the flat hand.
    #[serde(default)]
    pub flat_hand_mean: bool,
}

/// The pose-space names of the JSON file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSpaceName {
    /// 45 axis-angle values.
    #[default]
    AxisAngle,
    /// PCA coefficients (as many as given).
    Pca,
}

impl ParamsFile {
    /// Reads, parses and [`ParamsFile::check`]s a file, naming it in errors.
    pub fn read(path: &std::path::Path) -> Result<Self, ManoError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ManoError::Io(format!("cannot read '{}': {e}", path.display())))?;
        let bad = |e: String| ManoError::Params(format!("'{}': {e}", path.display()));
        // serde would also take a JSON array as the fields in order, so `[]` would be a flat
        // hand at the origin: only an object is a parameter file.
        let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if !value.is_object() {
            return Err(bad(
                "a parameter file is a JSON object ({\"betas\": …}), not an array or a number".into(),
            ));
        }
        let params: ParamsFile = serde_json::from_value(value).map_err(|e| bad(e.to_string()))?;
        params.check().map_err(bad)?;
        Ok(params)
    }

    /// Refuses values no hand has: |β| ≤ 10 (MANO's shape space is a few units wide),
    /// rotations and pose values ≤ 100 in magnitude (radians, or PCA coefficients), |t| ≤ 10 m.
    pub fn check(&self) -> Result<(), String> {
        let fields: [(&str, &[f64], f64); 4] = [
            ("betas", &self.betas, 10.0),
            (
                "global_orient",
                self.global_orient.as_ref().map_or(&[], |v| v.as_slice()),
                100.0,
            ),
            ("hand_pose", &self.hand_pose, 100.0),
            ("transl", self.transl.as_ref().map_or(&[], |v| v.as_slice()), 10.0),
        ];
        for (name, values, limit) in fields {
            if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| v.is_nan() || v.abs() > limit) {
                return Err(format!("{name}[{i}] is {v}: values must lie in [−{limit}, {limit}]"));
            }
        }
        Ok(())
    }

    /// The layer options these parameters need.
    pub fn layer_options(&self) -> Result<LayerOptions, ManoError> {
        let pose_space = match self.pose_space {
            PoseSpaceName::AxisAngle => {
                if !self.hand_pose.is_empty() && self.hand_pose.len() != 45 {
                    return Err(ManoError::Params(format!(
                        "axis_angle hand_pose needs 45 values, got {}",
                        self.hand_pose.len()
                    )));
                }
                PoseSpace::AxisAngle
            }
            PoseSpaceName::Pca => {
                if self.hand_pose.is_empty() || self.hand_pose.len() > 45 {
                    return Err(ManoError::Params(format!(
                        "pca hand_pose needs 1 to 45 coefficients, got {}",
                        self.hand_pose.len()
                    )));
                }
                PoseSpace::Pca(self.hand_pose.len())
            }
        };
        Ok(LayerOptions {
            pose_space,
            flat_hand_mean: self.flat_hand_mean,
            ignore_betas: false,
            with_fingertips: true,
        })
    }

    /// Batch-of-one tensors for a model with `num_betas` shape components.
    pub fn to_params(&self, num_betas: usize, dtype: DType, device: &Device) -> Result<ManoParams, ManoError> {
        if self.betas.len() > num_betas {
            return Err(ManoError::Params(format!(
                "{} betas given, the model has {num_betas}",
                self.betas.len()
            )));
        }
        let space = self.layer_options()?.pose_space;
        let mut betas = self.betas.clone();
        betas.resize(num_betas, 0.0);
        let mut pose = self.hand_pose.clone();
        pose.resize(space.dim(), 0.0);
        let t = |v: &[f64]| -> Result<Tensor, ManoError> {
            Ok(Tensor::from_slice(v, (1, v.len()), device)?.to_dtype(dtype)?)
        };
        ManoParams::new(
            t(&betas)?,
            t(&self.global_orient.unwrap_or_default())?,
            t(&pose)?,
            t(&self.transl.unwrap_or_default())?,
            space,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(name: &str, text: &str) -> Result<ParamsFile, String> {
        let dir = std::env::temp_dir().join(format!("grasptta-params-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        ParamsFile::read(&path).map_err(|e| e.to_string())
    }

    #[test]
    fn only_an_object_of_plausible_numbers_is_a_parameter_file() {
        let ok = read(
            "ok.json",
            r#"{"betas": [0.5], "transl": [0.1, 0, -0.2], "hand_pose": []}"#,
        )
        .unwrap();
        assert_eq!(ok.transl, Some([0.1, 0.0, -0.2]));
        for (name, text, expect) in [
            ("empty_array.json", "[]", "JSON object"),
            ("number.json", "3", "JSON object"),
            (
                "far.json",
                r#"{"transl": [1e19, 0, 0]}"#,
                "transl[0] is 10000000000000000000",
            ),
            ("betas.json", r#"{"betas": [0, 0, 1e3]}"#, "betas[2]"),
            (
                "pose.json",
                r#"{"hand_pose": [1e300], "pose_space": "pca"}"#,
                "hand_pose[0]",
            ),
            ("nan.json", r#"{"transl": [NaN, 0, 0]}"#, "nan.json"),
        ] {
            let e = read(name, text).unwrap_err();
            assert!(e.contains(name) && e.contains(expect), "{name}: {e}");
        }
    }
}
