//! The grasp data set on disk: safetensors shards plus `manifest.json` at the set's root.
//!
//! A shard `{split}-{k:05}.safetensors` holds G grasps of one split, each tensor stacked on a
//! first axis of G (metres, the object's frame):
//!
//! | tensor | shape | dtype | meaning |
//! |---|---|---|---|
//! | `object_points` | [G, N, 3] | f32 | N area-weighted surface points of the object |
//! | `object_scale` | `[G]` | f32 | the object's bounding-box diagonal, m |
//! | `object_id` | `[G]` | i64 | index of the object in the manifest's `objects` (its mesh path) |
//! | `mano_params` | [G, 61] | f32 | β 0:10, global_orient 10:13, 45 PCA coefficients 13:58 (flat hand mean), transl 58:61 |
//! | `hand_vertices` | [G, 778, 3] | f32 | the hand those parameters give |
//! | `contact_map` | [G, N] | f32 | the pseudo contact map Ω of the object points from those vertices |
//! | `metric.<name>` | `[G]` | f32 | each numeric metric of `GraspMetrics` (`penetration_volume_surface_cm3`, …) |
//! | `metric.contact` | `[G]` | u8 | 1 when in contact |
//! | `metric.fingers` | `[G]` | u8 | bit i set when finger i (thumb .. pinky) touches |
//!
//! The manifest names the format and its version, the hand model (by the SHA-256 of its
//! canonical file bytes), the generator's settings and seed, every object (mesh path relative to
//! the root, family, split), every shard, and counts per split and family.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use grasptta_geometry::io::{in_new_folder, remove_finished_mark, remove_stale_temporaries, write_atomic};
use grasptta_mano::model::FINGER_NAMES;
use grasptta_metrics::{GraspMetrics, PenetrationVolume};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::objects::Split;

/// The `format` field of a manifest.
pub const FORMAT: &str = "grasptta-grasps";
/// The version this code writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Length of the reference parameter vector (`grasptta_mano::reference_layout`).
pub const PARAMS: usize = grasptta_mano::reference_layout::LEN;

/// Errors reading or writing a set.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file could not be read or written.
    #[error("{file}: {cause}")]
    Io {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        cause: String,
    },
    /// A file is not what it should be.
    #[error("{file}: {reason}")]
    Invalid {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

pub(crate) fn invalid(file: &Path, reason: impl Into<String>) -> DataError {
    DataError::Invalid {
        file: file.to_path_buf(),
        reason: reason.into(),
    }
}

/// One grasp of one object (see the module docs for units and layouts).
#[derive(Debug, Clone, PartialEq)]
pub struct Grasp {
    /// Index into the manifest's objects.
    pub object_id: u32,
    /// Object surface points, `[N]`, metres.
    pub object_points: Vec<[f32; 3]>,
    /// Outward unit normals of the object at its first points (as many as
    /// [`GraspSet::attach_normals`] was asked for) — or empty: shards do not store them;
    /// `attach_normals` takes them from the object's mesh.
    pub object_normals: Vec<[f32; 3]>,
    /// Bounding-box diagonal of the object, metres.
    pub object_scale: f32,
    /// MANO parameters in the reference's 61-D layout.
    pub mano_params: [f32; PARAMS],
    /// Hand vertices, `[778]`, metres.
    pub hand_vertices: Vec<[f32; 3]>,
    /// Pseudo contact map of the object points, `[N]`, in (0, 1].
    pub contact_map: Vec<f32>,
    /// The grasp's metrics.
    pub metrics: GraspMetrics,
}

/// The hand model a set was made with.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct HandRef {
    /// The model's name.
    pub name: String,
    /// SHA-256 of its canonical file bytes (`grasptta_mano::format::to_bytes`), hex.
    pub sha256: String,
}

impl HandRef {
    /// The reference to `model`.
    pub fn of(model: &grasptta_mano::ManoModel) -> Result<Self, grasptta_mano::ManoError> {
        let bytes = grasptta_mano::format::to_bytes(model)?;
        Ok(HandRef {
            name: model.name.clone(),
            sha256: Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect(),
        })
    }
}

/// One object of a set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectEntry {
    /// Mesh path relative to the set's root (or as given, for meshes outside it).
    pub path: String,
    /// Procedural family, if it has one.
    pub family: Option<String>,
    /// Its split.
    pub split: Split,
}

/// One shard file of a set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardEntry {
    /// File name relative to the root.
    pub file: String,
    /// The split of its grasps.
    pub split: Split,
    /// Number of grasps in it.
    pub grasps: usize,
}

/// Objects and grasps of one family.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Objects.
    pub objects: usize,
    /// Grasps.
    pub grasps: usize,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// [`FORMAT_VERSION`] when written.
    pub format_version: u32,
    /// The hand model.
    pub hand: HandRef,
    /// Object points per grasp (N).
    pub points_per_object: usize,
    /// The generator's settings (free-form JSON) and its seed.
    pub generator: serde_json::Value,
    /// The seed.
    pub seed: u64,
    /// Every object, indexed by `object_id`.
    pub objects: Vec<ObjectEntry>,
    /// Every shard.
    pub shards: Vec<ShardEntry>,
    /// Grasps per split.
    pub splits: BTreeMap<String, usize>,
    /// Objects and grasps per family (`"none"` for meshes without one).
    pub families: BTreeMap<String, Counts>,
}

