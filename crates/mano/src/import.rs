//! Reading the licensed MANO pickles (`MANO_RIGHT.pkl`, `MANO_LEFT.pkl`, v1.2) without Python.
//!
//! The file is a Python-2 pickle (protocol 2) of a dict holding numpy arrays, `chumpy.ch.Ch`
//! objects (their array is the `x` entry of their state), one `chumpy.reordering.Select` (the
//! shape blend shapes: `a.x.ravel()[idxs].reshape(preferred_shape)`), a
//! `scipy.sparse.csc_matrix` (the joint regressor) and sets. [`crate::pickle`] parses it into a
//! value tree; this module interprets those classes as data, without running any of them.

use std::path::Path;

use crate::model::{ManoModel, OfficialRegions, Side, HAND_POSE_DIM, MANO_PARENTS, NUM_JOINTS};
use crate::pickle::{self, Object, Value};
use crate::ManoError;

/// Vertex and face counts of the official MANO topology.
pub const MANO_VERTICES: usize = 778;
/// Face count of the official MANO topology.
pub const MANO_FACES: usize = 1538;

/// A dense n-dimensional array decoded from a pickle, values widened to f64 (exact for every
/// integer type MANO uses and for f32/f64), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f64>,
}

fn not_mano(msg: impl Into<String>) -> ManoError {
    ManoError::NotMano(msg.into())
}

/// How deep chumpy objects may wrap one another (MANO's nest two or three): a pickle can make
/// an object that contains itself, and following it without a bound overflows the stack.
const MAX_WRAPPING: usize = 16;

/// The most values a decoded array may hold (MANO's largest, `shapedirs`, has 778·3·10): sizes
/// come from the file and are checked before anything is allocated.
const MAX_VALUES: usize = 1 << 24;

/// The product of `shape`, refused when it overflows or exceeds [`MAX_VALUES`].
fn element_count(shape: &[usize], key: &str) -> Result<usize, ManoError> {
    shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .filter(|&n| n <= MAX_VALUES)
        .ok_or_else(|| {
            not_mano(format!(
                "'{key}': shape {shape:?} is larger than any MANO array ({MAX_VALUES} values)"
            ))
        })
}

/// Non-negative integers of a tuple (shapes), or None.
fn dims(v: &Value) -> Option<Vec<usize>> {
    v.items()?
        .iter()
        .map(|d| d.as_int().and_then(|d| usize::try_from(d).ok()))
        .collect()
}

/// Decodes a pickled value into an array: numpy ndarray, chumpy Ch/Select, scipy CSC/CSR matrix.
pub fn to_array(v: &Value, key: &str) -> Result<Array, ManoError> {
    array_within(v, key, MAX_WRAPPING)
}

/// [`to_array`] following at most `depth` more levels of wrapping.
fn array_within(v: &Value, key: &str, depth: usize) -> Result<Array, ManoError> {
    let Some(depth) = depth.checked_sub(1) else {
        return Err(not_mano(format!(
            "'{key}': objects nested more than {MAX_WRAPPING} deep (or one that contains itself)"
        )));
    };
    let Value::Object(o) = v else {
        return Err(not_mano(format!("'{key}' is a {}, not an array", v.kind())));
    };
    let o = o.borrow();
    let (module, name) = (o.callable.0.as_str(), o.callable.1.as_str());
    match name {
        "_reconstruct" if module.starts_with("numpy") => ndarray(&o, key),
        "Select" if module.starts_with("chumpy") => {
            let state = o
                .state
                .as_ref()
                .ok_or_else(|| not_mano(format!("'{key}': Select without state")))?;
            let field = |f: &str| {
                state
                    .dict_get(f)
                    .ok_or_else(|| not_mano(format!("'{key}': Select has no '{f}'")))
            };
            let a = array_within(&field("a")?, key, depth)?;
            let idxs = array_within(&field("idxs")?, key, depth)?;
            let shape = dims(&field("preferred_shape")?)
                .ok_or_else(|| not_mano(format!("'{key}': preferred_shape is not a tuple of integers ≥ 0")))?;
            element_count(&shape, key)?;
            let data = idxs
                .data
                .iter()
                .map(|&i| {
                    (i >= 0.0 && i.fract() == 0.0)
                        .then(|| a.data.get(i as usize).copied())
                        .flatten()
                })
                .collect::<Option<Vec<f64>>>()
                .ok_or_else(|| not_mano(format!("'{key}': Select index out of range")))?;
            if shape.iter().product::<usize>() != data.len() {
                return Err(not_mano(format!(
                    "'{key}': Select of {} values cannot take shape {shape:?}",
                    data.len()
                )));
            }
            Ok(Array { shape, data })
        }
        _ if module.starts_with("chumpy") => {
            let x = o
                .state
                .as_ref()
                .and_then(|s| s.dict_get("x"))
                .ok_or_else(|| not_mano(format!("'{key}': {module}.{name} has no 'x' in its state")))?;
            array_within(&x, key, depth)
        }
        "csc_matrix" | "csr_matrix" if module.starts_with("scipy.sparse") => {
            sparse(&o, name == "csc_matrix", key, depth)
        }
        _ => Err(not_mano(format!("'{key}' is a {module}.{name}, not an array"))),
    }
}

