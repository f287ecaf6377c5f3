//! ObMan (Hasson et al. 2019) into a grasp set. The layout (docs/method.md "Data"): `ROOT/<split>/meta/
//! <id>.pkl`, a pickled dict per sample with `verts_3d` [778, 3] (the hand, metres, render
//! frame), `hand_pose` `[45]` (axis-angle finger pose, flat hand mean), `obj_path` (a ShapeNet
//! `model_normalized` path on the machine that made the data), `obj_scale` and
//! `affine_transform` (the object's pose after scaling); `z`, `trans`, `pose`, `shape` are
//! SMPL+H body values, not MANO's. The objects are ShapeNetCore.v2 meshes under `--shapenet`.
//!
//! Each sample becomes a grasp in the object's frame (the ShapeNet model scaled to metres):
//! x ↦ Rᵀ(x − t) for the affine (R, t); the render frame's flip cancels there. The metas carry
//! no MANO shape, global rotation or translation, so they are fitted to `verts_3d` with the
//! finger pose fixed: for fixed rotations MANO is affine in β, so the fit alternates Kabsch
//! (rotation, translation) with linear least squares (β) — exact for vertices MANO made, and
//! refused above 1 mm RMS (the wrong hand model).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use grasptta_geometry::contact::point_contact_map;
use grasptta_geometry::io::{read_mesh, write_mesh};
use grasptta_geometry::Mesh;
use grasptta_mano::import::to_array;
use grasptta_mano::pickle::{parse, Value};
use grasptta_mano::rodrigues::matrix_to_axis_angle;
use grasptta_mano::{ManoLayer, ManoModel, ManoParams, PoseSpace};

use crate::objects::Split;
use crate::shards::{
    annotation_layer, invalid, ConvertOptions, DataError, Grasp, HandRef, Manifest, PreparedObject, SetWriter,
};

/// One sample of ObMan, as read.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// `verts_3d`, metres, render frame.
    pub vertices: Vec<[f64; 3]>,
    /// `hand_pose`: the 45 finger values, axis-angle, flat hand mean.
    pub hand_pose: [f64; 45],
    /// `obj_path` as written by ObMan.
    pub obj_path: String,
    /// `obj_scale`.
    pub obj_scale: f64,
    /// `affine_transform`, row-major 4 × 4.
    pub affine: [f64; 16],
    /// `side`, when present.
    pub side: Option<String>,
}

/// Reads one meta pickle.
pub fn read_meta(path: &Path) -> Result<Sample, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::Io {
        file: path.to_path_buf(),
        cause: e.to_string(),
    })?;
    let meta = parse(&bytes).map_err(|e| invalid(path, e.to_string()))?;
    let get = |key: &str| {
        meta.dict_get(key)
            .ok_or_else(|| invalid(path, format!("no '{key}': not an ObMan meta file")))
    };
    let array = |key: &str, n: usize| -> Result<Vec<f64>, DataError> {
        let a = to_array(&get(key)?, key).map_err(|e| invalid(path, e.to_string()))?;
        if a.data.len() != n {
            return Err(invalid(
                path,
                format!("'{key}' has shape {:?}, expected {n} values", a.shape),
            ));
        }
        if let Some(x) = a.data.iter().find(|x| !x.is_finite()) {
            return Err(invalid(path, format!("'{key}' holds {x}: a broken annotation")));
        }
        Ok(a.data)
    };
    let verts = array("verts_3d", 778 * 3)?;
    let obj_scale = match get("obj_scale")? {
        Value::Float(f) => f,
        Value::Int(i) => i as f64,
        other => to_array(&other, "obj_scale")
            .ok()
            .and_then(|a| a.data.first().copied())
            .ok_or_else(|| invalid(path, "'obj_scale' is not a number"))?,
    };
    if !(obj_scale.is_finite() && obj_scale > 0.0) {
        return Err(invalid(
            path,
            format!("'obj_scale' is {obj_scale}: a broken annotation"),
        ));
    }
    Ok(Sample {
        vertices: verts.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        hand_pose: array("hand_pose", 45)?.try_into().expect("45 values"),
        obj_path: get("obj_path")?
            .as_text()
            .ok_or_else(|| invalid(path, "'obj_path' is not text"))?,
        obj_scale,
        affine: array("affine_transform", 16)?.try_into().expect("16 values"),
        side: meta.dict_get("side").and_then(|v| v.as_text()),
    })
}

