//! The `.tfg` weight blob: a versioned, checksummed container read in place.
//!
//! Layout (all integers little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | `0..4` | magic `b"TFG\0"` |
//! | `4..6` | format version ([`FORMAT_VERSION`]; versions 1 and 2 are read too) |
//! | `6..8` | reserved, zero |
//! | `8..12` | `n`, length of the postcard-encoded header |
//! | `12..12+n` | [`Header`], then `header.tensor_count` [`TensorEntry`] records, postcard |
//!
//! The header's postcard encoding is the [`ModelConfig`] fields in declaration
//! order (without `expand_layout` and `depth_norm`), then from version 2 the
//! PatchExpand layout as one byte ([`ExpandLayout::byte`]), from version 3 the
//! depth normalisation as one byte ([`DepthNorm::byte`]), then precision,
//! activation scales and tensor count. Version 1 has no layout byte: its blobs
//! are of the [`ExpandLayout::Reference`] layout; versions 1 and 2 have no
//! normalisation byte: their blobs normalise by [`DepthNorm::Mean`]. They load
//! unchanged.
//! | padding | zeros up to a multiple of [`DATA_ALIGN`] |
//! | data | each tensor at a [`DATA_ALIGN`]-aligned offset, in the order the network reads them |
//! | last 4 | CRC-32 (ISO-HDLC, as zlib's) of every byte before it |
//!
//! The reader ([`Blob::parse`]) checks every field and the checksum and hands
//! out tensor data as slices of the caller's bytes: nothing is copied, so a blob
//! linked into flash (`&'static [u8]`, aligned with [`Aligned`]) is used where it
//! lies. The writer ([`write_blob`]) fills a caller-provided buffer, so it needs
//! no allocator either.

use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, DepthNorm, ExpandLayout, ModelConfig};
use crate::network::TensorName;
use crate::points::POINT_COUNT;

/// First four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"TFG\0";
/// The format version this crate writes (it reads this one,
/// [`FORMAT_VERSION_2`] and [`FORMAT_VERSION_1`]).
pub const FORMAT_VERSION: u16 = 3;
/// The format before the depth normalisation was recorded: read as
/// [`DepthNorm::Mean`].
pub const FORMAT_VERSION_2: u16 = 2;
/// The format before the PatchExpand layout was recorded: read as
/// [`ExpandLayout::Reference`] and [`DepthNorm::Mean`].
pub const FORMAT_VERSION_1: u16 = 1;
/// Alignment of every tensor's data, relative to the start of the blob.
pub const DATA_ALIGN: usize = 64;
/// Alignment the blob's first byte must have in memory (tensor data is then
/// aligned for every element type; [`Aligned`] gives the full [`DATA_ALIGN`]).
pub const BASE_ALIGN: usize = 16;
/// Bytes before the postcard header.
const PREAMBLE: usize = 12;
/// Bytes of the trailing checksum.
const CRC_LEN: usize = 4;
/// Upper bound on the encoded header and tensor table, to reject absurd lengths early.
pub const MAX_HEADER_LEN: usize = 64 * 1024;

const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Numeric precision of a blob and of the engine that runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Precision {
    /// f32 weights and arithmetic: the host reference.
    F32,
    /// f16 weights, f32 activations and arithmetic.
    F16,
    /// int8 weights (symmetric, per output channel) and activations (per-tensor scales).
    Int8,
}

/// Element type of one tensor's data.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum DType {
    /// IEEE binary32.
    F32,
    /// IEEE binary16.
    F16,
    /// Signed 8-bit integer.
    I8,
    /// Signed 8-bit integers of an int8 weight matrix in pairs along each
    /// row, each pair `(w0, w1)` stored as the little-endian i16
    /// `256 * w1 + w0` (see [`encode_pairs`]): the layout the Cortex-M DSP
    /// kernel multiplies without unpacking the odd values. Rows have an even
    /// length of at most [`PAIRS_MAX_COLS`].
    I8Pairs,
}