fn ndarray(o: &Object, key: &str) -> Result<Array, ManoError> {
    let bad = |m: &str| not_mano(format!("'{key}': numpy array {m}"));
    let state = o
        .state
        .as_ref()
        .and_then(Value::items)
        .ok_or_else(|| bad("without a state tuple"))?;
    // (version, shape, dtype, is_fortran, data); version 1 adds the leading int.
    let s: &[Value] = if state.len() == 5 {
        &state[1..]
    } else if state.len() == 4 {
        &state[..]
    } else {
        return Err(bad("state has an unexpected length"));
    };
    let shape = dims(&s[0]).ok_or_else(|| bad("shape is not a tuple of integers ≥ 0"))?;
    let (code, big_endian) = dtype(&s[1]).ok_or_else(|| bad("has an unreadable dtype"))?;
    let fortran = s[2].as_int().ok_or_else(|| bad("has no order flag"))? != 0;
    let Value::Bytes(raw) = &s[3] else {
        return Err(bad(&format!(
            "data is a {} (object arrays are not supported)",
            s[3].kind()
        )));
    };
    let n = element_count(&shape, key)?;
    let size = match code.as_str() {
        "f8" | "i8" | "u8" => 8,
        "f4" | "i4" | "u4" => 4,
        "i2" | "u2" => 2,
        "i1" | "u1" | "b1" => 1,
        other => return Err(bad(&format!("has unsupported dtype '{other}'"))),
    };
    if raw.len() != n * size {
        return Err(bad(&format!("holds {} bytes for shape {shape:?} of {code}", raw.len())));
    }
    let data: Vec<f64> = raw
        .chunks_exact(size)
        .map(|c| {
            let mut b = c.to_vec();
            if big_endian {
                b.reverse();
            }
            match code.as_str() {
                "f8" => f64::from_le_bytes(b.try_into().unwrap()),
                "f4" => f32::from_le_bytes(b.try_into().unwrap()) as f64,
                "i8" => i64::from_le_bytes(b.try_into().unwrap()) as f64,
                "u8" => u64::from_le_bytes(b.try_into().unwrap()) as f64,
                "i4" => i32::from_le_bytes(b.try_into().unwrap()) as f64,
                "u4" => u32::from_le_bytes(b.try_into().unwrap()) as f64,
                "i2" => i16::from_le_bytes(b.try_into().unwrap()) as f64,
                "u2" => u16::from_le_bytes(b.try_into().unwrap()) as f64,
                "i1" => b[0] as i8 as f64,
                _ => b[0] as f64,
            }
        })
        .collect();
    let data = if fortran && shape.len() > 1 {
        fortran_to_c(&data, &shape)
    } else {
        data
    };
    Ok(Array { shape, data })
}

/// numpy.dtype(code, 0, 1) with state (3, byteorder, ...): returns (code, big-endian?).
fn dtype(v: &Value) -> Option<(String, bool)> {
    let Value::Object(o) = v else { return None };
    let o = o.borrow();
    if o.callable.1 != "dtype" {
        return None;
    }
    let code = o.args.first()?.as_text()?;
    let order = o
        .state
        .as_ref()
        .and_then(Value::items)
        .and_then(|s| s.get(1).and_then(Value::as_text))
        .unwrap_or_else(|| "<".into());
    Some((code, order == ">"))
}

fn fortran_to_c(data: &[f64], shape: &[usize]) -> Vec<f64> {
    let n = data.len();
    let mut out = vec![0.0; n];
    let mut idx = vec![0usize; shape.len()];
    for (c_pos, slot) in out.iter_mut().enumerate() {
        // c_pos -> multi-index (row-major), then Fortran offset.
        let mut rem = c_pos;
        for d in (0..shape.len()).rev() {
            idx[d] = rem % shape[d];
            rem /= shape[d];
        }
        let mut f = 0;
        let mut stride = 1;
        for d in 0..shape.len() {
            f += idx[d] * stride;
            stride *= shape[d];
        }
        *slot = data[f];
    }
    out
}

