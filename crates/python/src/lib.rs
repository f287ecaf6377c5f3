//! `grasptta._core`: the Rust side of the `grasptta` Python package. The Python module
//! (`python/grasptta/__init__.py`) checks and converts the user's inputs (any float dtype,
//! either memory order, a path, arrays or a `trimesh.Trimesh`) into contiguous arrays and calls
//! these functions, which run the library crates with the GIL released. numpy arrays cross as
//! `ndarray` views; results come back as numpy arrays and the JSON of the library's reports.
//! Every length is in metres, in the object's frame.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use grasptta::{grasps_of, read_object, Mode, Pipeline, RunSettings, TtaConfig};
use grasptta_geometry::{units::check_metres, GeometryError, Mesh};
use grasptta_mano::{LayerOptions, ManoError, ManoLayer, ManoModel, ManoParams, PoseSpace, Side};
use grasptta_metrics::{MetricsConfig, ObjectContext};
use numpy::ndarray::{Array2, Array3, ArrayView3};
use numpy::{IntoPyArray, PyArray2, PyArray3, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use rayon::prelude::*;

/// A Rust error as the Python exception a user expects: bad input is a `ValueError`, a missing
/// file a `FileNotFoundError`, other I/O an `OSError`, anything else a `RuntimeError`; the
/// message is the command line's, outermost first.
fn to_py(e: grasptta::Error) -> PyErr {
    let message = e.chain();
    match kind(&e) {
        Kind::Value => PyValueError::new_err(message),
        Kind::NotFound => PyFileNotFoundError::new_err(message),
        Kind::Os => PyOSError::new_err(message),
        Kind::Runtime => PyRuntimeError::new_err(message),
    }
}

enum Kind {
    Value,
    NotFound,
    Os,
    Runtime,
}

/// What kind of failure `e` is, from its innermost cause.
fn kind(e: &grasptta::Error) -> Kind {
    use grasptta::Error as E;
    let io = |cause: &std::io::Error| match cause.kind() {
        std::io::ErrorKind::NotFound => Kind::NotFound,
        _ => Kind::Os,
    };
    match e {
        E::Context { source, .. } => kind(source),
        E::Invalid(_) | E::Json(_) | E::Checkpoint(_) => Kind::Value,
        E::Io { source, .. } => io(source),
        E::Geometry(GeometryError::Io { cause, .. }) => io(cause),
        E::Geometry(_) => Kind::Value,
        E::Mano(ManoError::Io(_)) => Kind::Os,
        E::Mano(ManoError::Candle(_)) | E::Candle(_) => Kind::Runtime,
        E::Mano(_) => Kind::Value,
    }
}

/// The library's result in Python's terms.
fn lift<T>(r: Result<T, grasptta::Error>) -> PyResult<T> {
    r.map_err(to_py)
}

fn invalid(message: String) -> grasptta::Error {
    grasptta::Error::Invalid(message)
}

/// The object: a mesh file, or vertices (V, 3) and triangles (F, 3); either way checked to be in
/// metres (`scale` applied first), and named for the report.
fn object_mesh(
    path: Option<PathBuf>,
    vertices: Option<&PyReadonlyArray2<'_, f32>>,
    faces: Option<&PyReadonlyArray2<'_, i64>>,
    scale: Option<f32>,
    name: &str,
) -> Result<Mesh, grasptta::Error> {
    match (path, vertices.map(|a| a.as_array()), faces.map(|a| a.as_array())) {
        (Some(p), None, None) => read_object(&p, scale),
        (None, Some(v), Some(f)) => {
            let vertex_count = v.nrows() as i64;
            let triangles = f
                .rows()
                .into_iter()
                .map(|t| {
                    if t.iter().any(|&i| i < 0 || i >= vertex_count) {
                        return Err(invalid(format!(
                            "faces index vertices 0 to {}: a face holds {t}",
                            vertex_count - 1
                        )));
                    }
                    Ok([t[0] as u32, t[1] as u32, t[2] as u32])
                })
                .collect::<Result<Vec<_>, _>>()?;
            let points = v.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect();
            let mut mesh = Mesh::new(points, triangles)?;
            grasptta::check_object(&mesh, name)?;
            check_metres(&mut mesh, Path::new(name), scale)?;
            Ok(mesh)
        }
        _ => Err(invalid("give a mesh file, or vertices and faces".into())),
    }
}

/// (B, V, 3) array of the hands' vertices.
fn stack(meshes: &[Mesh]) -> Array3<f32> {
    let v = meshes.first().map(|m| m.vertices.len()).unwrap_or(0);
    let flat: Vec<f32> = meshes
        .iter()
        .flat_map(|m| m.vertices.iter().flatten().copied())
        .collect();
    Array3::from_shape_vec((meshes.len(), v, 3), flat).expect("every hand has the model's vertex count")
}

/// A hand model: the bundled procedural hand, a grasptta hand file, or an imported MANO pickle.
#[pyclass(name = "Hand", module = "grasptta", frozen)]
struct Hand {
    model: ManoModel,
}

#[pymethods]
impl Hand {
    /// The bundled license-free procedural right hand.
    #[staticmethod]
    fn default() -> PyResult<Hand> {
        lift(grasptta_mano::format::load_hand(None).map_err(grasptta::Error::from)).map(|model| Hand { model })
    }

    /// A grasptta hand file (safetensors, e.g. written by `grasptta hand import`).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Hand> {
        lift(grasptta_mano::format::load(&path).map_err(grasptta::Error::from)).map(|model| Hand { model })
    }

    /// The licensed MANO_RIGHT.pkl or MANO_LEFT.pkl, read without Python's pickle or chumpy;
    /// `side` ("right" or "left") when the file name does not say.
    #[staticmethod]
    #[pyo3(signature = (path, side = None))]
    fn import_mano(path: PathBuf, side: Option<&str>) -> PyResult<Hand> {
        let side = match side {
            None => None,
            Some("right") => Some(Side::Right),
            Some("left") => Some(Side::Left),
            Some(s) => {
                return Err(PyValueError::new_err(format!(
                    "side must be 'right' or 'left', not '{s}'"
                )))
            }
        };
        lift(grasptta_mano::import::import_pickle(&path, side).map_err(grasptta::Error::from))
            .map(|model| Hand { model })
    }

    /// The model's name.
    #[getter]
    fn name(&self) -> String {
        self.model.name.clone()
    }

    /// Vertices of a posed hand.
    #[getter]
    fn num_vertices(&self) -> usize {
        self.model.num_vertices()
    }

    /// Shape components.
    #[getter]
    fn num_betas(&self) -> usize {
        self.model.num_betas
    }

    /// Triangles, (F, 3) int64 vertex indices.
    #[getter]
    fn faces<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<i64>> {
        let flat: Vec<i64> = self.model.faces.iter().flatten().map(|&i| i as i64).collect();
        Array2::from_shape_vec((self.model.faces.len(), 3), flat)
            .expect("faces are triangles")
            .into_pyarray(py)
    }

    /// Posed hands of B parameter rows (float64, C order, shapes checked by the Python side):
    /// betas (B, S ≤ num_betas), global_orient (B, 3) axis-angle, hand_pose (B, 45) axis-angle
    /// or (B, k ≤ 45) PCA coefficients, transl (B, 3) metres. Computed in float64 as
    /// `grasptta hand export` does; returns vertices (B, V, 3) and joints (B, 21, 3), float32.
    #[pyo3(signature = (betas, global_orient, hand_pose, transl, pca, flat_hand_mean))]
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn forward<'py>(
        &self,
        py: Python<'py>,
        betas: PyReadonlyArray2<'py, f64>,
        global_orient: PyReadonlyArray2<'py, f64>,
        hand_pose: PyReadonlyArray2<'py, f64>,
        transl: PyReadonlyArray2<'py, f64>,
        pca: bool,
        flat_hand_mean: bool,
    ) -> PyResult<(Bound<'py, PyArray3<f32>>, Bound<'py, PyArray3<f32>>)> {
        let model = &self.model;
        let arrays = [
            betas.as_array(),
            global_orient.as_array(),
            hand_pose.as_array(),
            transl.as_array(),
        ];
        let owned: Vec<(Vec<f64>, (usize, usize))> =
            arrays.iter().map(|a| (a.iter().copied().collect(), a.dim())).collect();
        let (vertices, joints) = py
            .detach(|| -> Result<(Array3<f32>, Array3<f32>), grasptta::Error> {
                let dev = Device::Cpu;
                let t = |(v, shape): &(Vec<f64>, (usize, usize))| Tensor::from_slice(v, *shape, &dev);
                let [b, g, p, tr] = [&owned[0], &owned[1], &owned[2], &owned[3]];
                if b.1 .1 > model.num_betas {
                    return Err(invalid(format!(
                        "{} betas given, the model has {}",
                        b.1 .1, model.num_betas
                    )));
                }
                let mut betas = vec![0.0; b.1 .0 * model.num_betas];
                for (i, row) in b.0.chunks(b.1 .1.max(1)).enumerate().take(b.1 .0) {
                    betas[i * model.num_betas..i * model.num_betas + row.len()].copy_from_slice(row);
                }
                let pose_space = if pca {
                    PoseSpace::Pca(p.1 .1)
                } else {
                    PoseSpace::AxisAngle
                };
                let options = LayerOptions {
                    pose_space,
                    flat_hand_mean,
                    ignore_betas: false,
                    with_fingertips: true,
                };
                let layer = ManoLayer::new(model, options, DType::F64, &dev)?;
                let params = ManoParams::new(
                    Tensor::from_vec(betas, (b.1 .0, model.num_betas), &dev)?,
                    t(g)?,
                    t(p)?,
                    t(tr)?,
                    pose_space,
                )?;
                let out = layer.forward(&params)?;
                let to_array = |x: &Tensor| -> Result<Array3<f32>, grasptta::Error> {
                    let (n, v, c) = x.dims3()?;
                    let flat: Vec<f32> = x.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
                    Ok(Array3::from_shape_vec((n, v, c), flat).expect("a [B, V, 3] tensor"))
                };
                Ok((to_array(&out.vertices)?, to_array(&out.joints)?))
            })
            .map_err(to_py)?;
        Ok((vertices.into_pyarray(py), joints.into_pyarray(py)))
    }

    fn __repr__(&self) -> String {
        format!(
            "Hand('{}', {} vertices, {} shape components, {} side)",
            self.model.name,
            self.model.num_vertices(),
            self.model.num_betas,
            match self.model.side {
                Side::Right => "right",
                Side::Left => "left",
            }
        )
    }
}