fn split_name(s: Split) -> &'static str {
    match s {
        Split::Train => "train",
        Split::Val => "val",
        Split::Test => "test",
        Split::OutOfDomain => "out_of_domain",
    }
}

/// Writes a set: objects first, then their grasps, which go into shards of their object's split.
pub struct SetWriter {
    root: PathBuf,
    manifest: Manifest,
    per_shard: usize,
    pending: BTreeMap<String, Vec<Grasp>>,
}

impl SetWriter {
    /// Starts a set in `root` (created if missing) with shards of at most `per_shard` grasps.
    ///
    /// The manifest is written last and marks a finished set: one already in `root` (an earlier
    /// run's) is removed first, so a run stopped half-way (killed) leaves no manifest describing
    /// other shards, and reading the folder says it is not a finished set. Temporary files of
    /// killed writes are removed too.
    pub fn create(
        root: &Path,
        hand: HandRef,
        points_per_object: usize,
        generator: serde_json::Value,
        seed: u64,
        per_shard: usize,
    ) -> Result<Self, DataError> {
        std::fs::create_dir_all(root).map_err(|e| DataError::Io {
            file: root.to_path_buf(),
            cause: e.to_string(),
        })?;
        let manifest = root.join("manifest.json");
        remove_finished_mark(&manifest).map_err(|e| DataError::Io {
            file: manifest,
            cause: e.to_string(),
        })?;
        remove_stale_temporaries(root);
        Ok(SetWriter {
            root: root.to_path_buf(),
            manifest: Manifest {
                format: FORMAT.into(),
                format_version: FORMAT_VERSION,
                hand,
                points_per_object,
                generator,
                seed,
                objects: Vec::new(),
                shards: Vec::new(),
                splits: BTreeMap::new(),
                families: BTreeMap::new(),
            },
            per_shard: per_shard.max(1),
            pending: BTreeMap::new(),
        })
    }

    /// Registers an object; returns its id.
    pub fn add_object(&mut self, path: String, family: Option<String>, split: Split) -> u32 {
        let name = family.clone().unwrap_or_else(|| "none".into());
        self.manifest.families.entry(name).or_default().objects += 1;
        self.manifest.objects.push(ObjectEntry { path, family, split });
        (self.manifest.objects.len() - 1) as u32
    }

    /// Adds a grasp of a registered object, writing a shard when one is full.
    pub fn add_grasp(&mut self, grasp: Grasp) -> Result<(), DataError> {
        let n = self.manifest.points_per_object;
        let object = self
            .manifest
            .objects
            .get(grasp.object_id as usize)
            .ok_or_else(|| invalid(&self.root, format!("grasp of unknown object {}", grasp.object_id)))?
            .clone();
        if grasp.object_points.len() != n || grasp.contact_map.len() != n {
            return Err(invalid(
                &self.root,
                format!(
                    "grasp with {} points / {} contact values, the set has {n}",
                    grasp.object_points.len(),
                    grasp.contact_map.len()
                ),
            ));
        }
        let family = object.family.unwrap_or_else(|| "none".into());
        self.manifest.families.entry(family).or_default().grasps += 1;
        let split = split_name(object.split).to_string();
        *self.manifest.splits.entry(split.clone()).or_default() += 1;
        let buffer = self.pending.entry(split.clone()).or_default();
        buffer.push(grasp);
        if buffer.len() >= self.per_shard {
            let full = std::mem::take(buffer);
            self.write_shard(object.split, &full)?;
        }
        Ok(())
    }

    fn write_shard(&mut self, split: Split, grasps: &[Grasp]) -> Result<(), DataError> {
        let name = split_name(split);
        let k = self.manifest.shards.iter().filter(|s| s.split == split).count();
        let file = format!("{name}-{k:05}.safetensors");
        let path = self.root.join(&file);
        write_atomic(&path, &shard_bytes(grasps, &path)?).map_err(|e| DataError::Io {
            file: path.clone(),
            cause: e.to_string(),
        })?;
        self.manifest.shards.push(ShardEntry {
            file,
            split,
            grasps: grasps.len(),
        });
        Ok(())
    }

    /// Writes the last shards and the manifest; returns the manifest.
    pub fn finish(mut self) -> Result<Manifest, DataError> {
        let splits: Vec<Split> = [Split::Train, Split::Val, Split::Test, Split::OutOfDomain].into();
        for split in splits {
            if let Some(rest) = self.pending.remove(split_name(split)) {
                if !rest.is_empty() {
                    self.write_shard(split, &rest)?;
                }
            }
        }
        let path = self.root.join("manifest.json");
        let text = serde_json::to_string_pretty(&self.manifest).expect("a manifest serialises");
        write_atomic(&path, text.as_bytes()).map_err(|e| DataError::Io {
            file: path,
            cause: e.to_string(),
        })?;
        Ok(self.manifest)
    }
}