impl DType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            Self::F32 => 4,
            Self::F16 => 2,
            Self::I8 | Self::I8Pairs => 1,
        }
    }
}

/// Longest row of a [`DType::I8Pairs`] matrix: the DSP kernel's sums of a
/// paired row are 256 times its dot product, so a dot product of values in
/// `[-127, 127]` must stay under `2^23` in magnitude (`520 * 127 * 127 <
/// 2^23`).
pub const PAIRS_MAX_COLS: usize = 520;

/// Why [`encode_pairs`] could not encode a matrix.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum PairsError {
    /// Rows are odd or longer than [`PAIRS_MAX_COLS`].
    RowLength(usize),
    /// A value is -128 (pairs hold `[-127, 127]`, as the quantiser writes).
    OutOfRange,
    /// The output's length differs from the input's.
    Length,
}

impl core::fmt::Display for PairsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::RowLength(n) => write!(
                f,
                "rows of {n} values cannot be paired (even, at most {PAIRS_MAX_COLS})"
            ),
            Self::OutOfRange => f.write_str("a weight is -128; pairs hold -127..=127"),
            Self::Length => f.write_str("output length differs from the input's"),
        }
    }
}

/// Writes an int8 matrix with rows of `cols` values as [`DType::I8Pairs`]
/// bytes: each pair `(w0, w1)` as the little-endian i16 `256 * w1 + w0`.
pub fn encode_pairs(values: &[i8], cols: usize, out: &mut [u8]) -> Result<(), PairsError> {
    if !cols.is_multiple_of(2) || cols > PAIRS_MAX_COLS {
        return Err(PairsError::RowLength(cols));
    }
    if out.len() != values.len() || !values.len().is_multiple_of(2) {
        return Err(PairsError::Length);
    }
    for (pair, out) in values.chunks_exact(2).zip(out.chunks_exact_mut(2)) {
        if pair.contains(&i8::MIN) {
            return Err(PairsError::OutOfRange);
        }
        let lane = 256 * i16::from(pair[1]) + i16::from(pair[0]);
        out.copy_from_slice(&lane.to_le_bytes());
    }
    Ok(())
}

/// The fixed part of the header (encoded as [`FORMAT_VERSION`] encodes it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(into = "wire::HeaderV3", try_from = "wire::HeaderV3")]
pub struct Header {
    /// The network's architecture.
    pub config: ModelConfig,
    /// Precision of the weights and of the engine.
    pub precision: Precision,
    /// Per-tensor activation scales, indexed by [`crate::points::Point::index`];
    /// empty unless `precision` is [`Precision::Int8`].
    pub activation_scales: heapless::Vec<f32, POINT_COUNT>,
    /// Number of [`TensorEntry`] records that follow.
    pub tensor_count: u32,
}

/// One record of the tensor table.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TensorEntry {
    /// Element type.
    pub dtype: DType,
    /// Rows and columns (a vector is `[n, 1]`).
    pub shape: [u32; 2],
    /// Byte offset of the data from the start of the data section.
    pub offset: u32,
    /// Byte length of the data.
    pub len: u32,
}