/// `TtaConfig` for `mode` from `preset` ("measured" or "paper"), with `patch` (a JSON object
/// of its fields, `weights` nested) applied on top.
fn tta_config(mode: Mode, preset: &str, patch: Option<&str>) -> Result<TtaConfig, grasptta::Error> {
    let base = match preset {
        "measured" => TtaConfig::measured(mode),
        "paper" => TtaConfig::paper(mode),
        p => return Err(invalid(format!("preset must be 'measured' or 'paper', not '{p}'"))),
    };
    let mut value = serde_json::to_value(base)?;
    if let Some(patch) = patch {
        merge(&mut value, serde_json::from_str(patch)?);
    }
    let config: TtaConfig = serde_json::from_value(value).map_err(|e| invalid(format!("TTA settings: {e}")))?;
    config.check().map_err(|e| invalid(format!("TTA settings: {e}")))?;
    Ok(config)
}

/// `patch`'s fields written over `value`'s, objects merged field by field.
fn merge(value: &mut serde_json::Value, patch: serde_json::Value) {
    match (value, patch) {
        (serde_json::Value::Object(v), serde_json::Value::Object(p)) => {
            for (k, x) in p {
                merge(v.entry(k).or_insert(serde_json::Value::Null), x);
            }
        }
        (v, p) => *v = p,
    }
}

