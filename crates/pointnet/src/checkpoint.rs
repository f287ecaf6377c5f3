//! Weights on disk: PyTorch `.pth` state dicts (the reference's released checkpoints keep theirs
//! under `state['network']`) and our safetensors, both with the reference key names.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;

/// Prefix of the optimiser tensors in a training checkpoint (not network weights).
pub const OPTIMIZER_PREFIX: &str = "adam.";

/// The largest pickle a PyTorch checkpoint may hold, bytes. A state dict's is kilobytes (the
/// reference's are 7–16 kB: the tensors are separate entries of the zip); the bound keeps
/// candle's reader, which recurses as deep as the pickle nests, within the stack it runs on.
pub const MAX_PICKLE_BYTES: u64 = 1 << 20;

/// The stack candle's pickle reader runs on: 512 bytes for every byte of the largest pickle
/// allowed (each level of nesting takes at least two). Reserved, not touched, by a normal file.
const READER_STACK: usize = 512 << 20;

/// The size of the largest `.pkl` entry of the zip at `path`, bytes.
fn largest_pickle(path: &Path) -> Result<u64, String> {
    let file = std::fs::File::open(path).map_err(|e| format!("cannot open: {e}"))?;
    let mut zip = zip::ZipArchive::new(file).map_err(|e| format!("not a PyTorch zip checkpoint ({e})"))?;
    let mut largest = 0;
    for i in 0..zip.len() {
        let entry = zip.by_index_raw(i).map_err(|e| format!("damaged zip ({e})"))?;
        let name = entry.name().map_err(|e| format!("damaged zip ({e})"))?;
        if name.ends_with(".pkl") {
            largest = largest.max(entry.size());
        }
    }
    Ok(largest)
}

/// Errors reading or applying a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file could not be read as a checkpoint.
    #[error("{file}: {reason}")]
    Read {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The file's tensors do not fit the network.
    #[error("{file}: {reason}")]
    Mismatch {
        /// The file.
        file: PathBuf,
        /// What does not fit.
        reason: String,
    },
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// The tensors of a checkpoint by name, as f32 on the CPU.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// Where it was read from.
    pub path: PathBuf,
    /// Tensors by state-dict key (PyTorch's `num_batches_tracked` counters and a training
    /// checkpoint's optimiser moments dropped).
    pub tensors: HashMap<String, Tensor>,
    /// A safetensors file's string metadata (e.g. [`crate::ObjectFrame::KEY`]); empty for
    /// PyTorch checkpoints.
    pub metadata: HashMap<String, String>,
}

/// The string metadata of safetensors `bytes` (empty when there is none or it is unreadable:
/// the tensors' reader reports a broken file).
fn safetensors_metadata(bytes: &[u8]) -> HashMap<String, String> {
    safetensors::SafeTensors::read_metadata(bytes)
        .ok()
        .and_then(|(_, m)| m.metadata().clone())
        .unwrap_or_default()
}

impl Checkpoint {
    /// Reads `path`: `.pth`, `.pt` or `.tar` as a PyTorch zip checkpoint (the state dict under
    /// `network`, as the reference saves it, or at the top level), anything else as safetensors.
    pub fn read(path: &Path) -> Result<Self, CheckpointError> {
        let read_err = |reason: String| CheckpointError::Read {
            file: path.to_path_buf(),
            reason,
        };
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        let mut metadata = HashMap::new();
        let raw: Vec<(String, Tensor)> = if matches!(ext, "pth" | "pt" | "tar") {
            let pickle = largest_pickle(path).map_err(read_err)?;
            if pickle > MAX_PICKLE_BYTES {
                return Err(read_err(format!(
                    "its pickle is {pickle} bytes, more than the {MAX_PICKLE_BYTES} a state dict needs (they are kilobytes)"
                )));
            }
            // candle's pickle reader panics on some damaged files (found by tests/tests/fuzz.rs:
            // an index past a list's end), and recurses as deep as the pickle nests (a million
            // levels overflowed the main thread's stack, which no catch_unwind catches): it runs
            // on a thread with a stack sized for the largest pickle allowed, and a panic refuses
            // the file like any other bad one.
            let guarded = |key: Option<&str>| {
                std::thread::scope(|scope| {
                    std::thread::Builder::new()
                        .name("pth-reader".into())
                        .stack_size(READER_STACK)
                        .spawn_scoped(scope, || candle_core::pickle::read_all_with_key(path, key))
                        .map_err(|e| candle_core::Error::Msg(format!("cannot start the reader: {e}")))?
                        .join()
                        .unwrap_or_else(|_| Err(candle_core::Error::Msg("the pickle reader failed on it".into())))
                })
            };
            match guarded(Some("network")) {
                Ok(t) if !t.is_empty() => t,
                _ => guarded(None).map_err(|e| {
                    read_err(format!(
                        "not a PyTorch zip checkpoint ({e}); the legacy pre-1.6 format is not read"
                    ))
                })?,
            }
        } else {
            let bytes = std::fs::read(path).map_err(|e| read_err(format!("cannot read: {e}")))?;
            metadata = safetensors_metadata(&bytes);
            candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
                .map_err(|e| read_err(format!("not a safetensors file ({e})")))?
                .into_iter()
                .collect()
        };
        Ok(Checkpoint {
            metadata,
            ..Self::from_named(path, raw)?
        })
    }