/// Why a blob was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BlobError {
    /// Fewer bytes than the preamble, header or checksum need.
    Truncated,
    /// The first four bytes are not [`MAGIC`].
    BadMagic,
    /// A format version this build does not read.
    UnsupportedVersion(u16),
    /// The trailing CRC-32 does not match the contents.
    ChecksumMismatch,
    /// The header or tensor table does not decode.
    MalformedHeader,
    /// The configuration is not one the engine runs.
    Config(ConfigError),
    /// The number of activation scales does not suit the precision.
    ActivationScales {
        /// Scales the precision needs.
        expected: u16,
        /// Scales the blob has.
        found: u16,
    },
    /// An activation scale is not finite and positive.
    BadScale(u16),
    /// The table ends before this tensor, which the configuration needs.
    MissingTensor(TensorName),
    /// A tensor has an element type other than the precision requires.
    TensorDType {
        /// The tensor.
        name: TensorName,
        /// The type the network needs there.
        expected: DType,
        /// The type the blob has.
        found: DType,
    },
    /// A tensor has a shape that contradicts the configuration.
    TensorShape {
        /// The tensor.
        name: TensorName,
        /// The shape the network needs there.
        expected: [u32; 2],
        /// The shape the blob has.
        found: [u32; 2],
    },
    /// A tensor lies outside the data section, overlaps its predecessor,
    /// is misaligned, or its length does not match its shape.
    TensorBounds(TensorName),
    /// The blob's address is not aligned for its element types.
    MisalignedBlob,
    /// A weight is NaN or infinite, or a per-channel scale is not positive.
    NonFiniteWeight(TensorName),
    /// The blob has tensors after the last one the network reads.
    TrailingTensors(u32),
    /// The blob was written on, or is read on, a big-endian target.
    BigEndian,
    /// A float (f32 or fp16) model, in a build of the core without the
    /// `float` feature (an int8-only build, as the firmware's).
    PrecisionNotBuilt(Precision),
    /// The header records a PatchExpand layout byte this build does not know
    /// (see [`ExpandLayout`]).
    UnknownExpandLayout(u8),
    /// The header names a depth normalisation this build does not know
    /// (see [`DepthNorm`]).
    UnknownDepthNorm(u8),
    /// A [`DType::I8Pairs`] matrix whose rows are odd or longer than
    /// [`PAIRS_MAX_COLS`].
    PairedRows {
        /// The tensor.
        name: TensorName,
        /// Its row length.
        cols: u32,
    },
}

impl core::fmt::Display for BlobError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::Truncated => f.write_str("blob is truncated"),
            Self::BadMagic => f.write_str("not a tfgrasp weight blob (bad magic)"),
            Self::UnsupportedVersion(v) => write!(
                f,
                "blob format version {v} is not supported (this build reads versions \
                 {FORMAT_VERSION_1} to {FORMAT_VERSION})"
            ),
            Self::ChecksumMismatch => f.write_str("blob checksum mismatch: the file is corrupt"),
            Self::MalformedHeader => f.write_str("blob header does not decode"),
            Self::Config(e) => write!(f, "blob configuration rejected: {e}"),
            Self::ActivationScales { expected, found } => write!(
                f,
                "blob has {found} activation scales, its precision needs {expected}"
            ),
            Self::BadScale(i) => write!(f, "activation scale {i} is not finite and positive"),
            Self::MissingTensor(name) => write!(f, "blob ends before tensor {name}"),
            Self::TensorDType { name, expected, found } => {
                write!(f, "tensor {name} is {found:?}, expected {expected:?}")
            }
            Self::TensorShape { name, expected, found } => write!(
                f,
                "tensor {name} has shape {found:?}, the configuration needs {expected:?}"
            ),
            Self::TensorBounds(name) => write!(
                f,
                "tensor {name} lies outside the data section, overlaps, is misaligned or has the wrong length"
            ),
            Self::MisalignedBlob => write!(
                f,
                "blob bytes must start at a {BASE_ALIGN}-byte aligned address (see `blob::Aligned`)"
            ),
            Self::NonFiniteWeight(name) => {
                write!(f, "tensor {name} holds NaN or infinite values or non-positive scales")
            }
            Self::TrailingTensors(n) => write!(f, "blob has {n} tensors the network does not use"),
            Self::BigEndian => f.write_str("blobs are little-endian; this target is big-endian"),
            Self::PrecisionNotBuilt(p) => write!(
                f,
                "{p:?} model: this build of the engine runs int8 models only (core feature `float` is off)"
            ),
            Self::UnknownExpandLayout(b) => write!(
                f,
                "blob records PatchExpand layout {b}, which this build does not run \
                 (0 reference, 1 pixel shuffle)"
            ),
            Self::UnknownDepthNorm(b) => write!(
                f,
                "blob records depth normalisation {b}, which this build does not run \
                 (0 mean, 1 table surface)"
            ),
            Self::PairedRows { name, cols } => write!(
                f,
                "tensor {name} stores int8 pairs in rows of {cols}, which pairs cannot hold \
                 (even, at most {PAIRS_MAX_COLS})"
            ),
        }
    }
}

