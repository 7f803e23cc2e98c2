//! Import of float TF-Grasp weights without Python.
//!
//! Two on-disk formats are read, both sniffed by content (never by file name):
//!
//! - **PyTorch state dicts** as `torch.save(net.state_dict(), path)` writes them
//!   (the zip format of torch >= 1.6): see [`pytorch`] for the pickle subset that
//!   is understood, and why it suffices.
//! - **safetensors** files: see [`safetensors`](self::safetensors).
//!
//! Both give a [`Checkpoint`]: a map from the reference's key names
//! (`layers.0.blocks.1.attn.qkv.weight`, ...) to [`Tensor`]s, materialised
//! contiguous and row-major. [`infer_config`] derives the [`ModelConfig`] from
//! the tensor shapes (and the PatchExpand layout from the [`SHUFFLE_KEY`]
//! marker) and [`validate`] checks the checkpoint against the full list of
//! tensors the authors' `SwinTransformerSys` has ([`expected_tensors`]).
//!
//! # `module.` prefix
//!
//! A network wrapped in `torch.nn.DataParallel` (or `DistributedDataParallel`)
//! saves every key as `module.<key>`. When *every* key of a checkpoint starts with
//! `module.`, [`from_bytes`] (and so [`load`]) strips that prefix once, so such a
//! file imports like a plain state dict. A checkpoint where only some keys carry
//! the prefix is left alone (and then fails validation with the names listed).
//!
//! # Safety of untrusted input
//!
//! Nothing from a file is ever executed: the pickle reader is a small
//! interpreter over a whitelist of opcodes and globals, all sizes read from a
//! file are checked against the bytes actually present before anything is
//! allocated, and no input makes the reader panic (see the `pt_reader` and
//! `safetensors_reader` fuzz targets).

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use tfgrasp_core::config::{ConfigError, ModelConfig};

mod keys;
mod pickle;
pub mod pytorch;
pub mod random;
pub mod safetensors;

pub use keys::{derive_attn_mask, derive_relative_position_index, expected_buffers};
pub use keys::{expected_tensors, infer_config, validate, SHUFFLE_KEY, TABLE_KEY};

/// Element type of a [`Tensor`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    /// 32-bit float (also what f16 / bf16 inputs are widened to).
    F32,
    /// 64-bit signed integer (index buffers).
    I64,
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::I64 => "i64",
        })
    }
}

/// Elements of a [`Tensor`], contiguous in row-major order.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    /// Float weights.
    F32(Vec<f32>),
    /// Integer buffers (`relative_position_index`).
    I64(Vec<i64>),
}

impl TensorData {
    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            Self::F32(v) => v.len(),
            Self::I64(v) => v.len(),
        }
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The element type.
    pub fn dtype(&self) -> DType {
        match self {
            Self::F32(_) => DType::F32,
            Self::I64(_) => DType::I64,
        }
    }
}

/// One named tensor of a checkpoint.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Dimensions, outermost first (PyTorch order).
    pub shape: Vec<usize>,
    /// Elements, contiguous row-major; `data.len()` is the product of `shape`.
    pub data: TensorData,
}

impl Tensor {
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.data.len()
    }

    /// The element type.
    pub fn dtype(&self) -> DType {
        self.data.dtype()
    }

    /// The elements if this is an f32 tensor.
    pub fn as_f32(&self) -> Option<&[f32]> {
        match &self.data {
            TensorData::F32(v) => Some(v),
            TensorData::I64(_) => None,
        }
    }

    /// The elements if this is an i64 tensor.
    pub fn as_i64(&self) -> Option<&[i64]> {
        match &self.data {
            TensorData::I64(v) => Some(v),
            TensorData::F32(_) => None,
        }
    }
}

/// All tensors of one checkpoint, by key name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Checkpoint {
    /// Tensors by the reference's key name.
    pub tensors: BTreeMap<String, Tensor>,
}

impl Checkpoint {
    /// The tensor called `name`.
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.tensors.get(name)
    }

    /// The f32 elements of the tensor called `name`.
    pub fn f32(&self, name: &str) -> Option<&[f32]> {
        self.get(name).and_then(Tensor::as_f32)
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// Whether there are no tensors.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// Strips a `module.` prefix (`DataParallel`) when every key carries it.
    /// Returns whether it did.
    pub fn strip_module_prefix(&mut self) -> bool {
        const PREFIX: &str = "module.";
        if self.tensors.is_empty() || !self.tensors.keys().all(|k| k.starts_with(PREFIX)) {
            return false;
        }
        let old = std::mem::take(&mut self.tensors);
        self.tensors = old
            .into_iter()
            .map(|(k, v)| (k[PREFIX.len()..].to_string(), v))
            .collect();
        true
    }
}