fn sparse(o: &Object, csc: bool, key: &str, depth: usize) -> Result<Array, ManoError> {
    let state = o
        .state
        .as_ref()
        .ok_or_else(|| not_mano(format!("'{key}': sparse matrix without state")))?;
    let field = |f: &str| {
        state
            .dict_get(f)
            .ok_or_else(|| not_mano(format!("'{key}': sparse matrix has no '{f}'")))
    };
    let shape = dims(&field("_shape")?)
        .ok_or_else(|| not_mano(format!("'{key}': sparse _shape is not a pair of integers ≥ 0")))?;
    if shape.len() != 2 {
        return Err(not_mano(format!("'{key}': sparse matrix of rank {}", shape.len())));
    }
    element_count(&shape, key)?;
    let data = array_within(&field("data")?, key, depth)?.data;
    let indices = array_within(&field("indices")?, key, depth)?.data;
    let indptr = array_within(&field("indptr")?, key, depth)?.data;
    let (outer, inner) = if csc {
        (shape[1], shape[0])
    } else {
        (shape[0], shape[1])
    };
    if indptr.len() != outer + 1 || indices.len() != data.len() {
        return Err(not_mano(format!("'{key}': inconsistent sparse arrays")));
    }
    let mut dense = vec![0.0; shape[0] * shape[1]];
    for j in 0..outer {
        let (a, b) = (indptr[j] as usize, indptr[j + 1] as usize);
        if a > b || b > data.len() {
            return Err(not_mano(format!("'{key}': sparse indptr out of range")));
        }
        for k in a..b {
            let i = indices[k] as usize;
            if i >= inner {
                return Err(not_mano(format!("'{key}': sparse index {i} out of range")));
            }
            let (r, c) = if csc { (i, j) } else { (j, i) };
            dense[r * shape[1] + c] += data[k];
        }
    }
    Ok(Array { shape, data: dense })
}

/// Every array in a MANO pickle's top-level dict, by key (non-array entries are skipped).
pub fn arrays(top: &Value) -> Vec<(String, Result<Array, ManoError>)> {
    top.dict_keys()
        .into_iter()
        .filter_map(|k| {
            let v = top.dict_get(&k)?;
            matches!(v, Value::Object(_)).then(|| {
                let a = to_array(&v, &k);
                (k, a)
            })
        })
        .collect()
}

/// Reads a MANO pickle from bytes. `side` must be known (file name or the user); `source` is
/// recorded in the model.
pub fn from_pickle_bytes(bytes: &[u8], side: Side, source: &str) -> Result<ManoModel, ManoError> {
    let top = pickle::parse(bytes)?;
    if !matches!(top, Value::Dict(_)) {
        return Err(not_mano(format!(
            "the pickle holds a {}, not a dict of model arrays",
            top.kind()
        )));
    }
    let keys = top.dict_keys();
    let get = |k: &str| -> Result<Array, ManoError> {
        let v = top
            .dict_get(k)
            .ok_or_else(|| not_mano(format!("key '{k}' is missing (keys present: {})", keys.join(", "))))?;
        to_array(&v, k)
    };
    let v_template = get("v_template")?;
    let nv = v_template.shape.first().copied().unwrap_or(0);
    let kintree = get("kintree_table")?;
    if !keys.iter().any(|k| k == "hands_components") {
        let joints = kintree.shape.get(1).copied().unwrap_or(0);
        return Err(not_mano(format!(
            "no 'hands_components' key; with {nv} vertices and {joints} joints this looks like {} — pass MANO_RIGHT.pkl or MANO_LEFT.pkl",
            if nv == 6890 { "an SMPL body model" } else { "another body model" }
        )));
    }
    let expect_shape = |name: &str, a: &Array, shape: &[usize]| -> Result<(), ManoError> {
        if a.shape != shape {
            return Err(not_mano(format!(
                "'{name}' has shape {:?}, expected {shape:?}",
                a.shape
            )));
        }
        Ok(())
    };
    expect_shape("v_template", &v_template, &[nv, 3])?;
    expect_shape("kintree_table", &kintree, &[2, NUM_JOINTS])?;
    let f = get("f")?;
    let nf = f.shape.first().copied().unwrap_or(0);
    expect_shape("f", &f, &[nf, 3])?;
    let mut shapedirs = get("shapedirs")?;
    let nb = shapedirs.shape.get(2).copied().unwrap_or(0);
    expect_shape("shapedirs", &shapedirs, &[nv, 3, nb])?;
    let posedirs = get("posedirs")?;
    expect_shape("posedirs", &posedirs, &[nv, 3, 135])?;
    let j_regressor = get("J_regressor")?;
    expect_shape("J_regressor", &j_regressor, &[NUM_JOINTS, nv])?;
    let weights = get("weights")?;
    expect_shape("weights", &weights, &[nv, NUM_JOINTS])?;
    let hands_components = get("hands_components")?;
    expect_shape("hands_components", &hands_components, &[HAND_POSE_DIM, HAND_POSE_DIM])?;
    let hands_mean = get("hands_mean")?;
    expect_shape("hands_mean", &hands_mean, &[HAND_POSE_DIM])?;

    let mut parents = [0i64; NUM_JOINTS];
    for (j, p) in parents.iter_mut().enumerate() {
        let v = kintree.data[j] as i64;
        *p = if j == 0 { -1 } else { v };
    }
    if parents != MANO_PARENTS {
        return Err(not_mano(format!("kinematic tree {parents:?} is not MANO's")));
    }
    if side == Side::Left {
        // docs/method.md "Hand model": MANO_LEFT's x shape directions have the wrong sign.
        for v in 0..nv {
            for b in 0..nb {
                shapedirs.data[(v * 3) * nb + b] *= -1.0;
            }
        }
    }
    let official = nv == MANO_VERTICES && nf == MANO_FACES;
    let (regions, fingers, fingertips) = if official {
        let r = OfficialRegions::load();
        (
            r.contact_prior_regions.clone(),
            r.finger_vertices_for_finger_count_metric.clone(),
            r.fingertips(),
        )
    } else {
        Default::default()
    };
    let model = ManoModel {
        name: format!("mano_{}", side.as_str()),
        side,
        source: source.to_string(),
        licence: "MANO model: licensed by the Max Planck Society for non-commercial research; do not redistribute"
            .into(),
        v_template: v_template.data,
        faces: f
            .data
            .chunks_exact(3)
            .map(|t| [t[0] as u32, t[1] as u32, t[2] as u32])
            .collect(),
        num_betas: nb,
        shapedirs: shapedirs.data,
        posedirs: posedirs.data,
        j_regressor: j_regressor.data,
        weights: weights.data,
        parents,
        hands_components: hands_components.data,
        hands_mean: hands_mean.data,
        fingertips,
        regions,
        fingers,
    };
    model.validate()?;
    Ok(model)
}