/// A byte array aligned for zero-copy use as a blob, e.g.
/// `static BLOB: &Aligned<[u8]> = &Aligned(*include_bytes!("model.tfg"));`
#[repr(C, align(64))]
pub struct Aligned<T: ?Sized>(pub T);

/// A parsed blob: its header and a cursor over its tensors.
#[derive(Clone, Debug)]
pub struct Blob<'a> {
    bytes: &'a [u8],
    header: Header,
    table: &'a [u8],
    data_start: usize,
}

impl<'a> Blob<'a> {
    /// Checks magic, version, checksum, header and configuration of `bytes`.
    ///
    /// Tensor entries are checked as they are read ([`Blob::tensors`]).
    pub fn parse(bytes: &'a [u8]) -> Result<Self, BlobError> {
        if cfg!(target_endian = "big") {
            return Err(BlobError::BigEndian);
        }
        if bytes.len() < PREAMBLE + CRC_LEN {
            return Err(BlobError::Truncated);
        }
        if bytes[0..4] != MAGIC {
            return Err(BlobError::BadMagic);
        }
        let version = u16::from_le_bytes([bytes[4], bytes[5]]);
        if !(FORMAT_VERSION_1..=FORMAT_VERSION).contains(&version) {
            return Err(BlobError::UnsupportedVersion(version));
        }
        let header_len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
        if header_len > MAX_HEADER_LEN {
            return Err(BlobError::MalformedHeader);
        }
        let body_end = bytes.len() - CRC_LEN;
        let header_end = PREAMBLE + header_len;
        if header_end > body_end {
            return Err(BlobError::Truncated);
        }
        let stored_crc = u32::from_le_bytes([
            bytes[body_end],
            bytes[body_end + 1],
            bytes[body_end + 2],
            bytes[body_end + 3],
        ]);
        if CRC32.checksum(&bytes[..body_end]) != stored_crc {
            return Err(BlobError::ChecksumMismatch);
        }
        if !(bytes.as_ptr() as usize).is_multiple_of(BASE_ALIGN) {
            return Err(BlobError::MisalignedBlob);
        }
        let (header, table) = wire::decode(version, &bytes[PREAMBLE..header_end])?;
        header.config.validate().map_err(BlobError::Config)?;
        let expected_scales = match header.precision {
            Precision::Int8 => POINT_COUNT,
            Precision::F32 | Precision::F16 => 0,
        };
        if header.activation_scales.len() != expected_scales {
            return Err(BlobError::ActivationScales {
                expected: expected_scales as u16,
                found: header.activation_scales.len() as u16,
            });
        }
        if let Some(i) = header
            .activation_scales
            .iter()
            .position(|s| !(s.is_finite() && *s > 0.0))
        {
            return Err(BlobError::BadScale(i as u16));
        }
        Ok(Self {
            bytes,
            header,
            table,
            data_start: align_up(header_end),
        })
    }

    /// The decoded header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Reads the tensor table in order, checking each entry's bounds.
    pub fn tensors(&self) -> TensorReader<'a> {
        TensorReader {
            bytes: self.bytes,
            table: self.table,
            remaining: self.header.tensor_count,

            next_free: self.data_start,
            data_start: self.data_start,
            data_end: self.bytes.len() - CRC_LEN,
        }
    }
}

/// Reads [`TensorEntry`] records one at a time (no table is held in memory).
pub struct TensorReader<'a> {
    bytes: &'a [u8],
    table: &'a [u8],
    remaining: u32,

    next_free: usize,
    data_start: usize,
    data_end: usize,
}

impl<'a> TensorReader<'a> {
    /// Entries not yet read.
    pub fn remaining(&self) -> u32 {
        self.remaining
    }