/// Grasps of one object: generated by the GraspCVAE, adapted with `tta`, measured. Returns the
/// report's JSON (as `grasptta generate` writes `grasps.json`), the adapted hands' vertices
/// (K, V, 3) and the same grasps before adaptation (K, V, 3), float32, metres, the object's
/// frame. With `out`, also writes the command's outputs there.
#[pyfunction]
#[pyo3(signature = (path, vertices, faces, scale, name, grasps, seed, tta, preset, settings, frames, hand, cvae, contactnet, points, measure_before, out, progress))]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn generate<'py>(
    py: Python<'py>,
    path: Option<PathBuf>,
    vertices: Option<PyReadonlyArray2<'py, f32>>,
    faces: Option<PyReadonlyArray2<'py, i64>>,
    scale: Option<f32>,
    name: String,
    grasps: usize,
    seed: u64,
    tta: &str,
    preset: &str,
    settings: Option<String>,
    frames: &str,
    hand: Option<PathBuf>,
    cvae: Option<PathBuf>,
    contactnet: Option<PathBuf>,
    points: Option<usize>,
    measure_before: bool,
    out: Option<PathBuf>,
    progress: bool,
) -> PyResult<(String, Bound<'py, PyArray3<f32>>, Bound<'py, PyArray3<f32>>)> {
    let mesh = lift(object_mesh(path, vertices.as_ref(), faces.as_ref(), scale, &name))?;
    let (json, after, before) = lift(py.detach(|| -> Result<_, grasptta::Error> {
        let mode = Mode::parse(tta).ok_or_else(|| {
            invalid(format!(
                "tta '{tta}': use none, offline, optm, noise, online or released"
            ))
        })?;
        if !(1..=10_000).contains(&grasps) {
            return Err(invalid(format!("grasps must be 1 to 10000, got {grasps}")));
        }
        let frames = match frames {
            "per-grasp" | "per_grasp" => grasptta::Frames::PerGrasp,
            "fixed" => grasptta::Frames::Fixed,
            f => return Err(invalid(format!("frames must be 'per-grasp' or 'fixed', not '{f}'"))),
        };
        let config = tta_config(mode, preset, settings.as_deref())?;
        let pipeline = Pipeline::load(hand.as_deref(), cvae.as_deref(), contactnet.as_deref(), mode, points)?;
        let mut adapter = pipeline.adapter(config)?;
        if progress {
            adapter.set_progress(|i, n| eprint!("\rTTA iteration {i}/{n}"));
        }
        let run = RunSettings {
            grasps,
            seed,
            measure_before,
            frames,
            ..RunSettings::default()
        };
        let result = grasps_of(&pipeline, &mut adapter, &name, &mesh, &run, &mut None)?;
        if progress {
            eprintln!();
        }
        if let Some(dir) = &out {
            std::fs::create_dir_all(dir).map_err(|source| grasptta::Error::Io {
                action: "create",
                path: dir.clone(),
                source,
            })?;
            result.write(dir, run.tile)?;
        }
        Ok((
            serde_json::to_string(&result.report)?,
            stack(&result.hands),
            stack(&result.before),
        ))
    }))?;
    Ok((json, after.into_pyarray(py), before.into_pyarray(py)))
}

