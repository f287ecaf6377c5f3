//! HO-3D (Hampali et al. 2020) into a grasp set. The layout (docs/method.md "Data"):
//! `ROOT/<split>/<sequence>/meta/<frame>.pkl`, a pickled dict per frame with `handPose` (48
//! axis-angle values, global rotation first, flat hand mean), `handTrans`, `handBeta` (10),
//! `objRot` (Rodrigues vector), `objTrans`, `objName`, all in the camera's OpenGL frame; the
//! objects are YCB meshes `MODELS/<objName>/textured_simple.obj` in metres.
//!
//! Each annotated frame becomes one grasp in the object's own frame, x ↦ R_objᵀ (x − t_obj):
//! hand and object share the camera frame, so the OpenGL flip cancels there. The MANO
//! parameters move with it (see `batches::transform`) and the finger pose is stored as PCA
//! coefficients of the hand model, which must span every pose (MANO's do; the procedural
//! hand's do not). Frames without a hand (the evaluation split's) are skipped.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use grasptta_geometry::contact::point_contact_map;
use grasptta_geometry::io::read_mesh;
use grasptta_mano::import::to_array;
use grasptta_mano::pickle::{parse, Value};
use grasptta_mano::rodrigues::axis_angle_to_matrix;
use grasptta_mano::{ManoLayer, ManoModel, ManoParams, PoseSpace};

use crate::batches::transform;
use crate::objects::Split;
use crate::shards::{
    annotation_layer, invalid, ConvertOptions, DataError, Grasp, HandRef, Manifest, PreparedObject, SetWriter,
};
use grasptta_geometry::frame::RigidMotion;

/// One annotated frame, camera frame, metres and radians.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// `handPose`: global rotation then 45 finger values, axis-angle, flat hand mean.
    pub hand_pose: [f64; 48],
    /// `handTrans`.
    pub hand_trans: [f64; 3],
    /// `handBeta`.
    pub hand_beta: [f64; 10],
    /// `objRot`, Rodrigues vector.
    pub obj_rot: [f64; 3],
    /// `objTrans`.
    pub obj_trans: [f64; 3],
    /// `objName`, the YCB model's folder.
    pub obj_name: String,
}

fn fixed<const N: usize>(meta: &Value, key: &str, path: &Path) -> Result<[f64; N], DataError> {
    let v = meta
        .dict_get(key)
        .ok_or_else(|| invalid(path, format!("no '{key}': not an HO-3D meta file")))?;
    let a = to_array(&v, key).map_err(|e| invalid(path, e.to_string()))?;
    if let Some(x) = a.data.iter().find(|x| !x.is_finite()) {
        return Err(invalid(path, format!("'{key}' holds {x}: a broken annotation")));
    }
    a.data
        .as_slice()
        .try_into()
        .map_err(|_| invalid(path, format!("'{key}' has shape {:?}, expected {N} values", a.shape)))
}

/// Reads one meta pickle; `None` for a frame without a hand annotation.
pub fn read_meta(path: &Path) -> Result<Option<Frame>, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::Io {
        file: path.to_path_buf(),
        cause: e.to_string(),
    })?;
    let meta = parse(&bytes).map_err(|e| invalid(path, e.to_string()))?;
    if !matches!(meta, Value::Dict(_)) {
        return Err(invalid(path, format!("a {}, not an HO-3D meta dict", meta.kind())));
    }
    if matches!(meta.dict_get("handPose"), None | Some(Value::None)) {
        return Ok(None);
    }
    let obj_name = meta
        .dict_get("objName")
        .and_then(|v| v.as_text())
        .ok_or_else(|| invalid(path, "no 'objName' text"))?;
    Ok(Some(Frame {
        hand_pose: fixed(&meta, "handPose", path)?,
        hand_trans: fixed(&meta, "handTrans", path)?,
        hand_beta: fixed(&meta, "handBeta", path)?,
        obj_rot: fixed(&meta, "objRot", path)?,
        obj_trans: fixed(&meta, "objTrans", path)?,
        obj_name,
    }))
}

/// The meta files of `split`, sorted by sequence then frame.
pub fn meta_files(root: &Path, split: &str) -> Result<Vec<PathBuf>, DataError> {
    let dir = root.join(split);
    let io = |e: std::io::Error, f: &Path| DataError::Io {
        file: f.to_path_buf(),
        cause: e.to_string(),
    };
    if !dir.is_dir() {
        return Err(invalid(root, format!("no '{split}' folder here: not an HO-3D root")));
    }
    let mut files = Vec::new();
    for seq in std::fs::read_dir(&dir).map_err(|e| io(e, &dir))? {
        let meta = seq.map_err(|e| io(e, &dir))?.path().join("meta");
        if let Ok(entries) = std::fs::read_dir(&meta) {
            files.extend(
                entries
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("pkl")),
            );
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(invalid(&dir, "no <sequence>/meta/*.pkl here: not an HO-3D split"));
    }
    Ok(files)
}