    /// The next entry and its data, with bounds, alignment and length checked;
    /// `None` when the table is exhausted.
    pub fn next_tensor(&mut self) -> Option<Result<(TensorEntry, &'a [u8]), EntryError>> {
        if self.remaining == 0 {
            return None;
        }
        Some(self.read_entry())
    }

    fn read_entry(&mut self) -> Result<(TensorEntry, &'a [u8]), EntryError> {
        let (entry, rest) = postcard::take_from_bytes::<TensorEntry>(self.table)
            .map_err(|_| EntryError::Malformed)?;
        self.table = rest;
        let bounds = EntryError::OutOfBounds;
        let offset = self
            .data_start
            .checked_add(entry.offset as usize)
            .ok_or(bounds)?;
        let len = entry.len as usize;
        let elements = (entry.shape[0] as usize)
            .checked_mul(entry.shape[1] as usize)
            .ok_or(bounds)?;
        let end = offset.checked_add(len).ok_or(bounds)?;
        if offset % DATA_ALIGN != 0
            || offset < self.next_free
            || end > self.data_end
            || elements.checked_mul(entry.dtype.size()) != Some(len)
        {
            return Err(bounds);
        }
        self.next_free = end;
        self.remaining -= 1;

        Ok((entry, &self.bytes[offset..end]))
    }
}

/// Why a table entry was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EntryError {
    /// The record does not decode.
    Malformed,
    /// The data lies outside the data section, overlaps its predecessor, is
    /// misaligned, or its length does not match the shape.
    OutOfBounds,
}

/// One tensor handed to [`write_blob`].
#[derive(Clone, Copy, Debug)]
pub enum TensorData<'t> {
    /// f32 elements.
    F32(&'t [f32]),
    /// f16 elements.
    F16(&'t [half::f16]),
    /// i8 elements.
    I8(&'t [i8]),
    /// An int8 matrix's bytes as [`encode_pairs`] writes them.
    I8Pairs(&'t [u8]),
}

impl TensorData<'_> {
    fn dtype(&self) -> DType {
        match self {
            Self::F32(_) => DType::F32,
            Self::F16(_) => DType::F16,
            Self::I8(_) => DType::I8,
            Self::I8Pairs(_) => DType::I8Pairs,
        }
    }

    fn bytes(&self) -> &[u8] {
        match self {
            Self::F32(d) => bytemuck::cast_slice(d),
            Self::F16(d) => bytemuck::cast_slice(d),
            Self::I8(d) => bytemuck::cast_slice(d),
            Self::I8Pairs(d) => d,
        }
    }
}

/// Why [`write_blob`] could not write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum WriteError {
    /// The output buffer is smaller than [`encoded_len`].
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
    },
    /// A tensor's element count does not match its shape, or the header does not encode.
    Inconsistent(u16),
    /// The blob would exceed 4 GiB.
    TooLarge,
}

impl core::fmt::Display for WriteError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::BufferTooSmall { needed } => {
                write!(f, "output buffer too small: {needed} bytes needed")
            }
            Self::Inconsistent(i) => {
                write!(f, "tensor {i}: element count does not match its shape")
            }
            Self::TooLarge => f.write_str("blob would exceed 4 GiB"),
        }
    }
}