/// The paper's metrics of hands (B, V, 3), float32, metres in the object's frame, against one
/// object; the report's JSON as `grasptta evaluate --json` prints it (grasps named `hand_N`).
/// `config` is a JSON object of `MetricsConfig` fields.
#[pyfunction]
#[pyo3(signature = (path, vertices, faces, scale, name, hands, config, hand))]
#[allow(clippy::too_many_arguments)]
fn evaluate<'py>(
    py: Python<'py>,
    path: Option<PathBuf>,
    vertices: Option<PyReadonlyArray2<'py, f32>>,
    faces: Option<PyReadonlyArray2<'py, i64>>,
    scale: Option<f32>,
    name: String,
    hands: PyReadonlyArray3<'py, f32>,
    config: Option<String>,
    hand: Option<PathBuf>,
) -> PyResult<String> {
    let mesh = lift(object_mesh(path, vertices.as_ref(), faces.as_ref(), scale, &name))?;
    let hand_vertices = hands.as_array();
    let hand_points: Vec<Vec<[f32; 3]>> = hand_vertices
        .outer_iter()
        .map(|h| h.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect())
        .collect();
    lift(py.detach(|| -> Result<String, grasptta::Error> {
        let config: MetricsConfig = match config {
            None => MetricsConfig::default(),
            Some(text) => serde_json::from_str(&text).map_err(|e| invalid(format!("metrics configuration: {e}")))?,
        };
        config
            .check()
            .map_err(|e| invalid(format!("metrics configuration: {e}")))?;
        let model = grasptta_mano::format::load_hand(hand.as_deref())?;
        if hand_points.first().is_some_and(|h| h.len() != model.num_vertices()) {
            return Err(invalid(format!(
                "hands have {} vertices; the hand model '{}' has {}: pass the hand they were posed with",
                hand_points[0].len(),
                model.name,
                model.num_vertices()
            )));
        }
        let ctx = ObjectContext::new(&mesh, config.clone())?;
        let fingers = (!model.fingers.is_empty()).then_some(&model.fingers);
        let grasps = hand_points
            .into_par_iter()
            .enumerate()
            .map(|(i, vertices)| {
                let hand = Mesh::new(vertices, model.faces.clone())?;
                Ok(grasptta::GraspReport {
                    file: format!("hand_{i}"),
                    metrics: ctx.evaluate(&hand, fingers)?,
                    joints: Some(model.joints_of(&hand.vertices)),
                    mano_params: None,
                    kept: None,
                })
            })
            .collect::<Result<Vec<_>, grasptta::Error>>()?;
        Ok(serde_json::to_string(&grasptta::Report::new(name, config, grasps))?)
    }))
}