/// Converts HO-3D at `root` (YCB meshes under `models`) into a grasp set at `out`, with `model`
/// (the MANO model HO-3D was annotated with). Every grasp goes to the `test` split: HO-3D is
/// an evaluation set for this method.
pub fn convert(
    root: &Path,
    models: &Path,
    model: &ManoModel,
    out: &Path,
    options: &ConvertOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<Manifest, DataError> {
    let files = meta_files(root, &options.split)?;
    let err = |e: &dyn std::fmt::Display| invalid(out, e.to_string());
    let layer = annotation_layer(model).map_err(|e| err(&e))?;
    let hand = HandRef::of(model).map_err(|e| err(&e))?;
    let settings = serde_json::json!({"source": "ho3d", "split": options.split, "every": options.every});
    let mut writer = SetWriter::create(out, hand, options.points, settings, 0, options.per_shard)?;
    let mut objects: BTreeMap<String, PreparedObject> = BTreeMap::new();
    let mut annotated = 0usize;
    for (i, file) in files.iter().enumerate() {
        progress(i, files.len());
        let Some(frame) = read_meta(file)? else { continue };
        annotated += 1;
        if (annotated - 1) % options.every.max(1) != 0 {
            continue;
        }
        if !objects.contains_key(&frame.obj_name) {
            let mesh_path = models.join(&frame.obj_name).join("textured_simple.obj");
            let mesh = read_mesh(&mesh_path).map_err(|e| err(&e))?;
            let id = writer.add_object(pathdiff(&mesh_path, out), Some(frame.obj_name.clone()), Split::Test);
            let prepared = PreparedObject::new(&mesh, id, options.points).map_err(|e| err(&e))?;
            objects.insert(frame.obj_name.clone(), prepared);
        }
        let PreparedObject { id, points, scale, ctx } = &objects[&frame.obj_name];
        let mut grasp = camera_grasp(&frame, model, &layer, *id, *scale, file)?;
        // Into the object's frame: R = R_objᵀ, d = −R_objᵀ t_obj.
        let object_pose = RigidMotion {
            rotation: axis_angle_to_matrix(frame.obj_rot),
            translation: frame.obj_trans,
        };
        transform(&mut grasp, model, &object_pose.inverse());
        grasp.object_points = points.clone();
        let mesh = grasptta_geometry::Mesh {
            vertices: grasp.hand_vertices.clone(),
            triangles: model.faces.clone(),
        };
        grasp.contact_map = point_contact_map(points, &mesh.vertices);
        grasp.metrics = ctx.evaluate(&mesh, Some(&model.fingers)).map_err(|e| err(&e))?;
        writer.add_grasp(grasp)?;
    }
    progress(files.len(), files.len());
    writer.finish()
}

/// `path` relative to `base` when it lies under it, else as given (absolute when it was).
fn pathdiff(path: &Path, base: &Path) -> String {
    let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    let (p, b) = (abs(path), abs(base));
    p.strip_prefix(&b)
        .map(|r| r.display().to_string())
        .unwrap_or_else(|_| p.display().to_string())
}

/// The frame's hand in the camera frame as a grasp without object points (they are in the
/// object's frame, where [`convert`] then moves the hand).
fn camera_grasp(
    frame: &Frame,
    model: &ManoModel,
    layer: &ManoLayer,
    object_id: u32,
    scale: f32,
    file: &Path,
) -> Result<Grasp, DataError> {
    let dev = Device::Cpu;
    let t = |v: &[f64], n: usize| Tensor::from_slice(v, (1, n), &dev);
    let tensor_err = |e: candle_core::Error| invalid(file, e.to_string());
    let params = ManoParams::new(
        t(&frame.hand_beta, 10).map_err(tensor_err)?,
        t(&frame.hand_pose[..3], 3).map_err(tensor_err)?,
        t(&frame.hand_pose[3..], 45).map_err(tensor_err)?,
        t(&frame.hand_trans, 3).map_err(tensor_err)?,
        PoseSpace::AxisAngle,
    )
    .map_err(|e| invalid(file, e.to_string()))?;
    let out = layer.forward(&params).map_err(|e| invalid(file, e.to_string()))?;
    let vertices = out
        .to_meshes(layer.faces())
        .map_err(|e| invalid(file, e.to_string()))?
        .remove(0)
        .vertices;
    let finger_pose: [f64; 45] = frame.hand_pose[3..].try_into().expect("45 values");
    let pca = model.pca_coefficients(&finger_pose);
    // The PCA coefficients must give the pose back, or the stored parameters would lie.
    let back: Vec<f64> = (0..45)
        .map(|j| (0..45).map(|i| pca[i] * model.hands_components[i * 45 + j]).sum())
        .collect();
    let worst = back
        .iter()
        .zip(&finger_pose)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    if worst > 1e-6 {
        return Err(invalid(
            file,
            format!(
                "the hand model '{}' cannot express this pose in its PCA space (off by {worst:.2e} rad): pass the MANO model HO-3D was annotated with (`grasptta hand import MANO_RIGHT.pkl`)",
                model.name
            ),
        ));
    }
    let global: [f64; 3] = frame.hand_pose[..3].try_into().expect("3 values");
    let mano_params = grasptta_mano::reference_layout::pack(&frame.hand_beta, &global, &pca, &frame.hand_trans);
    Ok(Grasp {
        object_id,
        object_points: Vec::new(),
        object_normals: Vec::new(),
        object_scale: scale,
        mano_params,
        hand_vertices: vertices,
        contact_map: Vec::new(),
        // Measured once the hand is in the object's frame.
        metrics: grasptta_metrics::GraspMetrics::default(),
    })
}
