//! The native hand-model file: one safetensors file.
//!
//! Tensor names equal the MANO pickle's keys, so anyone who knows MANO can read it with any
//! safetensors library:
//!
//! | tensor | dtype | shape | meaning |
//! |---|---|---|---|
//! | `v_template` | F64 | [V, 3] | rest-pose vertices, metres |
//! | `f` | U32 | [F, 3] | triangles, outward orientation |
//! | `shapedirs` | F64 | [V, 3, S] | shape blend shapes, metres per unit β |
//! | `posedirs` | F64 | [V, 3, 135] | pose correctives on vec(R₁..₁₅ − I) |
//! | `J_regressor` | F64 | [16, V] | dense joint regressor |
//! | `weights` | F64 | [V, 16] | skinning weights |
//! | `kintree_table` | I64 | [2, 16] | row 0 parents (root 4294967295, as MANO), row 1 joint ids |
//! | `hands_components` | F64 | [45, 45] | PCA pose basis, one component per row |
//! | `hands_mean` | F64 | `[45]` | mean pose, axis-angle radians |
//! | `fingertips` | U32 | `[5]` | fingertip vertices: thumb, index, middle, ring, pinky |
//! | `region.<name>` | U32 | `[n]` | contact-prior regions: thumb, index, middle, ring, pinky, palm |
//! | `finger.<name>` | U32 | `[n]` | finger vertex sets: thumb, index, middle, ring, pinky |
//!
//! Metadata (string map): `format` = `grasptta-mano`, `format_version` = `1`, `name`, `side`
//! (`right`/`left`), `source`, `licence`.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::model::{ManoModel, Side, NUM_JOINTS};
use crate::ManoError;

/// Value of the `format` metadata entry.
pub const FORMAT_NAME: &str = "grasptta-mano";
/// Value of the `format_version` metadata entry.
pub const FORMAT_VERSION: &str = "1";
/// How MANO's pickle writes the root's parent (an unsigned -1).
pub const ROOT_PARENT_IN_FILE: i64 = 4294967295;

fn bytes_of<T: Copy>(values: &[T], to_le: impl Fn(T) -> Vec<u8>) -> Vec<u8> {
    values.iter().flat_map(|&v| to_le(v)).collect()
}