/// Bytes [`write_blob`] will write for `header` and `tensors`.
pub fn encoded_len(
    header: &Header,
    tensors: &[([u32; 2], TensorData<'_>)],
) -> Result<usize, WriteError> {
    let mut table_len = 0;
    for entry in table(tensors) {
        table_len += encode(&entry?, &mut [0u8; ENTRY_MAX])?.len();
    }
    let head_len = encode(header, &mut [0u8; HEADER_MAX])?.len();
    let data_start = align_up(PREAMBLE + head_len + table_len);
    let data_len = match table(tensors).last() {
        Some(last) => {
            let last = last?;
            last.offset as usize + last.len as usize
        }
        None => 0,
    };
    Ok(data_start + data_len + CRC_LEN)
}

/// Writes a blob into `out`, returning the number of bytes written.
///
/// `header.tensor_count` must equal `tensors.len()`.
pub fn write_blob(
    header: &Header,
    tensors: &[([u32; 2], TensorData<'_>)],
    out: &mut [u8],
) -> Result<usize, WriteError> {
    if header.tensor_count as usize != tensors.len() {
        return Err(WriteError::Inconsistent(u16::MAX));
    }
    let needed = encoded_len(header, tensors)?;
    if needed > u32::MAX as usize {
        return Err(WriteError::TooLarge);
    }
    let out = out
        .get_mut(..needed)
        .ok_or(WriteError::BufferTooSmall { needed })?;
    out.fill(0);
    let mut pos = PREAMBLE;
    pos += encode(header, &mut out[pos..])?.len();
    for entry in table(tensors) {
        pos += encode(&entry?, &mut out[pos..])?.len();
    }
    out[0..4].copy_from_slice(&MAGIC);
    out[4..6].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    out[8..12].copy_from_slice(&((pos - PREAMBLE) as u32).to_le_bytes());
    let data_start = align_up(pos);
    for (entry, (_, data)) in table(tensors).zip(tensors) {
        let start = data_start + entry?.offset as usize;
        let bytes = data.bytes();
        out[start..start + bytes.len()].copy_from_slice(bytes);
    }
    let body_end = needed - CRC_LEN;
    let crc = CRC32.checksum(&out[..body_end]);
    out[body_end..].copy_from_slice(&crc.to_le_bytes());
    Ok(needed)
}

const HEADER_MAX: usize = 1024;
const ENTRY_MAX: usize = 32;

/// The table records of `tensors`, with offsets relative to the data section.
fn table<'t>(
    tensors: &'t [([u32; 2], TensorData<'_>)],
) -> impl Iterator<Item = Result<TensorEntry, WriteError>> + 't {
    let mut offset = 0usize;
    tensors.iter().enumerate().map(move |(i, (shape, data))| {
        let len = data.bytes().len();
        let elements = (shape[0] as usize).checked_mul(shape[1] as usize);
        if elements.and_then(|e| e.checked_mul(data.dtype().size())) != Some(len) {
            return Err(WriteError::Inconsistent(i as u16));
        }
        let entry = TensorEntry {
            dtype: data.dtype(),
            shape: *shape,
            offset: u32::try_from(offset).map_err(|_| WriteError::TooLarge)?,
            len: u32::try_from(len).map_err(|_| WriteError::TooLarge)?,
        };
        offset = align_up(offset + len);
        Ok(entry)
    })
}

fn encode<'b, T: Serialize>(value: &T, buf: &'b mut [u8]) -> Result<&'b mut [u8], WriteError> {
    postcard::to_slice(value, buf).map_err(|_| WriteError::Inconsistent(u16::MAX))
}

const fn align_up(x: usize) -> usize {
    x.div_ceil(DATA_ALIGN) * DATA_ALIGN
}

/// The header's encodings, one per format version.
mod wire {
    use serde::{Deserialize, Serialize};

    use super::{
        BlobError, DepthNorm, ExpandLayout, Header, ModelConfig, Precision, FORMAT_VERSION_1,
        FORMAT_VERSION_2,
    };
    use crate::points::POINT_COUNT;

    /// [`ModelConfig`] without the layout and the normalisation, as every
    /// version encodes it.
    #[derive(Clone, Copy, Serialize, Deserialize)]
    pub(super) struct Config {
        in_chans: u8,
        embed_dim: u16,
        depths: [u8; 4],
        num_heads: [u8; 4],
        window_size: u8,
        patch_size: u8,
        img_size: u16,
        mlp_ratio: u8,
        layernorm_eps: f32,
    }

    impl Config {
        fn with(self, expand_layout: ExpandLayout, depth_norm: DepthNorm) -> ModelConfig {
            ModelConfig {
                in_chans: self.in_chans,
                embed_dim: self.embed_dim,
                depths: self.depths,
                num_heads: self.num_heads,
                window_size: self.window_size,
                patch_size: self.patch_size,
                img_size: self.img_size,
                mlp_ratio: self.mlp_ratio,
                layernorm_eps: self.layernorm_eps,
                expand_layout,
                depth_norm,
            }
        }
    }