/// ContactNet's contact map of B object point clouds (B, N, 3) for B hands (B, V, 3), float32,
/// metres, one frame per row: (B, N) in (0, 1). Each row is moved into the frame the network
/// was trained in (the bundled one's: the canonical frame of its points) before it is read.
#[pyfunction]
#[pyo3(signature = (points, hands, contactnet))]
fn contact_map<'py>(
    py: Python<'py>,
    points: PyReadonlyArray3<'py, f32>,
    hands: PyReadonlyArray3<'py, f32>,
    contactnet: Option<PathBuf>,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let rows = |a: ArrayView3<'_, f32>| -> Vec<Vec<[f32; 3]>> {
        a.outer_iter()
            .map(|c| c.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect())
            .collect()
    };
    let (clouds, hand_rows) = (rows(points.as_array()), rows(hands.as_array()));
    let maps = lift(py.detach(|| -> Result<Array2<f32>, grasptta::Error> {
        let dev = Device::Cpu;
        let (net, frame) =
            grasptta::weights::contactnet(contactnet.as_deref(), grasptta::weights::BundledContactNet::Plain, &dev)?;
        let (b, n) = (clouds.len(), clouds.first().map_or(0, Vec::len));
        let v = hand_rows.first().map_or(0, Vec::len);
        let mut xyz = Vec::with_capacity(b * n * 3);
        let mut hand = Vec::with_capacity(b * v * 3);
        for (cloud, h) in clouds.iter().zip(&hand_rows) {
            let motion = frame.motion_of_points(cloud);
            xyz.extend(cloud.iter().flat_map(|&p| motion.apply_f32(p)));
            hand.extend(h.iter().flat_map(|&p| motion.apply_f32(p)));
        }
        let object = grasptta_pointnet::ObjectPoints::from_xyz(Tensor::from_vec(xyz, (b, n, 3), &dev)?)?;
        let hands = grasptta_mano::HandOutput {
            vertices: Tensor::from_vec(hand, (b, v, 3), &dev)?,
            // ContactNet reads the vertices only.
            joints: Tensor::zeros((b, 21, 3), DType::F32, &dev)?,
        };
        let flat: Vec<f32> = net.contact_map(&object, &hands)?.values().flatten_all()?.to_vec1()?;
        Ok(Array2::from_shape_vec((b, n), flat).expect("a [B, N] map"))
    }))?;
    Ok(maps.into_pyarray(py))
}

/// The Rust core of the `grasptta` package.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Hand>()?;
    m.add_function(wrap_pyfunction!(generate, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(contact_map, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