/// What the converters of real data sets (`ho3d`, `obman`) share.
pub struct ConvertOptions {
    /// The split folder to read.
    pub split: String,
    /// Keep every k-th sample (1: all).
    pub every: usize,
    /// Object points per grasp.
    pub points: usize,
    /// Grasps per shard.
    pub per_shard: usize,
}

/// The MANO layer the real data sets' annotations are posed with: axis-angle finger poses with
/// the flat hand mean, shape used, 21 joints.
pub(crate) fn annotation_layer(
    model: &grasptta_mano::ManoModel,
) -> Result<grasptta_mano::ManoLayer, grasptta_mano::ManoError> {
    let options = grasptta_mano::LayerOptions {
        pose_space: grasptta_mano::PoseSpace::AxisAngle,
        flat_hand_mean: true,
        ignore_betas: false,
        with_fingertips: true,
    };
    grasptta_mano::ManoLayer::new(model, options, candle_core::DType::F64, &candle_core::Device::Cpu)
}

/// An object of a set being written by a converter: its id, surface sample, scale (bounding-box
/// diagonal, m) and metrics context.
pub(crate) struct PreparedObject {
    pub id: u32,
    pub points: Vec<[f32; 3]>,
    pub scale: f32,
    pub ctx: grasptta_metrics::ObjectContext,
}

impl PreparedObject {
    /// Prepares `mesh` (metres), registered as object `id`, with `points` surface points.
    pub fn new(
        mesh: &grasptta_geometry::Mesh,
        id: u32,
        points: usize,
    ) -> Result<Self, grasptta_geometry::GeometryError> {
        Ok(PreparedObject {
            id,
            points: grasptta_geometry::sampling::sample_surface(mesh, points, 0).points,
            scale: mesh.bounding_box_diagonal(),
            ctx: grasptta_metrics::ObjectContext::new(mesh, grasptta_metrics::MetricsConfig::default())?,
        })
    }
}

/// The f32 metrics stored per grasp, as (tensor name, getter).
type MetricField = (&'static str, fn(&GraspMetrics) -> f64);

const METRIC_FIELDS: [MetricField; 7] = [
    ("metric.penetration_depth_cm", |m| m.penetration_depth_cm),
    ("metric.penetration_volume_surface_cm3", |m| {
        m.penetration_volume_cm3.surface
    }),
    ("metric.penetration_volume_solid_cm3", |m| {
        m.penetration_volume_cm3.solid
    }),
    ("metric.simulation_displacement_cm", |m| m.simulation_displacement_cm),
    ("metric.object_contact_pct", |m| m.object_contact_pct),
    ("metric.hand_contact_pct", |m| m.hand_contact_pct),
    ("metric.cmap_score", |m| m.cmap_score),
];

fn f32_bytes(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(f32::to_le_bytes).collect()
}

fn shard_bytes(grasps: &[Grasp], path: &Path) -> Result<Vec<u8>, DataError> {
    let g = grasps.len();
    let n = grasps[0].object_points.len();
    let v = grasps[0].hand_vertices.len();
    if grasps
        .iter()
        .any(|x| x.object_points.len() != n || x.hand_vertices.len() != v)
    {
        return Err(invalid(path, "grasps of one shard differ in point or vertex counts"));
    }
    let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = vec![
        (
            "object_points".into(),
            Dtype::F32,
            vec![g, n, 3],
            f32_bytes(grasps.iter().flat_map(|x| x.object_points.iter().flatten().copied())),
        ),
        (
            "object_scale".into(),
            Dtype::F32,
            vec![g],
            f32_bytes(grasps.iter().map(|x| x.object_scale)),
        ),
        (
            "object_id".into(),
            Dtype::I64,
            vec![g],
            grasps.iter().flat_map(|x| (x.object_id as i64).to_le_bytes()).collect(),
        ),
        (
            "mano_params".into(),
            Dtype::F32,
            vec![g, PARAMS],
            f32_bytes(grasps.iter().flat_map(|x| x.mano_params)),
        ),
        (
            "hand_vertices".into(),
            Dtype::F32,
            vec![g, v, 3],
            f32_bytes(grasps.iter().flat_map(|x| x.hand_vertices.iter().flatten().copied())),
        ),
        (
            "contact_map".into(),
            Dtype::F32,
            vec![g, n],
            f32_bytes(grasps.iter().flat_map(|x| x.contact_map.iter().copied())),
        ),
        (
            "metric.contact".into(),
            Dtype::U8,
            vec![g],
            grasps.iter().map(|x| x.metrics.contact as u8).collect(),
        ),
        (
            "metric.fingers".into(),
            Dtype::U8,
            vec![g],
            grasps.iter().map(|x| fingers_mask(&x.metrics)).collect(),
        ),
    ];
    for (name, get) in METRIC_FIELDS {
        tensors.push((
            name.into(),
            Dtype::F32,
            vec![g],
            f32_bytes(grasps.iter().map(|x| get(&x.metrics) as f32)),
        ));
    }
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let views: Vec<(String, TensorView)> = tensors
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            TensorView::new(*dtype, shape.clone(), bytes)
                .map(|t| (name.clone(), t))
                .map_err(|e| invalid(path, e.to_string()))
        })
        .collect::<Result<_, _>>()?;
    let meta = std::collections::HashMap::from([("format".to_string(), FORMAT.to_string())]);
    safetensors::serialize(views, Some(meta)).map_err(|e| invalid(path, e.to_string()))
}