    impl From<ModelConfig> for Config {
        fn from(c: ModelConfig) -> Self {
            Self {
                in_chans: c.in_chans,
                embed_dim: c.embed_dim,
                depths: c.depths,
                num_heads: c.num_heads,
                window_size: c.window_size,
                patch_size: c.patch_size,
                img_size: c.img_size,
                mlp_ratio: c.mlp_ratio,
                layernorm_eps: c.layernorm_eps,
            }
        }
    }

    /// Version 1: no layout byte, no normalisation byte.
    #[derive(Deserialize)]
    struct HeaderV1 {
        config: Config,
        precision: Precision,
        activation_scales: heapless::Vec<f32, POINT_COUNT>,
        tensor_count: u32,
    }

    /// Version 2: the layout byte after the configuration.
    #[derive(Deserialize)]
    struct HeaderV2 {
        config: Config,
        expand_layout: u8,
        precision: Precision,
        activation_scales: heapless::Vec<f32, POINT_COUNT>,
        tensor_count: u32,
    }

    /// Version 3: the layout byte, then the normalisation byte.
    #[derive(Clone, Serialize, Deserialize)]
    pub(super) struct HeaderV3 {
        config: Config,
        expand_layout: u8,
        depth_norm: u8,
        precision: Precision,
        activation_scales: heapless::Vec<f32, POINT_COUNT>,
        tensor_count: u32,
    }

    impl From<Header> for HeaderV3 {
        fn from(h: Header) -> Self {
            Self {
                config: h.config.into(),
                expand_layout: h.config.expand_layout.byte(),
                depth_norm: h.config.depth_norm.byte(),
                precision: h.precision,
                activation_scales: h.activation_scales,
                tensor_count: h.tensor_count,
            }
        }
    }

    impl TryFrom<HeaderV3> for Header {
        type Error = BlobError;

        fn try_from(h: HeaderV3) -> Result<Self, BlobError> {
            let layout = ExpandLayout::from_byte(h.expand_layout)
                .ok_or(BlobError::UnknownExpandLayout(h.expand_layout))?;
            let norm = DepthNorm::from_byte(h.depth_norm)
                .ok_or(BlobError::UnknownDepthNorm(h.depth_norm))?;
            Ok(Self {
                config: h.config.with(layout, norm),
                precision: h.precision,
                activation_scales: h.activation_scales,
                tensor_count: h.tensor_count,
            })
        }
    }

    /// The header of a blob of format `version` (1 to 3) and the bytes after it.
    pub(super) fn decode(version: u16, bytes: &[u8]) -> Result<(Header, &[u8]), BlobError> {
        let malformed = |_| BlobError::MalformedHeader;
        if version == FORMAT_VERSION_1 {
            let (h, rest) = postcard::take_from_bytes::<HeaderV1>(bytes).map_err(malformed)?;
            let header = Header {
                config: h.config.with(ExpandLayout::Reference, DepthNorm::Mean),
                precision: h.precision,
                activation_scales: h.activation_scales,
                tensor_count: h.tensor_count,
            };
            return Ok((header, rest));
        }
        if version == FORMAT_VERSION_2 {
            let (h, rest) = postcard::take_from_bytes::<HeaderV2>(bytes).map_err(malformed)?;
            let header = Header::try_from(HeaderV3 {
                config: h.config,
                expand_layout: h.expand_layout,
                depth_norm: DepthNorm::Mean.byte(),
                precision: h.precision,
                activation_scales: h.activation_scales,
                tensor_count: h.tensor_count,
            })?;
            return Ok((header, rest));
        }
        let (h, rest) = postcard::take_from_bytes::<HeaderV3>(bytes).map_err(malformed)?;
        Ok((Header::try_from(h)?, rest))
    }
}