/// Serialises a model to safetensors bytes (deterministic: tensors sorted by name).
pub fn to_bytes(model: &ManoModel) -> Result<Vec<u8>, ManoError> {
    model.validate()?;
    let v = model.num_vertices();
    let f64s = |a: &[f64]| bytes_of(a, |x| x.to_le_bytes().to_vec());
    let u32s = |a: &[u32]| bytes_of(a, |x| x.to_le_bytes().to_vec());
    let mut kintree: Vec<i64> = model
        .parents
        .iter()
        .map(|&p| if p < 0 { ROOT_PARENT_IN_FILE } else { p })
        .collect();
    kintree.extend(0..NUM_JOINTS as i64);
    let faces: Vec<u32> = model.faces.iter().flatten().copied().collect();
    let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = vec![
        ("v_template".into(), Dtype::F64, vec![v, 3], f64s(&model.v_template)),
        ("f".into(), Dtype::U32, vec![model.faces.len(), 3], u32s(&faces)),
        (
            "shapedirs".into(),
            Dtype::F64,
            vec![v, 3, model.num_betas],
            f64s(&model.shapedirs),
        ),
        ("posedirs".into(), Dtype::F64, vec![v, 3, 135], f64s(&model.posedirs)),
        (
            "J_regressor".into(),
            Dtype::F64,
            vec![NUM_JOINTS, v],
            f64s(&model.j_regressor),
        ),
        ("weights".into(), Dtype::F64, vec![v, NUM_JOINTS], f64s(&model.weights)),
        (
            "kintree_table".into(),
            Dtype::I64,
            vec![2, NUM_JOINTS],
            bytes_of(&kintree, |x| x.to_le_bytes().to_vec()),
        ),
        (
            "hands_components".into(),
            Dtype::F64,
            vec![45, 45],
            f64s(&model.hands_components),
        ),
        ("hands_mean".into(), Dtype::F64, vec![45], f64s(&model.hands_mean)),
        ("fingertips".into(), Dtype::U32, vec![5], u32s(&model.fingertips)),
    ];
    for (prefix, sets) in [("region", &model.regions), ("finger", &model.fingers)] {
        for (name, ids) in sets {
            tensors.push((format!("{prefix}.{name}"), Dtype::U32, vec![ids.len()], u32s(ids)));
        }
    }
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let views = tensors
        .iter()
        .map(|(n, d, s, b)| Ok((n.clone(), TensorView::new(*d, s.clone(), b)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| ManoError::Format(e.to_string()))?;
    let metadata = HashMap::from([
        ("format".to_string(), FORMAT_NAME.to_string()),
        ("format_version".to_string(), FORMAT_VERSION.to_string()),
        ("name".to_string(), model.name.clone()),
        ("side".to_string(), model.side.as_str().to_string()),
        ("source".to_string(), model.source.clone()),
        ("licence".to_string(), model.licence.clone()),
    ]);
    let bytes = safetensors::serialize(views, Some(metadata)).map_err(|e| ManoError::Format(e.to_string()))?;
    Ok(canonical_header(bytes))
}

/// Rewrites the JSON header with its keys sorted: `safetensors` writes the metadata map in
/// hash order, which would make the same model serialise to different bytes from run to run.
fn canonical_header(mut bytes: Vec<u8>) -> Vec<u8> {
    use std::collections::BTreeMap;
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8-byte length")) as usize;
    let Ok(header) = serde_json::from_slice::<BTreeMap<String, serde_json::Value>>(&bytes[8..8 + n]) else {
        return bytes;
    };
    let sorted: BTreeMap<String, serde_json::Value> = header
        .into_iter()
        .map(|(k, v)| match v.as_object() {
            Some(o) if k == "__metadata__" => {
                let meta: BTreeMap<String, serde_json::Value> = o.iter().map(|(a, b)| (a.clone(), b.clone())).collect();
                (k, serde_json::to_value(meta).expect("string map"))
            }
            _ => (k, v),
        })
        .collect();
    let mut text = serde_json::to_string(&sorted).expect("JSON header").into_bytes();
    if text.len() > n {
        return bytes;
    }
    text.resize(n, b' ');
    bytes[8..8 + n].copy_from_slice(&text);
    bytes
}

/// Writes a model file atomically.
pub fn save(model: &ManoModel, path: &Path) -> Result<(), ManoError> {
    let bytes = to_bytes(model)?;
    grasptta_geometry::io::write_atomic(path, &bytes).map_err(|e| ManoError::Io(e.to_string()))
}

/// The bundled default hand (`data/procedural_right.safetensors` of this crate, CC0), compiled in so
/// that every command works without a hand file.
const BUNDLED_HAND: &[u8] = include_bytes!("../data/procedural_right.safetensors");

/// The hand model at `path`, or the bundled procedural hand when `path` is `None`.
pub fn load_hand(path: Option<&Path>) -> Result<ManoModel, ManoError> {
    match path {
        Some(p) => load(p),
        None => from_bytes(BUNDLED_HAND),
    }
}

/// Reads a model file written by [`save`] (or by any tool following the table above).
pub fn load(path: &Path) -> Result<ManoModel, ManoError> {
    let bytes =
        std::fs::read(path).map_err(|e| ManoError::Io(format!("cannot read hand model '{}': {e}", path.display())))?;
    from_bytes(&bytes).map_err(|e| e.in_file(path))
}

/// Parses safetensors bytes into a validated model.
pub fn from_bytes(bytes: &[u8]) -> Result<ManoModel, ManoError> {
    let fmt = |m: String| ManoError::Format(m);
    let st = SafeTensors::deserialize(bytes).map_err(|e| fmt(format!("not a safetensors file: {e}")))?;
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| fmt(e.to_string()))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(FORMAT_NAME) {
        return Err(fmt(format!(
            "safetensors file is not a grasptta hand model (metadata 'format' is {:?}, expected \"{FORMAT_NAME}\")",
            meta.get("format")
        )));
    }
    let get = |name: &str, dtype: Dtype| -> Result<(Vec<usize>, &[u8]), ManoError> {
        let t = st
            .tensor(name)
            .map_err(|_| fmt(format!("tensor '{name}' is missing")))?;
        if t.dtype() != dtype {
            return Err(fmt(format!("tensor '{name}' is {:?}, expected {dtype:?}", t.dtype())));
        }
        Ok((t.shape().to_vec(), t.data()))
    };
    let f64s = |name: &str, rank: usize| -> Result<(Vec<usize>, Vec<f64>), ManoError> {
        let (shape, data) = get(name, Dtype::F64)?;
        if shape.len() != rank {
            return Err(fmt(format!(
                "tensor '{name}' has shape {shape:?}, expected rank {rank}"
            )));
        }
        Ok((
            shape,
            data.chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
                .collect(),
        ))
    };
    let u32s = |name: &str| -> Result<(Vec<usize>, Vec<u32>), ManoError> {
        let (shape, data) = get(name, Dtype::U32)?;
        Ok((
            shape,
            data.chunks_exact(4)
                .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
        ))
    };
    let (_, v_template) = f64s("v_template", 2)?;
    let (fshape, f) = u32s("f")?;
    if fshape.len() != 2 || fshape[1] != 3 {
        return Err(fmt(format!("tensor 'f' has shape {fshape:?}, expected [F, 3]")));
    }
    let (sshape, shapedirs) = f64s("shapedirs", 3)?;
    let (kshape, kin) = get("kintree_table", Dtype::I64)?;
    if kshape != [2, NUM_JOINTS] {
        return Err(fmt(format!("kintree_table has shape {kshape:?}, expected [2, 16]")));
    }
    let kin: Vec<i64> = kin
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let mut parents = [0i64; NUM_JOINTS];
    for (j, p) in parents.iter_mut().enumerate() {
        *p = if kin[j] == ROOT_PARENT_IN_FILE || kin[j] < 0 {
            -1
        } else {
            kin[j]
        };
    }
    let (_, tips) = u32s("fingertips")?;
    let fingertips: [u32; 5] = tips
        .try_into()
        .map_err(|_| fmt("tensor 'fingertips' must hold 5 ids".into()))?;
    let mut regions = BTreeMap::new();
    let mut fingers = BTreeMap::new();
    for name in st.names() {
        if let Some(r) = name.strip_prefix("region.") {
            regions.insert(r.to_string(), u32s(name)?.1);
        } else if let Some(r) = name.strip_prefix("finger.") {
            fingers.insert(r.to_string(), u32s(name)?.1);
        }
    }
    let side = match meta.get("side").map(String::as_str) {
        Some("right") => Side::Right,
        Some("left") => Side::Left,
        other => {
            return Err(fmt(format!(
                "metadata 'side' is {other:?}, expected \"right\" or \"left\""
            )))
        }
    };
    let model = ManoModel {
        name: meta.get("name").cloned().unwrap_or_default(),
        side,
        source: meta.get("source").cloned().unwrap_or_default(),
        licence: meta.get("licence").cloned().unwrap_or_default(),
        v_template,
        faces: f.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
        num_betas: sshape[2],
        shapedirs,
        posedirs: f64s("posedirs", 3)?.1,
        j_regressor: f64s("J_regressor", 2)?.1,
        weights: f64s("weights", 2)?.1,
        parents,
        hands_components: f64s("hands_components", 2)?.1,
        hands_mean: f64s("hands_mean", 1)?.1,
        fingertips,
        regions,
        fingers,
    };
    model.validate()?;
    Ok(model)
}