/// The ShapeNet mesh of an ObMan `obj_path` under `shapenet`: the part after
/// `ShapeNetCore.v2/` (or the last four components, `<synset>/<id>/models/<file>`), as `.obj`.
pub fn shapenet_mesh(obj_path: &str, shapenet: &Path) -> PathBuf {
    let rel = match obj_path.split_once("ShapeNetCore.v2/") {
        Some((_, rest)) => rest.to_string(),
        None => {
            let parts: Vec<&str> = obj_path.split('/').collect();
            parts[parts.len().saturating_sub(4)..].join("/")
        }
    };
    shapenet.join(rel).with_extension("obj")
}

/// The MANO parameters fitted to a hand's vertices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandFit {
    /// Shape.
    pub betas: [f64; 10],
    /// Global rotation, axis-angle.
    pub global_orient: [f64; 3],
    /// Translation, m.
    pub transl: [f64; 3],
    /// RMS vertex error of the fit, m.
    pub rms_m: f64,
}

/// The MANO shape, global rotation and translation that pose the finger pose `hand_pose` (flat
/// hand mean) onto `target` (778 vertices, metres).
pub fn fit_hand(layer: &ManoLayer, hand_pose: &[f64; 45], target: &[[f64; 3]]) -> Result<HandFit, candle_core::Error> {
    let dev = Device::Cpu;
    let v = target.len();
    // Rows: β = 0, then each unit β: the hand with no global rotation and its wrist.
    let mut betas = vec![0f64; 11 * 10];
    for k in 0..10 {
        betas[(k + 1) * 10 + k] = 1.0;
    }
    let params = ManoParams::new(
        Tensor::from_vec(betas, (11, 10), &dev)?,
        Tensor::zeros((11, 3), DType::F64, &dev)?,
        Tensor::from_slice(hand_pose, (1, 45), &dev)?
            .broadcast_as((11, 45))?
            .contiguous()?,
        Tensor::zeros((11, 3), DType::F64, &dev)?,
        PoseSpace::AxisAngle,
    )
    .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    let out = layer
        .forward(&params)
        .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    let hands: Vec<Vec<Vec<f64>>> = out.vertices.to_vec3()?;
    let wrists: Vec<Vec<f64>> = out.joints.narrow(1, 0, 1)?.squeeze(1)?.to_vec2()?;
    // Local hand (about its wrist) and wrist as affine functions of β.
    let local = |beta: &[f64; 10]| -> (Vec<[f64; 3]>, [f64; 3]) {
        let w = [0, 1, 2].map(|c| {
            wrists[0][c]
                + (0..10)
                    .map(|k| beta[k] * (wrists[k + 1][c] - wrists[0][c]))
                    .sum::<f64>()
        });
        let pts = (0..v)
            .map(|i| {
                [0, 1, 2].map(|c| {
                    hands[0][i][c]
                        + (0..10)
                            .map(|k| beta[k] * (hands[k + 1][i][c] - hands[0][i][c]))
                            .sum::<f64>()
                        - w[c]
                })
            })
            .collect();
        (pts, w)
    };
    let mut beta = [0f64; 10];
    let mut rot = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    for _ in 0..8 {
        // Kabsch: the rotation taking the local hand onto the target.
        let (p, w) = local(&beta);
        let mean = |pts: &[[f64; 3]]| [0, 1, 2].map(|c| pts.iter().map(|q| q[c]).sum::<f64>() / v as f64);
        let (pm, qm) = (mean(&p), mean(target));
        let h = faer::Mat::<f64>::from_fn(3, 3, |a, b| {
            (0..v).map(|i| (p[i][a] - pm[a]) * (target[i][b] - qm[b])).sum()
        });
        let svd = h
            .svd()
            .map_err(|_| candle_core::Error::Msg("SVD of the 3 × 3 covariance".into()))?;
        let (u, vv) = (svd.U(), svd.V());
        let r0 = vv * u.transpose();
        let det = r0.determinant();
        let fix = faer::Mat::<f64>::from_fn(3, 3, |a, b| {
            if a == b {
                if a == 2 {
                    det.signum()
                } else {
                    1.0
                }
            } else {
                0.0
            }
        });
        let r = vv * fix * u.transpose();
        rot = [0, 1, 2, 3, 4, 5, 6, 7, 8].map(|k| r[(k / 3, k % 3)]);
        // v = R p + (w + t)  ⇒  w + t = q̄ − R p̄.
        let rp = [0, 1, 2].map(|a| (0..3).map(|b| rot[3 * a + b] * pm[b]).sum::<f64>());
        let transl = [0, 1, 2].map(|c| qm[c] - rp[c] - w[c]);
        // β by least squares with R, t fixed: v − t = R (F(β) − J0(β)) + J0(β), affine in β.
        let g = |beta: &[f64; 10]| -> Vec<f64> {
            let (p, w) = local(beta);
            p.iter()
                .flat_map(|q| [0, 1, 2].map(|a| (0..3).map(|b| rot[3 * a + b] * q[b]).sum::<f64>() + w[a]))
                .collect()
        };
        let g0 = g(&[0.0; 10]);
        let cols: Vec<Vec<f64>> = (0..10)
            .map(|k| {
                let mut e = [0.0; 10];
                e[k] = 1.0;
                g(&e).iter().zip(&g0).map(|(a, b)| a - b).collect()
            })
            .collect();
        let rhs: Vec<f64> = target
            .iter()
            .flat_map(|q| [0, 1, 2].map(|c| q[c] - transl[c]))
            .zip(&g0)
            .map(|(a, b)| a - b)
            .collect();
        let ata = faer::Mat::<f64>::from_fn(10, 10, |a, b| {
            cols[a].iter().zip(&cols[b]).map(|(x, y)| x * y).sum::<f64>() + if a == b { 1e-12 } else { 0.0 }
        });
        let atb = faer::Mat::<f64>::from_fn(10, 1, |a, _| cols[a].iter().zip(&rhs).map(|(x, y)| x * y).sum());
        use faer::linalg::solvers::Solve;
        let x = ata.partial_piv_lu().solve(&atb);
        beta = std::array::from_fn(|k| x[(k, 0)]);
    }
    // The translation that goes with the final β.
    let (p, w) = local(&beta);
    let fitted: Vec<[f64; 3]> = p
        .iter()
        .map(|q| [0, 1, 2].map(|a| (0..3).map(|b| rot[3 * a + b] * q[b]).sum::<f64>() + w[a]))
        .collect();
    let transl = [0, 1, 2].map(|c| (0..v).map(|i| target[i][c] - fitted[i][c]).sum::<f64>() / v as f64);
    let rms = ((0..v)
        .map(|i| {
            (0..3)
                .map(|c| (fitted[i][c] + transl[c] - target[i][c]).powi(2))
                .sum::<f64>()
        })
        .sum::<f64>()
        / v as f64)
        .sqrt();
    Ok(HandFit {
        betas: beta,
        global_orient: matrix_to_axis_angle(&rot),
        transl,
        rms_m: rms,
    })
}