fn fingers_mask(m: &GraspMetrics) -> u8 {
    let names = m.fingers.as_deref().unwrap_or(&[]);
    FINGER_NAMES
        .iter()
        .enumerate()
        .filter(|(_, f)| names.iter().any(|n| n == *f))
        .fold(0, |mask, (i, _)| mask | (1 << i))
}

/// A set opened for reading.
pub struct GraspSet {
    root: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
}

impl GraspSet {
    /// Opens the set at `root` (its `manifest.json`), refusing other formats and versions.
    pub fn open(root: &Path) -> Result<Self, DataError> {
        let path = root.join("manifest.json");
        let text = std::fs::read_to_string(&path).map_err(|e| DataError::Io {
            file: path.clone(),
            cause: e.to_string(),
        })?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| invalid(&path, format!("not a grasp-set manifest: {e}")))?;
        if manifest.format != FORMAT || manifest.format_version != FORMAT_VERSION {
            return Err(invalid(
                &path,
                format!(
                    "format {} version {}; this grasptta reads {FORMAT} version {FORMAT_VERSION}",
                    manifest.format, manifest.format_version
                ),
            ));
        }
        // Relative paths in a manifest are joined to the set's folder (and, by `merge`, to its
        // output folder, where the mesh is copied): one that climbs out with '..' would write
        // outside it. Absolute object paths, as `convert` writes for meshes left where the
        // dataset is, are read in place and never copied. Shards always lie in the folder.
        let objects = manifest.objects.iter().map(|o| ("object", &o.path, true));
        for (kind, p, may_be_absolute) in objects.chain(manifest.shards.iter().map(|s| ("shard", &s.file, false))) {
            if !(is_confined(p) || may_be_absolute && Path::new(p).is_absolute()) {
                return Err(invalid(
                    &path,
                    format!("{kind} path '{p}' leaves the set's folder: a relative path here may not be empty or contain '..'"),
                ));
            }
        }
        Ok(GraspSet {
            root: root.to_path_buf(),
            manifest,
        })
    }

    /// Every grasp of `split`, in shard order.
    pub fn read_split(&self, split: Split) -> Result<Vec<Grasp>, DataError> {
        let mut out = Vec::new();
        for shard in self.manifest.shards.iter().filter(|s| s.split == split) {
            let file = self.root.join(&shard.file);
            let grasps = read_shard(&file)?;
            if grasps.len() != shard.grasps {
                return Err(invalid(
                    &file,
                    format!("{} grasps, the manifest says {}", grasps.len(), shard.grasps),
                ));
            }
            let n = self.manifest.points_per_object;
            if let Some(g) = grasps.iter().find(|g| g.object_points.len() != n) {
                return Err(invalid(
                    &file,
                    format!(
                        "object clouds of {} points, the manifest says {n}",
                        g.object_points.len()
                    ),
                ));
            }
            let objects = self.manifest.objects.len();
            if let Some(g) = grasps.iter().find(|g| g.object_id as usize >= objects) {
                return Err(invalid(
                    &file,
                    format!(
                        "a grasp of object {}, but the manifest lists {objects} objects",
                        g.object_id
                    ),
                ));
            }
            out.extend(grasps);
        }
        Ok(out)
    }

    /// Fills [`Grasp::object_normals`] of `grasps` (read from this set) for their first `n`
    /// object points, from each object's mesh: the outward normal of the triangle each point
    /// lies on ([`grasptta_geometry::normals::outward_normals`]). Grasps of one object that
    /// share its cloud, as generated sets do, share the work.
    pub fn attach_normals(&self, grasps: &mut [Grasp], n: usize) -> Result<(), DataError> {
        use grasptta_geometry::normals::outward_normals;
        use grasptta_geometry::query::closest_triangles;
        type Cloud = Vec<[f32; 3]>;
        // Each object's last cloud and its normals.
        let mut done: std::collections::HashMap<u32, (Cloud, Cloud)> = Default::default();
        for g in grasps {
            let points = &g.object_points[..n.min(g.object_points.len())];
            if let Some((p, normals)) = done.get(&g.object_id) {
                if p.as_slice() == points {
                    g.object_normals = normals.clone();
                    continue;
                }
            }
            let path = self
                .object_path(g.object_id)
                .ok_or_else(|| invalid(&self.root, format!("no object {} in the manifest", g.object_id)))?;
            let mesh = grasptta_geometry::io::read_mesh(&path).map_err(|e| invalid(&path, e.to_string()))?;
            let triangles = closest_triangles(&mesh, points).map_err(|e| invalid(&path, e.to_string()))?;
            g.object_normals = outward_normals(&mesh, points, &triangles);
            done.insert(g.object_id, (points.to_vec(), g.object_normals.clone()));
        }
        Ok(())
    }

    /// The mesh path of object `id`, resolved against the root.
    pub fn object_path(&self, id: u32) -> Option<PathBuf> {
        self.manifest.objects.get(id as usize).map(|o| self.root.join(&o.path))
    }
}