    /// A checkpoint from safetensors bytes (e.g. weights compiled into a binary); `name` is
    /// what errors call it.
    pub fn from_safetensors_bytes(bytes: &[u8], name: &str) -> Result<Self, CheckpointError> {
        let path = PathBuf::from(name);
        let raw = candle_core::safetensors::load_buffer(bytes, &Device::Cpu).map_err(|e| CheckpointError::Read {
            file: path.clone(),
            reason: format!("not a safetensors file ({e})"),
        })?;
        Ok(Checkpoint {
            metadata: safetensors_metadata(bytes),
            ..Self::from_named(&path, raw.into_iter().collect())?
        })
    }

    fn from_named(path: &Path, raw: Vec<(String, Tensor)>) -> Result<Self, CheckpointError> {
        let read_err = |reason: String| CheckpointError::Read {
            file: path.to_path_buf(),
            reason,
        };
        let mut tensors = HashMap::new();
        for (name, t) in raw {
            if name.ends_with("num_batches_tracked") || name.starts_with(OPTIMIZER_PREFIX) {
                continue;
            }
            let t = t.to_dtype(DType::F32)?.to_device(&Device::Cpu)?;
            tensors.insert(name, t);
        }
        if tensors.is_empty() {
            return Err(read_err(
                "holds no tensors under 'network' or at the top level (is the state dict nested under another key?)"
                    .into(),
            ));
        }
        // candle's pickle reader returns zeros for tensors it cannot place (a state dict under
        // an unexpected key): a checkpoint whose every tensor is zero is refused.
        let mut all_zero = true;
        for t in tensors.values() {
            if t.abs()?.sum_all()?.to_scalar::<f32>()? != 0.0 {
                all_zero = false;
                break;
            }
        }
        if all_zero {
            return Err(read_err(
                "every tensor reads as zero: the state dict is probably nested under a key other than 'network'".into(),
            ));
        }
        Ok(Checkpoint {
            path: path.to_path_buf(),
            tensors,
            metadata: HashMap::new(),
        })
    }