/// Converts ObMan at `root` (ShapeNetCore.v2 under `shapenet`) into a grasp set at `out`. The
/// scaled object meshes are written to `out/objects/` (PLY, metres).
pub fn convert(
    root: &Path,
    shapenet: &Path,
    model: &ManoModel,
    out: &Path,
    options: &ConvertOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<Manifest, DataError> {
    let dir = root.join(&options.split).join("meta");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| invalid(&dir, format!("{e}: not an ObMan split (expected <split>/meta/*.pkl)")))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("pkl"))
        .collect();
    files.sort();
    let split = match options.split.as_str() {
        "train" => Split::Train,
        "val" => Split::Val,
        _ => Split::Test,
    };
    let err = |e: &dyn std::fmt::Display| invalid(out, e.to_string());
    let layer = annotation_layer(model).map_err(|e| err(&e))?;
    let settings = serde_json::json!({"source": "obman", "split": options.split, "every": options.every});
    let mut writer = SetWriter::create(
        out,
        HandRef::of(model).map_err(|e| err(&e))?,
        options.points,
        settings,
        0,
        options.per_shard,
    )?;
    std::fs::create_dir_all(out.join("objects")).map_err(|e| err(&e))?;
    let mut objects: BTreeMap<(String, u64), PreparedObject> = BTreeMap::new();
    for (i, file) in files.iter().enumerate().step_by(options.every.max(1)) {
        progress(i, files.len());
        let s = read_meta(file)?;
        if let Some(side) = &s.side {
            if side != model.side.as_str() {
                return Err(invalid(
                    file,
                    format!("a {side} hand; the hand model is {}", model.side.as_str()),
                ));
            }
        }
        let key = (s.obj_path.clone(), s.obj_scale.to_bits());
        if !objects.contains_key(&key) {
            let source = shapenet_mesh(&s.obj_path, shapenet);
            let mut mesh: Mesh = read_mesh(&source).map_err(|e| err(&e))?;
            for p in &mut mesh.vertices {
                *p = p.map(|x| (x as f64 * s.obj_scale) as f32);
            }
            let name = format!("objects/obman_{:05}.ply", objects.len());
            write_mesh(&out.join(&name), &mesh, None).map_err(|e| err(&e))?;
            let family = source
                .components()
                .rev()
                .nth(3)
                .map(|c| c.as_os_str().to_string_lossy().into_owned());
            let id = writer.add_object(name, family, split);
            objects.insert(
                key.clone(),
                PreparedObject::new(&mesh, id, options.points).map_err(|e| err(&e))?,
            );
        }
        let PreparedObject { id, points, scale, ctx } = &objects[&key];
        // Into the object's frame: x ↦ Rᵀ (x − t).
        let a = &s.affine;
        let target: Vec<[f64; 3]> = s
            .vertices
            .iter()
            .map(|v| {
                let d = [v[0] - a[3], v[1] - a[7], v[2] - a[11]];
                [0, 1, 2].map(|c| a[c] * d[0] + a[4 + c] * d[1] + a[8 + c] * d[2])
            })
            .collect();
        let fit = fit_hand(&layer, &s.hand_pose, &target).map_err(|e| invalid(file, e.to_string()))?;
        if fit.rms_m > 1e-3 {
            return Err(invalid(
                file,
                format!("the hand model '{}' fits these vertices only to {:.1} mm RMS: pass the MANO model ObMan was made with (`grasptta hand import MANO_RIGHT.pkl`)", model.name, fit.rms_m * 1e3),
            ));
        }
        let pca = model.pca_coefficients(&s.hand_pose);
        let mano_params = grasptta_mano::reference_layout::pack(&fit.betas, &fit.global_orient, &pca, &fit.transl);
        let hand_vertices: Vec<[f32; 3]> = target.iter().map(|p| p.map(|x| x as f32)).collect();
        let mesh = Mesh {
            vertices: hand_vertices.clone(),
            triangles: model.faces.clone(),
        };
        let metrics = ctx.evaluate(&mesh, Some(&model.fingers)).map_err(|e| err(&e))?;
        writer.add_grasp(Grasp {
            object_id: *id,
            object_points: points.clone(),
            object_normals: Vec::new(),
            object_scale: *scale,
            mano_params,
            contact_map: point_contact_map(points, &hand_vertices),
            hand_vertices,
            metrics,
        })?;
    }
    progress(files.len(), files.len());
    writer.finish()
}