/// Guesses the side from a file name (`MANO_LEFT.pkl`, `mano_right.pkl`).
pub fn side_from_file_name(path: &Path) -> Option<Side> {
    let name = path.file_name()?.to_string_lossy().to_ascii_lowercase();
    match (name.contains("left"), name.contains("right")) {
        (true, false) => Some(Side::Left),
        (false, true) => Some(Side::Right),
        _ => None,
    }
}

/// Reads a MANO pickle file. `side` overrides the guess from the file name.
pub fn import_pickle(path: &Path, side: Option<Side>) -> Result<ManoModel, ManoError> {
    let side = side.or_else(|| side_from_file_name(path)).ok_or_else(|| {
        ManoError::Params(format!(
            "cannot tell from the name '{}' whether it is a right or a left hand: pass --side right|left",
            path.display()
        ))
    })?;
    let bytes = std::fs::read(path).map_err(|e| ManoError::Io(format!("cannot read '{}': {e}", path.display())))?;
    let source = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    from_pickle_bytes(&bytes, side, &source).map_err(|e| e.in_file(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chumpy object whose state's `x` is itself: refused with a message, not a stack overflow.
    #[test]
    fn an_object_that_contains_itself_is_refused() {
        let p = b"\x80\x02cchumpy.ch\nCh\nq\x01)\x81q\x02}q\x03X\x01\x00\x00\x00xh\x02sb.";
        let v = pickle::parse(p).unwrap();
        let err = to_array(&v, "v_template").unwrap_err().to_string();
        assert!(err.contains("v_template") && err.contains("contains itself"), "{err}");
    }

    /// A sparse matrix claiming (2^31 − 1)² entries: refused before the dense copy is allocated.
    #[test]
    fn sizes_from_the_file_are_checked_before_allocating() {
        let p = b"\x80\x02cscipy.sparse.csc\ncsc_matrix\n)\x81}X\x06\x00\x00\x00_shapeJ\xff\xff\xff\x7fJ\xff\xff\xff\x7f\x86sb.";
        let v = pickle::parse(p).unwrap();
        let err = to_array(&v, "J_regressor").unwrap_err().to_string();
        assert!(
            err.contains("J_regressor") && err.contains("larger than any MANO array"),
            "{err}"
        );
        // A negative dimension is not a size.
        let p = b"\x80\x02cscipy.sparse.csc\ncsc_matrix\n)\x81}X\x06\x00\x00\x00_shapeJ\xff\xff\xff\xffK\x03\x86sb.";
        let err = to_array(&pickle::parse(p).unwrap(), "J_regressor")
            .unwrap_err()
            .to_string();
        assert!(err.contains("integers ≥ 0"), "{err}");
    }
}