/// Why a checkpoint could not be imported.
///
/// Every message says what was found and, where there is one, what to do.
#[derive(Debug)]
#[non_exhaustive]
pub enum ImportError {
    /// The file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The bytes are neither a PyTorch zip checkpoint nor safetensors.
    UnknownFormat {
        /// What the first bytes look like.
        found: String,
    },
    /// A pre-1.6 PyTorch file (`_use_new_zipfile_serialization=False`).
    LegacyTorchFormat,
    /// A TorchScript archive (`torch.jit.save`), which holds code, not a state dict.
    TorchScript,
    /// The zip layer is broken.
    Zip(String),
    /// A record the PyTorch format needs is absent from the archive.
    MissingRecord(String),
    /// The pickle stream is malformed or uses something outside the supported subset.
    Pickle {
        /// Byte offset in `data.pkl`.
        offset: usize,
        /// What went wrong.
        msg: String,
    },
    /// The pickle references a class of a network: a whole pickled model.
    FullModel {
        /// `module.name` of the first such class.
        global: String,
    },
    /// The pickle references a global outside the whitelist.
    DisallowedGlobal {
        /// `module.name`.
        global: String,
    },
    /// The pickle holds something other than a flat `{name: tensor}` dict.
    NotAStateDict(String),
    /// A tensor record is inconsistent (storage too short, bad strides, ...).
    BadTensor {
        /// Key of the tensor (or storage).
        name: String,
        /// What is wrong.
        msg: String,
    },
    /// A tensor has an element type the importer does not convert.
    UnsupportedDtype {
        /// Key of the tensor.
        name: String,
        /// The type found.
        dtype: String,
    },
    /// The safetensors layer is broken.
    Safetensors(String),
    /// The keys are those of some other network.
    NotTfGrasp {
        /// A few of the keys found.
        examples: Vec<String>,
    },
    /// The configuration could not be derived from the shapes.
    Infer(String),
    /// The derived configuration is not one the engine runs.
    Config {
        /// The configuration derived from the shapes.
        config: ModelConfig,
        /// Why it is rejected.
        error: ConfigError,
    },
    /// Learned parameters are missing.
    Missing {
        /// The first few missing names.
        names: Vec<String>,
        /// How many are missing in all.
        count: usize,
    },
    /// Tensors the network does not have.
    Unexpected {
        /// The first few extra names.
        names: Vec<String>,
        /// How many there are in all.
        count: usize,
    },
    /// A tensor has the wrong shape or element type.
    Shape {
        /// Key of the tensor.
        name: String,
        /// Expected dims and type.
        expected: String,
        /// Found dims and type.
        found: String,
    },
    /// A stored buffer (`relative_position_index`, `attn_mask`) contradicts the
    /// architecture the engine implements.
    BufferMismatch {
        /// Key of the buffer.
        name: String,
        /// First differing element.
        msg: String,
    },
}

fn list(names: &[String], count: usize) -> String {
    let mut s = names
        .iter()
        .map(|n| format!("`{n}`"))
        .collect::<Vec<_>>()
        .join(", ");
    if count > names.len() {
        s.push_str(&format!(" and {} more", count - names.len()));
    }
    s
}

impl fmt::Display for ImportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const RESAVE: &str = "re-save it with `torch.save(net.state_dict(), path)`";
        match self {
            Self::Io { path, source } => write!(f, "cannot read {}: {source}", path.display()),
            Self::UnknownFormat { found } => write!(
                f,
                "not a checkpoint: expected a PyTorch zip archive (`PK\\x03\\x04`) or a safetensors \
                 file (8-byte header length then `{{`), found {found}"
            ),
            Self::LegacyTorchFormat => write!(
                f,
                "legacy (pre-1.6, non-zip) torch.save format: load it in PyTorch and {RESAVE} \
                 (default zip format) or save safetensors"
            ),
            Self::TorchScript => write!(
                f,
                "this is a TorchScript archive (torch.jit.save), not a state dict: load it in \
                 PyTorch and {RESAVE}"
            ),
            Self::Zip(msg) => write!(f, "broken zip archive (truncated or corrupt .pt file?): {msg}"),
            Self::MissingRecord(msg) => write!(f, "not a PyTorch checkpoint: {msg}"),
            Self::Pickle { offset, msg } => {
                write!(f, "data.pkl at byte {offset}: {msg}")
            }
            Self::FullModel { global } => write!(
                f,
                "the pickle references class `{global}`: this is a whole pickled model \
                 (`torch.save(net)`), which could only be loaded by running Python code; \
                 {RESAVE}"
            ),
            Self::DisallowedGlobal { global } => write!(
                f,
                "the pickle references `{global}`, which a plain state dict of float tensors \
                 never needs (allowed: collections.OrderedDict, torch._utils._rebuild_tensor_v2, \
                 torch._utils._rebuild_parameter, torch.*Storage); {RESAVE}"
            ),
            Self::NotAStateDict(msg) => write!(f, "not a state dict: {msg}"),
            Self::BadTensor { name, msg } => write!(f, "tensor `{name}`: {msg}"),
            Self::UnsupportedDtype { name, dtype } => write!(
                f,
                "tensor `{name}` has element type {dtype}; the importer reads f32 (and f16/bf16, \
                 widened) weights and i64 buffers: convert with `net.float()` before saving"
            ),
            Self::Safetensors(msg) => write!(f, "broken safetensors file: {msg}"),
            Self::NotTfGrasp { examples } => write!(
                f,
                "not a TF-Grasp SwinTransformerSys state dict (no `patch_embed.proj.weight` / \
                 `layers.*` keys); keys found include {}",
                list(examples, examples.len())
            ),
            Self::Infer(msg) => write!(f, "cannot derive the model configuration: {msg}"),
            Self::Config { config, error } => write!(
                f,
                "the checkpoint is a SwinTransformerSys with in_chans {}, embed_dim {}, depths {:?}, \
                 heads {:?}, window {}, patch {}, img {}, mlp ratio {}, which the engine does not \
                 run: {error}",
                config.in_chans,
                config.embed_dim,
                config.depths,
                config.num_heads,
                config.window_size,
                config.patch_size,
                config.img_size,
                config.mlp_ratio
            ),
            Self::Missing { names, count } => write!(
                f,
                "{count} learned tensor(s) missing: {} (a partial or differently named state dict?)",
                list(names, *count)
            ),
            Self::Unexpected { names, count } => write!(
                f,
                "{count} tensor(s) that TF-Grasp's SwinTransformerSys does not have: {} \
                 (another network, or a modified architecture?)",
                list(names, *count)
            ),
            Self::Shape {
                name,
                expected,
                found,
            } => write!(f, "tensor `{name}`: expected {expected}, found {found}"),
            Self::BufferMismatch { name, msg } => write!(
                f,
                "buffer `{name}` contradicts the standard Swin derivation the engine uses ({msg}); \
                 the checkpoint comes from a modified architecture"
            ),
        }
    }
}