/// Whether `path` is relative and stays inside the folder it is joined to: only plain names
/// (and `.`), no `..`, root or drive prefix.
fn is_confined(path: &str) -> bool {
    use std::path::Component;
    !path.is_empty()
        && Path::new(path)
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

/// Joins grasp sets made with the same hand and settings (the parts of `synth --shard`) into
/// one at `out`: objects are renumbered and their meshes copied to `out`, grasps rewritten into
/// new shards of `per_shard`.
pub fn merge_sets(parts: &[PathBuf], out: &Path, per_shard: usize) -> Result<Manifest, DataError> {
    let sets: Vec<GraspSet> = parts.iter().map(|p| GraspSet::open(p)).collect::<Result<_, _>>()?;
    let first = sets.first().ok_or_else(|| invalid(out, "no sets to merge"))?;
    let mut seen = Vec::new();
    for path in parts {
        let real = path.canonicalize().map_err(|e| DataError::Io {
            file: path.clone(),
            cause: e.to_string(),
        })?;
        if seen.contains(&real) {
            return Err(invalid(path, "given twice: its grasps would be counted twice"));
        }
        seen.push(real);
    }
    for (set, path) in sets.iter().zip(parts) {
        let m = &set.manifest;
        if m.hand != first.manifest.hand
            || m.generator != first.manifest.generator
            || m.points_per_object != first.manifest.points_per_object
        {
            return Err(invalid(
                path,
                "made with another hand, settings or point count than the first part: merge parts of one run",
            ));
        }
    }
    in_new_folder(out, || write_merged(&sets, out, per_shard))
}

/// The writing half of [`merge_sets`], on checked parts.
fn write_merged(sets: &[GraspSet], out: &Path, per_shard: usize) -> Result<Manifest, DataError> {
    let fm = &sets[0].manifest;
    let mut writer = SetWriter::create(
        out,
        fm.hand.clone(),
        fm.points_per_object,
        fm.generator.clone(),
        fm.seed,
        per_shard,
    )?;
    for set in sets {
        let mut ids = Vec::new();
        for (i, o) in set.manifest.objects.iter().enumerate() {
            let (from, to) = (set.object_path(i as u32).expect("listed"), out.join(&o.path));
            if from != to {
                if let Some(dir) = to.parent() {
                    std::fs::create_dir_all(dir).map_err(|e| DataError::Io {
                        file: dir.to_path_buf(),
                        cause: e.to_string(),
                    })?;
                }
                std::fs::copy(&from, &to).map_err(|e| DataError::Io {
                    file: from.clone(),
                    cause: e.to_string(),
                })?;
            }
            ids.push(writer.add_object(o.path.clone(), o.family.clone(), o.split));
        }
        for split in [Split::Train, Split::Val, Split::Test, Split::OutOfDomain] {
            for mut g in set.read_split(split)? {
                g.object_id = ids[g.object_id as usize];
                writer.add_grasp(g)?;
            }
        }
    }
    writer.finish()
}

/// Reads one shard file.
pub fn read_shard(path: &Path) -> Result<Vec<Grasp>, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::Io {
        file: path.to_path_buf(),
        cause: e.to_string(),
    })?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| invalid(path, format!("not a safetensors file: {e}")))?;
    let get = |name: &str, dtype: Dtype| -> Result<(Vec<usize>, &[u8]), DataError> {
        let t = st
            .tensor(name)
            .map_err(|_| invalid(path, format!("no tensor '{name}'")))?;
        if t.dtype() != dtype {
            return Err(invalid(
                path,
                format!("'{name}' is {:?}, expected {dtype:?}", t.dtype()),
            ));
        }
        Ok((t.shape().to_vec(), t.data()))
    };
    let f32s = |b: &[u8]| -> Vec<f32> {
        b.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    let (shape, points) = get("object_points", Dtype::F32)?;
    let [g, n, 3] = shape[..] else {
        return Err(invalid(
            path,
            format!("object_points has shape {shape:?}, expected [G, N, 3]"),
        ));
    };
    let (vshape, verts) = get("hand_vertices", Dtype::F32)?;
    let [_, v, 3] = vshape[..] else {
        return Err(invalid(
            path,
            format!("hand_vertices has shape {vshape:?}, expected [G, V, 3]"),
        ));
    };
    let expect = |name: &str, dtype: Dtype, want: &[usize]| -> Result<&[u8], DataError> {
        let (s, b) = get(name, dtype)?;
        if s != want {
            return Err(invalid(path, format!("'{name}' has shape {s:?}, expected {want:?}")));
        }
        Ok(b)
    };
    let points = f32s(points);
    let verts = f32s(verts);
    expect("hand_vertices", Dtype::F32, &[g, v, 3])?;
    let scale = f32s(expect("object_scale", Dtype::F32, &[g])?);
    let ids: Vec<i64> = expect("object_id", Dtype::I64, &[g])?
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect();
    let params = f32s(expect("mano_params", Dtype::F32, &[g, PARAMS])?);
    let cmap = f32s(expect("contact_map", Dtype::F32, &[g, n])?);
    let contact = expect("metric.contact", Dtype::U8, &[g])?;
    let fingers = expect("metric.fingers", Dtype::U8, &[g])?;
    let mut metric = BTreeMap::new();
    for (name, _) in METRIC_FIELDS {
        metric.insert(name, f32s(expect(name, Dtype::F32, &[g])?));
    }
    let triples = |flat: &[f32]| -> Vec<[f32; 3]> { flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() };
    (0..g)
        .map(|i| {
            let m = |name: &str| metric[name][i] as f64;
            let names: Vec<String> = FINGER_NAMES
                .iter()
                .enumerate()
                .filter(|(b, _)| fingers[i] >> b & 1 == 1)
                .map(|(_, f)| f.to_string())
                .collect();
            Ok(Grasp {
                object_id: u32::try_from(ids[i])
                    .map_err(|_| invalid(path, format!("object_id {} out of range", ids[i])))?,
                object_points: triples(&points[i * n * 3..(i + 1) * n * 3]),
                object_normals: Vec::new(),
                object_scale: scale[i],
                mano_params: params[i * PARAMS..(i + 1) * PARAMS].try_into().expect("61 values"),
                hand_vertices: triples(&verts[i * v * 3..(i + 1) * v * 3]),
                contact_map: cmap[i * n..(i + 1) * n].to_vec(),
                metrics: GraspMetrics {
                    penetration_depth_cm: m("metric.penetration_depth_cm"),
                    penetration_volume_cm3: PenetrationVolume {
                        surface: m("metric.penetration_volume_surface_cm3"),
                        solid: m("metric.penetration_volume_solid_cm3"),
                    },
                    simulation_displacement_cm: m("metric.simulation_displacement_cm"),
                    // Not stored: it follows from the depth with the default threshold.
                    simulation_disputed: m("metric.penetration_depth_cm")
                        > 100.0 * f64::from(grasptta_metrics::MetricsConfig::default().disputed_depth_m),
                    contact: contact[i] == 1,
                    object_contact_pct: m("metric.object_contact_pct"),
                    hand_contact_pct: m("metric.hand_contact_pct"),
                    fingers_in_contact: Some(names.len()),
                    fingers: Some(names),
                    cmap_score: m("metric.cmap_score"),
                },
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn grasp(object_id: u32, n: usize, seed: u64) -> Grasp {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut p3 =
            |k: usize| -> Vec<[f32; 3]> { (0..k).map(|_| [0; 3].map(|_| rng.random_range(-0.1..0.1))).collect() };
        let (object_points, hand_vertices) = (p3(n), p3(778));
        // Metrics already at f32 precision, since that is what a shard keeps.
        let r = |x: f32| x as f64;
        Grasp {
            object_id,
            object_points,
            object_normals: Vec::new(),
            object_scale: 0.1 + seed as f32 * 1e-3,
            mano_params: std::array::from_fn(|i| i as f32 * 0.01 - seed as f32),
            hand_vertices,
            contact_map: (0..n).map(|i| (i as f32 / n as f32).max(1e-3)).collect(),
            metrics: GraspMetrics {
                penetration_depth_cm: r(0.25),
                penetration_volume_cm3: PenetrationVolume {
                    surface: r(1.5),
                    solid: r(0.75 + seed as f32),
                },
                simulation_displacement_cm: r(1.1),
                simulation_disputed: false,
                contact: seed % 2 == 0,
                object_contact_pct: r(12.5),
                hand_contact_pct: r(3.25),
                fingers_in_contact: Some(2),
                fingers: Some(vec!["thumb".into(), "ring".into()]),
                cmap_score: r(20.0),
            },
        }
    }

    fn hand() -> HandRef {
        HandRef {
            name: "test_hand".into(),
            sha256: "00".repeat(32),
        }
    }

    #[test]
    fn a_set_reads_back_exactly_with_its_manifest() {
        let root = std::env::temp_dir().join(format!("grasptta-shards-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let n = 50;
        let mut w = SetWriter::create(&root, hand(), n, serde_json::json!({"k": 3}), 7, 2).unwrap();
        let a = w.add_object("objects/a.obj".into(), Some("box".into()), Split::Train);
        let b = w.add_object("objects/b.obj".into(), Some("torus".into()), Split::OutOfDomain);
        let c = w.add_object("real/c.ply".into(), None, Split::Val);
        let grasps: Vec<Grasp> = [(a, 0), (a, 1), (b, 2), (a, 3), (c, 4), (b, 5), (a, 6)]
            .iter()
            .map(|&(o, s)| grasp(o, n, s))
            .collect();
        for g in &grasps {
            w.add_grasp(g.clone()).unwrap();
        }
        let manifest = w.finish().unwrap();
        // Train: 4 grasps in 2 shards; out-of-domain 2 in 1; val 1 in 1.
        let files: Vec<&str> = manifest.shards.iter().map(|s| s.file.as_str()).collect();
        assert_eq!(
            files,
            [
                "train-00000.safetensors",
                "out_of_domain-00000.safetensors",
                "train-00001.safetensors",
                "val-00000.safetensors"
            ]
        );
        assert_eq!(manifest.splits["train"], 4);
        assert_eq!(manifest.families["box"], Counts { objects: 1, grasps: 4 });
        assert_eq!(manifest.families["none"], Counts { objects: 1, grasps: 1 });

        let set = GraspSet::open(&root).unwrap();
        assert_eq!(set.manifest, manifest);
        let train = set.read_split(Split::Train).unwrap();
        let want: Vec<&Grasp> = grasps.iter().filter(|g| g.object_id == a).collect();
        assert_eq!(train.iter().collect::<Vec<_>>(), want);
        assert_eq!(set.read_split(Split::Val).unwrap(), vec![grasps[4].clone()]);
        assert_eq!(set.object_path(c).unwrap(), root.join("real/c.ply"));
        assert!(set.read_split(Split::Test).unwrap().is_empty());

        // Another format version is refused, naming the file.
        let text = std::fs::read_to_string(root.join("manifest.json")).unwrap();
        std::fs::write(
            root.join("manifest.json"),
            text.replace("\"format_version\": 1", "\"format_version\": 9"),
        )
        .unwrap();
        let err = GraspSet::open(&root).err().unwrap().to_string();
        assert!(err.contains("manifest.json") && err.contains("version 9"), "{err}");
        // A shard without a tensor says which.
        std::fs::write(
            root.join("val-00000.safetensors"),
            safetensors::serialize(Vec::<(String, TensorView)>::new(), None).unwrap(),
        )
        .unwrap();
        let err = read_shard(&root.join("val-00000.safetensors"))
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("no tensor 'object_points'"), "{err}");
        std::fs::remove_dir_all(&root).unwrap();
    }

    /// Normals attached from a box mesh (its triangles turned inward, to test the turning)
    /// are each point's face axis; moved into another frame by [`crate::batches::transform`]
    /// they turn with it, and [`crate::batches::to_batch`] carries them.
    #[test]
    fn attached_normals_are_the_meshs_outward_face_normals() {
        let root = std::env::temp_dir().join(format!("grasptta-normals-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let mut mesh = grasptta_geometry::shapes::cuboid([-0.03, -0.02, -0.05], [0.03, 0.02, 0.05]);
        mesh.triangles.iter_mut().for_each(|t| t.swap(1, 2));
        std::fs::create_dir_all(root.join("objects")).unwrap();
        grasptta_geometry::io::write_mesh(&root.join("objects/box.ply"), &mesh, None).unwrap();
        let n = 60;
        let mut w = SetWriter::create(&root, hand(), n, serde_json::json!({}), 1, 8).unwrap();
        let id = w.add_object("objects/box.ply".into(), Some("box".into()), Split::Train);
        // Points on the six faces in turn, with the axis each should get.
        let half = [0.03f32, 0.02, 0.05];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let (mut points, mut axes) = (Vec::new(), Vec::new());
        for i in 0..n {
            let (axis, sign) = (i % 3, if i % 2 == 0 { 1.0f32 } else { -1.0 });
            let mut p: [f32; 3] = [0, 1, 2].map(|k| rng.random_range(-0.9..0.9) * half[k]);
            p[axis] = sign * half[axis];
            points.push(p);
            let mut a = [0.0f32; 3];
            a[axis] = sign;
            axes.push(a);
        }
        for s in 0..2 {
            let mut g = grasp(id, n, s);
            g.object_points = points.clone();
            w.add_grasp(g).unwrap();
        }
        w.finish().unwrap();
        let set = GraspSet::open(&root).unwrap();
        let mut grasps = set.read_split(Split::Train).unwrap();
        assert!(
            grasps.iter().all(|g| g.object_normals.is_empty()),
            "shards hold no normals"
        );
        set.attach_normals(&mut grasps, n).unwrap();
        for g in &grasps {
            for (got, want) in g.object_normals.iter().zip(&axes) {
                assert!((0..3).all(|k| (got[k] - want[k]).abs() < 1e-5), "{got:?} vs {want:?}");
            }
        }
        // A quarter turn about z: x ↦ y, y ↦ −x; the translation leaves normals alone.
        let motion = grasptta_geometry::frame::RigidMotion {
            rotation: [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            translation: [0.1, 0.2, 0.3],
        };
        let model = grasptta_mano::format::load_hand(None).unwrap();
        crate::batches::transform(&mut grasps[0], &model, &motion);
        let batch = crate::batches::to_batch(&grasps, &[0, 1], n, &candle_core::Device::Cpu).unwrap();
        let surface = batch.surface.unwrap();
        let moved: Vec<Vec<f32>> = grasps[0].object_points.iter().map(|p| p.to_vec()).collect();
        assert_eq!(
            surface.points.to_vec3::<f32>().unwrap()[0],
            moved,
            "the points the normals belong to"
        );
        let normals: Vec<Vec<Vec<f32>>> = surface.normals.to_vec3().unwrap();
        for (got, a) in normals[0].iter().zip(&axes) {
            let want = [-a[1], a[0], a[2]];
            assert!((0..3).all(|k| (got[k] - want[k]).abs() < 1e-5), "{got:?} vs {want:?}");
        }
        // The samples are as many as the grasp with the fewest normals has; with none, none.
        grasps[1].object_normals.truncate(n / 2);
        let batch = crate::batches::to_batch(&grasps, &[0, 1], n, &candle_core::Device::Cpu).unwrap();
        assert_eq!(batch.surface.unwrap().normals.dims(), &[2, n / 2, 3]);
        grasps[1].object_normals.clear();
        assert!(crate::batches::to_batch(&grasps, &[0, 1], n, &candle_core::Device::Cpu)
            .unwrap()
            .surface
            .is_none());
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn grasps_with_the_wrong_point_count_are_refused() {
        let root = std::env::temp_dir().join(format!("grasptta-shards-bad-{}", std::process::id()));
        let mut w = SetWriter::create(&root, hand(), 50, serde_json::json!({}), 0, 8).unwrap();
        let a = w.add_object("a.obj".into(), None, Split::Train);
        assert!(w.add_grasp(grasp(a, 40, 0)).is_err());
        assert!(w.add_grasp(grasp(a + 1, 50, 0)).is_err());
        std::fs::remove_dir_all(&root).unwrap();
    }

    /// A manifest edited by hand: paths that leave the folder are refused before anything is
    /// read or copied, a grasp of an object the manifest does not list is refused, and `merge`
    /// refuses a part given twice.
    #[test]
    fn a_crafted_manifest_cannot_reach_outside_its_set() {
        let base = std::env::temp_dir().join(format!("grasptta-shards-crafted-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let root = base.join("set");
        let mut w = SetWriter::create(&root, hand(), 10, serde_json::json!({}), 0, 8).unwrap();
        w.add_object("a.obj".into(), None, Split::Train);
        let b = w.add_object("b.obj".into(), None, Split::Train);
        w.add_grasp(grasp(b, 10, 0)).unwrap();
        w.finish().unwrap();
        std::fs::write(root.join("a.obj"), "v 0 0 0\n").unwrap();
        std::fs::write(root.join("b.obj"), "v 0 0 0\n").unwrap();
        let path = root.join("manifest.json");
        let original: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let write = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut m = original.clone();
            edit(&mut m);
            std::fs::write(&path, serde_json::to_string(&m).unwrap()).unwrap();
        };
        for bad in ["../escaped.obj", "objects/../../escaped.obj", ""] {
            write(&|m| m["objects"][0]["path"] = bad.into());
            let err = GraspSet::open(&root).err().expect(bad).to_string();
            assert!(err.contains("leaves the set's folder"), "{bad}: {err}");
            let out = base.join("merged");
            assert!(merge_sets(std::slice::from_ref(&root), &out, 8).is_err());
            assert!(!base.join("escaped.obj").exists() && !out.exists());
        }
        write(&|m| m["shards"][0]["file"] = "../train-00000.safetensors".into());
        assert!(GraspSet::open(&root).is_err());
        let absolute = root.join("a.obj").to_string_lossy().into_owned();
        write(&|m| m["shards"][0]["file"] = absolute.clone().into());
        assert!(GraspSet::open(&root).is_err(), "a shard outside the folder");
        // An absolute object path (a converted dataset's mesh) is read where it is.
        write(&|m| m["objects"][0]["path"] = absolute.clone().into());
        assert_eq!(
            GraspSet::open(&root).unwrap().object_path(0).unwrap(),
            root.join("a.obj")
        );

        // The grasp is of object 1; a manifest listing one object cannot place it.
        write(&|m| {
            m["objects"].as_array_mut().unwrap().pop();
        });
        let err = GraspSet::open(&root)
            .unwrap()
            .read_split(Split::Train)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("object 1") && err.contains("lists 1 objects"), "{err}");

        write(&|_| {});
        let twice = [root.clone(), base.join("set/.")];
        let err = merge_sets(&twice, &base.join("merged"), 8).err().unwrap().to_string();
        assert!(err.contains("given twice"), "{err}");
        let merged = merge_sets(std::slice::from_ref(&root), &base.join("merged"), 8).unwrap();
        assert_eq!(merged.splits["train"], 1);
        std::fs::remove_dir_all(&base).unwrap();
    }
}