    /// Whether a key is present.
    pub fn has(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    /// Copies the tensors into the variables of `varmap` (built with the same key names),
    /// refusing missing, unexpected or differently shaped tensors.
    pub fn load_into(&self, varmap: &VarMap) -> Result<(), CheckpointError> {
        let mismatch = |reason: String| CheckpointError::Mismatch {
            file: self.path.clone(),
            reason,
        };
        let data = varmap.data().lock().expect("VarMap lock");
        let mut missing: Vec<&String> = data.keys().filter(|k| !self.tensors.contains_key(*k)).collect();
        missing.sort();
        if !missing.is_empty() {
            return Err(mismatch(format!(
                "missing {} tensors, e.g. {:?}",
                missing.len(),
                &missing[..missing.len().min(5)]
            )));
        }
        let mut extra: Vec<&String> = self.tensors.keys().filter(|k| !data.contains_key(*k)).collect();
        extra.sort();
        if !extra.is_empty() {
            return Err(mismatch(format!(
                "{} tensors this network does not have, e.g. {:?}",
                extra.len(),
                &extra[..extra.len().min(5)]
            )));
        }
        for (name, var) in data.iter() {
            let t = &self.tensors[name];
            if t.dims() != var.dims() {
                return Err(mismatch(format!(
                    "{name} is {:?}, the network wants {:?}",
                    t.dims(),
                    var.dims()
                )));
            }
            var.set(&t.to_dtype(var.dtype())?.to_device(var.device())?)?;
        }
        Ok(())
    }
}

/// Writes the variables of `varmap` (the network's weights) as f32 safetensors to `path`
/// atomically, with the string `metadata` in the header.
pub fn save_safetensors(
    varmap: &VarMap,
    path: &Path,
    metadata: &HashMap<String, String>,
) -> Result<(), CheckpointError> {
    let tensors: Vec<(String, Tensor)> = {
        let data = varmap.data().lock().expect("VarMap lock");
        data.iter()
            .map(|(k, v)| Ok((k.clone(), v.as_tensor().to_dtype(DType::F32)?)))
            .collect::<candle_core::Result<_>>()?
    };
    save_tensors(tensors, path, metadata)
}

/// Writes named `tensors` (each in its own dtype) as safetensors to `path` atomically, with
/// the string `metadata` in the header.
pub fn save_tensors(
    tensors: Vec<(String, Tensor)>,
    path: &Path,
    metadata: &HashMap<String, String>,
) -> Result<(), CheckpointError> {
    let cpu = tensors
        .into_iter()
        .map(|(k, t)| Ok((k, t.to_device(&Device::Cpu)?.contiguous()?)))
        .collect::<candle_core::Result<Vec<_>>>()?;
    let bytes =
        safetensors::serialize(cpu.iter().map(|(k, t)| (k.as_str(), t)), Some(metadata.clone())).map_err(|e| {
            CheckpointError::Read {
                file: path.to_path_buf(),
                reason: e.to_string(),
            }
        })?;
    write_atomic(path, &bytes)
}

/// Writes `bytes` to `path` through a temporary file and a rename, so that an interrupted run
/// never leaves half a file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    grasptta_geometry::io::write_atomic(path, bytes).map_err(|e| CheckpointError::Read {
        file: path.to_path_buf(),
        reason: format!("cannot write: {e}"),
    })
}

/// Builds a network with fresh variables on `device` (f32) through `make`, then copies the
/// checkpoint's tensors into them: the network and the `VarMap` that owns its weights.
pub fn build<T>(
    checkpoint: &Checkpoint,
    device: &Device,
    make: impl FnOnce(candle_nn::VarBuilder) -> candle_core::Result<T>,
) -> Result<(T, VarMap), CheckpointError> {
    let varmap = VarMap::new();
    let net = make(candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, device))?;
    checkpoint.load_into(&varmap)?;
    Ok((net, varmap))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write as _;

    /// A zip holding `archive/data.pkl` = `pickle`, stored as PyTorch stores it.
    fn pth(name: &str, pickle: &[u8]) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("grasptta-checkpoint-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        let mut zip = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
        let stored = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
        zip.start_file("archive/data.pkl", stored).unwrap();
        zip.write_all(pickle).unwrap();
        zip.finish().unwrap();
        path
    }

    /// `n` tuples nested in one another: MARK × n, TUPLE × n.
    fn nested(n: usize) -> Vec<u8> {
        let mut p = b"\x80\x02".to_vec();
        p.extend(std::iter::repeat_n(b'(', n));
        p.extend(std::iter::repeat_n(b't', n));
        p.push(b'.');
        p
    }

    /// Nesting as deep as the bound allows is read and refused as holding no tensors (it aborted the
    /// process with a stack overflow on the caller's stack); a larger pickle is refused by
    /// its size before candle reads it.
    #[test]
    fn a_deeply_nested_pickle_is_an_error_not_an_abort() {
        let deepest = (MAX_PICKLE_BYTES as usize - 3) / 2;
        let err = Checkpoint::read(&pth("deep.pth", &nested(deepest)))
            .unwrap_err()
            .to_string();
        assert!(err.contains("holds no tensors"), "{err}");
        let err = Checkpoint::read(&pth("deeper.pth", &nested(deepest + 1)))
            .unwrap_err()
            .to_string();
        assert!(err.contains("more than the 1048576"), "{err}");
    }
}