impl std::error::Error for ImportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// Which container a byte string is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// PyTorch zip archive.
    PyTorch,
    /// safetensors.
    Safetensors,
}

/// Recognises the container by content.
pub fn sniff(bytes: &[u8]) -> Result<Format, ImportError> {
    if bytes.starts_with(b"PK\x03\x04") || bytes.starts_with(b"PK\x05\x06") {
        return Ok(Format::PyTorch);
    }
    if bytes.len() >= 9 && bytes[8] == b'{' {
        return Ok(Format::Safetensors);
    }
    // The legacy format starts with a pickled magic number (protocol 2, LONG1).
    if bytes.starts_with(b"\x80\x02\x8a\x0a\x6c\xfc\x9c\x46\xf9\x20\x6a\xa8\x50\x19") {
        return Err(ImportError::LegacyTorchFormat);
    }
    let head = &bytes[..bytes.len().min(16)];
    let found = if bytes.is_empty() {
        "an empty file".to_string()
    } else {
        format!(
            "{} bytes starting {}",
            bytes.len(),
            head.iter().map(|b| format!("{b:02x}")).collect::<String>()
        )
    };
    Err(ImportError::UnknownFormat { found })
}

/// Reads a checkpoint from memory, whichever the format, and strips a
/// `module.` prefix (see the module documentation).
pub fn from_bytes(bytes: &[u8]) -> Result<Checkpoint, ImportError> {
    let mut ck = match sniff(bytes)? {
        Format::PyTorch => pytorch::read(bytes)?,
        Format::Safetensors => safetensors::read(bytes)?,
    };
    ck.strip_module_prefix();
    Ok(ck)
}

/// Reads a checkpoint file, whichever the format (see [`from_bytes`]).
pub fn load(path: &Path) -> Result<Checkpoint, ImportError> {
    let bytes = std::fs::read(path).map_err(|source| ImportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    from_bytes(&bytes)
}

/// Reads, infers the configuration and validates, in one step.
pub fn load_validated(path: &Path) -> Result<(Checkpoint, ModelConfig), ImportError> {
    let ck = load(path)?;
    let cfg = infer_config(&ck)?;
    validate(&ck, &cfg)?;
    Ok((ck, cfg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sniffing() {
        assert_eq!(sniff(b"PK\x03\x04rest").unwrap(), Format::PyTorch);
        assert_eq!(sniff(b"\x02\0\0\0\0\0\0\0{}").unwrap(), Format::Safetensors);
        assert!(matches!(
            sniff(b"\x80\x02\x8a\x0a\x6c\xfc\x9c\x46\xf9\x20\x6a\xa8\x50\x19\x2e"),
            Err(ImportError::LegacyTorchFormat)
        ));
        let e = sniff(b"hello").unwrap_err();
        assert!(e.to_string().contains("68656c6c6f"), "{e}");
        assert!(sniff(b"").unwrap_err().to_string().contains("empty"));
    }

    #[test]
    fn module_prefix() {
        let t = Tensor {
            shape: vec![1],
            data: TensorData::F32(vec![1.0]),
        };
        let mut ck = Checkpoint::default();
        ck.tensors.insert("module.a".into(), t.clone());
        ck.tensors.insert("module.b.c".into(), t.clone());
        assert!(ck.strip_module_prefix());
        assert_eq!(ck.tensors.keys().collect::<Vec<_>>(), ["a", "b.c"]);
        ck.tensors.insert("module.d".into(), t);
        assert!(!ck.strip_module_prefix());
    }
}
