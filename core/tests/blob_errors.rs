//! Bad input to the blob loader and the engine: every case comes back as its typed
//! error (naming the tensor where there is one), never as a panic or a wrong model.
//!
//! Blobs are built here from [`tensor_specs`] with deterministic values for the
//! tiny `embed_dim = 8` family member, and re-encoded from their parts
//! ([`Parts::encode`]) so that a single table entry or header field can be made
//! wrong while everything else, the checksum included, stays right.
//!
//! The fuzz seeds in `fuzz/corpus/blob_load` come from [`fuzz_seeds`]; regenerate
//! them with
//! `TFGRASP_WRITE_SEEDS=1 cargo test -p tfgrasp-core --test blob_errors committed_fuzz_seeds`.

use std::path::PathBuf;

use tfgrasp_core::blob::{
    encode_pairs, encoded_len, write_blob, BlobError, DType, Header, Precision, TensorData,
    TensorEntry, BASE_ALIGN, DATA_ALIGN, FORMAT_VERSION, FORMAT_VERSION_1, FORMAT_VERSION_2, MAGIC,
    MAX_HEADER_LEN,
};
use tfgrasp_core::config::{ConfigError, ModelConfig, MAP_PIXELS};
use tfgrasp_core::kernels::{Kernels, PanelGroup};
use tfgrasp_core::network::{tensor_specs, BlockPart, Module, Param, TensorName};
use tfgrasp_core::points::{Stage, POINT_COUNT};
use tfgrasp_core::postprocess::PostParams;
use tfgrasp_core::preprocess::{Crop, DepthFrame, PreprocessError, RgbFrame};
use tfgrasp_core::{DepthNorm, Engine, EngineError, ExpandLayout, Model, Plane};

const CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// The smallest valid depth model.
const TINY: ModelConfig = ModelConfig::new(1, 8);

// ---------------------------------------------------------------------------
// Building and re-encoding blobs
// ---------------------------------------------------------------------------

/// Bytes in 16-byte aligned memory (a blob must start at a [`BASE_ALIGN`] address).
struct AlignedBytes {
    words: Vec<u128>,
    len: usize,
}

impl AlignedBytes {
    fn zeroed(len: usize) -> Self {
        Self {
            words: vec![0; len.div_ceil(16)],
            len,
        }
    }

    fn from_slice(bytes: &[u8]) -> Self {
        let mut out = Self::zeroed(bytes.len());
        out.bytes_mut().copy_from_slice(bytes);
        out
    }

    fn bytes(&self) -> &[u8] {
        &bytemuck::cast_slice(&self.words)[..self.len]
    }

    fn bytes_mut(&mut self) -> &mut [u8] {
        &mut bytemuck::cast_slice_mut(&mut self.words)[..self.len]
    }

    /// Rewrites the trailing CRC-32 to match the rest.
    fn reseal(&mut self) {
        let body = self.len - 4;
        let crc = CRC32.checksum(&self.bytes()[..body]);
        self.bytes_mut()[body..].copy_from_slice(&crc.to_le_bytes());
    }
}

/// A blob taken apart: header, table and data section (offsets relative to it).
#[derive(Clone)]
struct Parts {
    header: Header,
    entries: Vec<TensorEntry>,
    names: Vec<TensorName>,
    data: Vec<u8>,
}

/// A deterministic xorshift stream in `[-0.5, 0.5)`.
struct Values(u32);

impl Values {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 17;
        self.0 ^= self.0 << 5;
        (self.0 as f32 / u32::MAX as f32) - 0.5
    }
}

fn align_up(x: usize) -> usize {
    x.div_ceil(DATA_ALIGN) * DATA_ALIGN
}

impl Parts {
    /// A valid blob of `cfg` at `precision` with small deterministic weights.
    fn new(cfg: ModelConfig, precision: Precision) -> Self {
        let mut specs = Vec::new();
        tensor_specs(&cfg, precision, |s| specs.push(s));
        let mut values = Values(0x2545_f491);
        let mut parts = Self {
            header: Header {
                config: cfg,
                precision,
                activation_scales: match precision {
                    Precision::Int8 => heapless::Vec::from_slice(&[0.05; POINT_COUNT]).unwrap(),
                    Precision::F32 | Precision::F16 => heapless::Vec::new(),
                },
                tensor_count: specs.len() as u32,
            },
            entries: Vec::new(),
            names: Vec::new(),
            data: Vec::new(),
        };
        for spec in &specs {
            let n = spec.shape[0] * spec.shape[1];
            let spread = 1.0 / (spec.shape[1] as f32).sqrt();
            let bytes: Vec<u8> = match spec.dtype {
                DType::F32 => (0..n)
                    .flat_map(|_| {
                        let v = match spec.name.param {
                            // Positive per-row int8 scales.
                            Param::Scales => 0.01 * (1.0 + values.next()),
                            _ => values.next() * spread,
                        };
                        v.to_le_bytes()
                    })
                    .collect(),
                DType::F16 => (0..n)
                    .flat_map(|_| half::f16::from_f32(values.next() * spread).to_le_bytes())
                    .collect(),
                DType::I8 => (0..n)
                    .map(|_| (values.next() * 250.0) as i8 as u8)
                    .collect(),
                DType::I8Pairs => unreachable!("the tensor list names no pairs"),
            };
            parts.push(
                spec.name,
                spec.dtype,
                [spec.shape[0] as u32, spec.shape[1] as u32],
                &bytes,
            );
        }
        parts
    }

    /// Appends a tensor at the next aligned offset of the data section.
    fn push(&mut self, name: TensorName, dtype: DType, shape: [u32; 2], bytes: &[u8]) {
        let offset = align_up(self.data.len());
        self.data.resize(offset, 0);
        self.data.extend_from_slice(bytes);
        self.entries.push(TensorEntry {
            dtype,
            shape,
            offset: offset as u32,
            len: bytes.len() as u32,
        });
        self.names.push(name);
    }

    /// Index of the tensor called `name`.
    fn index(&self, name: TensorName) -> usize {
        self.names.iter().position(|n| *n == name).unwrap()
    }

    /// The data bytes of tensor `i`.
    fn tensor_bytes_mut(&mut self, i: usize) -> &mut [u8] {
        let e = self.entries[i];
        &mut self.data[e.offset as usize..][..e.len as usize]
    }

    /// Encodes as the format describes (see `core/src/blob.rs`), with a correct
    /// checksum, whatever the header and table say.
    fn encode(&self) -> AlignedBytes {
        let mut head = vec![0u8; 64 * 1024];
        let n = postcard::to_slice(&self.header, &mut head).unwrap().len();
        self.encode_with(FORMAT_VERSION, &head[..n])
    }

    /// Encodes as format version 1, whose header has no PatchExpand layout byte.
    fn encode_v1(&self) -> AlignedBytes {
        let h = &self.header;
        let v1 = (
            config_fields(&h.config),
            h.precision,
            &h.activation_scales,
            h.tensor_count,
        );
        let mut head = vec![0u8; 64 * 1024];
        let n = postcard::to_slice(&v1, &mut head).unwrap().len();
        self.encode_with(FORMAT_VERSION_1, &head[..n])
    }

    /// Encodes as version 2, whose header has the layout byte but no depth
    /// normalisation byte.
    fn encode_v2(&self) -> AlignedBytes {
        let h = &self.header;
        let v2 = (
            config_fields(&h.config),
            h.config.expand_layout.byte(),
            h.precision,
            &h.activation_scales,
            h.tensor_count,
        );
        let mut head = vec![0u8; 64 * 1024];
        let n = postcard::to_slice(&v2, &mut head).unwrap().len();
        self.encode_with(FORMAT_VERSION_2, &head[..n])
    }

    /// Encodes as the current version with the layout byte `layout` and the
    /// depth normalisation byte `norm`, known or not.
    fn encode_bytes(&self, layout: u8, norm: u8) -> AlignedBytes {
        let h = &self.header;
        let v3 = (
            config_fields(&h.config),
            layout,
            norm,
            h.precision,
            &h.activation_scales,
            h.tensor_count,
        );
        let mut head = vec![0u8; 64 * 1024];
        let n = postcard::to_slice(&v3, &mut head).unwrap().len();
        self.encode_with(FORMAT_VERSION, &head[..n])
    }

    /// The blob of format `version` with the encoded header `head`.
    fn encode_with(&self, version: u16, head: &[u8]) -> AlignedBytes {
        let mut table = vec![0u8; 64 * 1024 + 64 * self.entries.len()];
        table[..head.len()].copy_from_slice(head);
        let mut pos = head.len();
        for e in &self.entries {
            pos += postcard::to_slice(e, &mut table[pos..]).unwrap().len();
        }
        table.truncate(pos);
        let data_start = align_up(12 + table.len());
        let mut out = AlignedBytes::zeroed(data_start + self.data.len() + 4);
        let b = out.bytes_mut();
        b[0..4].copy_from_slice(&MAGIC);
        b[4..6].copy_from_slice(&version.to_le_bytes());
        b[8..12].copy_from_slice(&(table.len() as u32).to_le_bytes());
        b[12..12 + table.len()].copy_from_slice(&table);
        b[data_start..data_start + self.data.len()].copy_from_slice(&self.data);
        out.reseal();
        out
    }

    /// Bytes of the preamble, header and table (where the data section starts, unaligned).
    fn header_end(&self) -> usize {
        let bytes = self.encode();
        12 + u32::from_le_bytes(bytes.bytes()[8..12].try_into().unwrap()) as usize
    }
}

/// The configuration's fields as every format version encodes them (without the
/// layout and the depth normalisation).
#[allow(clippy::type_complexity)]
fn config_fields(c: &ModelConfig) -> (u8, u16, [u8; 4], [u8; 4], u8, u8, u16, u8, f32) {
    (
        c.in_chans,
        c.embed_dim,
        c.depths,
        c.num_heads,
        c.window_size,
        c.patch_size,
        c.img_size,
        c.mlp_ratio,
        c.layernorm_eps,
    )
}

/// The same blob through the crate's own writer.
fn write_with_crate(parts: &Parts) -> AlignedBytes {
    let tensors: Vec<([u32; 2], TensorData<'_>)> = parts
        .entries
        .iter()
        .map(|e| {
            let bytes = &parts.data[e.offset as usize..][..e.len as usize];
            let data = match e.dtype {
                DType::F32 => TensorData::F32(bytemuck::cast_slice(bytes)),
                DType::F16 => TensorData::F16(bytemuck::cast_slice(bytes)),
                DType::I8 => TensorData::I8(bytemuck::cast_slice(bytes)),
                DType::I8Pairs => TensorData::I8Pairs(bytes),
            };
            (e.shape, data)
        })
        .collect();
    let len = encoded_len(&parts.header, &tensors).unwrap();
    let mut out = AlignedBytes::zeroed(len);
    assert_eq!(
        write_blob(&parts.header, &tensors, out.bytes_mut()),
        Ok(len)
    );
    out
}

fn load(bytes: &AlignedBytes) -> Result<Model<'_>, BlobError> {
    Model::from_bytes(bytes.bytes())
}

/// Loads `parts` re-encoded and returns the error, which must name itself in its message.
fn load_err(parts: &Parts) -> BlobError {
    let bytes = parts.encode();
    let err = load(&bytes).map(|_| ()).unwrap_err();
    assert!(!err.to_string().is_empty());
    err
}

fn block(stage: u8, block: u8, part: BlockPart, param: Param) -> TensorName {
    TensorName {
        module: Module::Block {
            stage: Stage::Encoder(stage),
            block,
            part,
        },
        param,
    }
}

fn weight(module: Module) -> TensorName {
    TensorName {
        module,
        param: Param::Weight,
    }
}

/// A tensor in the middle of the table, addressed by name in the messages.
fn qkv0() -> TensorName {
    block(0, 0, BlockPart::Qkv, Param::Weight)
}

// ---------------------------------------------------------------------------
// The helpers themselves
// ---------------------------------------------------------------------------

#[test]
fn helper_encodes_as_the_crate_writer_and_loads() {
    for precision in [Precision::F32, Precision::F16, Precision::Int8] {
        let parts = Parts::new(TINY, precision);
        let ours = parts.encode();
        assert_eq!(
            ours.bytes(),
            write_with_crate(&parts).bytes(),
            "{precision:?}"
        );
        let model = load(&ours).unwrap();
        assert_eq!(*model.config(), TINY);
        assert_eq!(model.precision(), precision);
    }
    for cfg in [ModelConfig::new(3, 8), ModelConfig::new(4, 8)] {
        load(&Parts::new(cfg, Precision::F32).encode()).unwrap();
    }
}

/// Without the `float` feature (the firmware's int8-only build) f32 and fp16 blobs
/// are refused with their own error; with it every precision loads. The test
/// command runs it with the feature; `cargo test -p tfgrasp-core
/// --no-default-features --test blob_errors int8_only` runs it without, and
/// `.ci/run` checks the refusal on the firmware itself (`runner/firmware/test.sh`).
#[test]
fn int8_only_builds_refuse_float_blobs() {
    for precision in [Precision::F32, Precision::F16, Precision::Int8] {
        let bytes = Parts::new(TINY, precision).encode();
        let loaded = load(&bytes);
        if cfg!(feature = "float") || precision == Precision::Int8 {
            assert_eq!(loaded.unwrap().precision(), precision);
        } else {
            assert_eq!(loaded.err(), Some(BlobError::PrecisionNotBuilt(precision)));
        }
    }
}

#[test]
fn packing_refuses_a_store_shorter_than_the_model_names() {
    let bytes = Parts::new(TINY, Precision::Int8).encode();
    for kernels in Kernels::supported() {
        let mut short = vec![PanelGroup::ZERO; 0];
        let mut model = load(&bytes).unwrap();
        let needed = model.packed_groups(&kernels);
        assert_eq!(needed > 0, kernels.packs_i8.is_some(), "{}", kernels.name);
        if needed == 0 {
            assert_eq!(model.pack_weights(&kernels, &mut short), Ok(()));
            continue;
        }
        short.resize(needed - 1, PanelGroup::ZERO);
        assert_eq!(
            model.pack_weights(&kernels, &mut short),
            Err(EngineError::PanelStoreTooSmall {
                needed,
                found: needed - 1
            })
        );
    }
    if cfg!(feature = "float") {
        let bytes = Parts::new(TINY, Precision::F32).encode();
        let model = load(&bytes).unwrap();
        assert!(Kernels::supported()
            .iter()
            .all(|k| model.packed_groups(k) == 0));
    }
}

// ---------------------------------------------------------------------------
// Container: length, magic, version, checksum, alignment, header
// ---------------------------------------------------------------------------

#[test]
fn truncated_blobs() {
    let parts = Parts::new(TINY, Precision::F32);
    let full = parts.encode();
    let header_end = parts.header_end();
    // Too short for the preamble and checksum, or for the header the preamble announces.
    let short = [0, 1, 4, 11, 12, 15, 16, 20, header_end - 1, header_end + 3];
    for cut in short {
        let bytes = AlignedBytes::from_slice(&full.bytes()[..cut]);
        assert_eq!(
            load(&bytes).unwrap_err(),
            BlobError::Truncated,
            "cut at {cut}"
        );
    }
    // Past the header, the last four bytes of what is left are taken as the checksum.
    for cut in [header_end + 4, header_end + 100, full.len / 2, full.len - 1] {
        let bytes = AlignedBytes::from_slice(&full.bytes()[..cut]);
        assert_eq!(
            load(&bytes).unwrap_err(),
            BlobError::ChecksumMismatch,
            "cut at {cut}"
        );
    }
}

#[test]
fn truncated_and_resealed_blobs_name_the_tensor_cut_off() {
    let parts = Parts::new(TINY, Precision::F32);
    let full = parts.encode();
    let data_start = full.len - 4 - parts.data.len();
    for k in [0, 1, parts.entries.len() / 2, parts.entries.len() - 1] {
        let e = parts.entries[k];
        // Cut one byte before the end of tensor k's data, then fix up the checksum.
        let cut = data_start + (e.offset + e.len) as usize - 1;
        let mut bytes = AlignedBytes::from_slice(&full.bytes()[..cut + 4]);
        bytes.reseal();
        let err = load(&bytes).unwrap_err();
        assert_eq!(err, BlobError::TensorBounds(parts.names[k]));
        assert!(
            err.to_string().contains(&parts.names[k].to_string()),
            "{err}"
        );
    }
}

#[test]
fn wrong_magic() {
    let good = Parts::new(TINY, Precision::F32).encode();
    for magic in [*b"TFG1", *b"tfg\0", *b"\0\0\0\0", *b"PK\x03\x04"] {
        let mut bytes = AlignedBytes::from_slice(good.bytes());
        bytes.bytes_mut()[..4].copy_from_slice(&magic);
        assert_eq!(load(&bytes).unwrap_err(), BlobError::BadMagic);
        // The magic is checked before the checksum: resealing changes nothing.
        bytes.reseal();
        let err = load(&bytes).unwrap_err();
        assert_eq!(err, BlobError::BadMagic);
        assert!(err.to_string().contains("magic"));
    }
}

#[test]
fn unknown_version() {
    let good = Parts::new(TINY, Precision::F32).encode();
    for version in [0u16, FORMAT_VERSION + 1, 0x0100, u16::MAX] {
        let mut bytes = AlignedBytes::from_slice(good.bytes());
        bytes.bytes_mut()[4..6].copy_from_slice(&version.to_le_bytes());
        bytes.reseal();
        let err = load(&bytes).unwrap_err();
        assert_eq!(err, BlobError::UnsupportedVersion(version));
        assert!(err.to_string().contains(&version.to_string()), "{err}");
    }
}

/// The three output planes of `model` on a fixed input.
fn planes(model: &Model<'_>) -> Vec<f32> {
    let mut words = Vec::new();
    let mut engine = Engine::new(model, arena(&mut words, model.plan().arena_bytes(), 0)).unwrap();
    let chans = model.config().input_channels();
    let input: Vec<f32> = (0..chans * MAP_PIXELS)
        .map(|i| ((i as f32) * 0.013).sin())
        .collect();
    engine.set_input(&input).unwrap();
    engine.infer().unwrap();
    let mut out = Vec::with_capacity(3 * MAP_PIXELS);
    for plane in [Plane::Quality, Plane::Angle, Plane::Width] {
        for p in 0..MAP_PIXELS {
            out.push(engine.map_value(plane, p).unwrap());
        }
    }
    out
}

/// Version-1 blobs have no layout byte, version-2 blobs (the shipped
/// `weights/*.tfg`) no depth normalisation byte: they load as the reference
/// layout and the mean normalisation, and run exactly as the same weights
/// written as the current version.
#[test]
fn older_versions_load_as_the_reference_layout_and_mean_normalisation() {
    let version = |b: &AlignedBytes| u16::from_le_bytes([b.bytes()[4], b.bytes()[5]]);
    for precision in [Precision::F32, Precision::F16, Precision::Int8] {
        let parts = Parts::new(TINY, precision);
        let (v1, v2, v3) = (parts.encode_v1(), parts.encode_v2(), parts.encode());
        assert_eq!([version(&v1), version(&v2), version(&v3)], [1, 2, 3]);
        let (m1, m2, m3) = (load(&v1).unwrap(), load(&v2).unwrap(), load(&v3).unwrap());
        for m in [&m1, &m2, &m3] {
            assert_eq!(*m.config(), TINY, "{precision:?}");
        }
        assert_eq!(m1.config().expand_layout, ExpandLayout::Reference);
        assert_eq!(m2.config().depth_norm, DepthNorm::Mean);
        if precision == Precision::F16 {
            // The release build runs every precision; one forward pass suffices here.
            let (a, b, c) = (planes(&m1), planes(&m2), planes(&m3));
            assert!(a.iter().zip(&c).all(|(x, y)| x.to_bits() == y.to_bits()));
            assert!(b.iter().zip(&c).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }
}

/// The layout byte round-trips through the writer, changes the output, and an
/// unknown value is its own error.
#[test]
fn expand_layout_is_recorded_and_unknown_layouts_are_refused() {
    let shuffle = TINY.with_expand_layout(ExpandLayout::PixelShuffle);
    let reference = Parts::new(TINY, Precision::F32);
    let parts = Parts::new(shuffle, Precision::F32);
    let ours = parts.encode();
    assert_eq!(ours.bytes(), write_with_crate(&parts).bytes());
    assert_eq!(ours.bytes(), parts.encode_bytes(1, 0).bytes());
    let model = load(&ours).unwrap();
    assert_eq!(*model.config(), shuffle);
    // Same weights, other layout: other maps.
    let (a, b) = (planes(&load(&reference.encode()).unwrap()), planes(&model));
    let differ = a.iter().zip(&b).filter(|(x, y)| x != y).count();
    assert!(differ > MAP_PIXELS, "only {differ} values differ");
    for byte in [2u8, 7, 0xff] {
        let err = load(&parts.encode_bytes(byte, 0)).map(|_| ()).unwrap_err();
        assert_eq!(err, BlobError::UnknownExpandLayout(byte));
        let msg = err.to_string();
        assert!(msg.contains(&format!("layout {byte}")), "{msg}");
    }
}

/// The depth normalisation byte round-trips through the writer, the engine
/// prepares depth by it (a tilted table with a box on it gives other maps under
/// the two normalisations), and an unknown value is its own error.
#[test]
fn depth_norm_is_recorded_and_used_and_unknown_norms_are_refused() {
    let table = TINY.with_depth_norm(DepthNorm::TableSurface);
    let parts = Parts::new(table, Precision::F32);
    let ours = parts.encode();
    assert_eq!(ours.bytes(), write_with_crate(&parts).bytes());
    assert_eq!(ours.bytes(), parts.encode_bytes(0, 1).bytes());
    let model = load(&ours).unwrap();
    assert_eq!(*model.config(), table);
    let mean_blob = Parts::new(TINY, Precision::F32).encode();
    let mean_model = load(&mean_blob).unwrap();
    // A table 0.6 m away tilting 0.1 m across the frame, a 3 cm box on it.
    let depth: Vec<f32> = (0..224 * 224)
        .map(|i| {
            let (r, c) = (i / 224, i % 224);
            let on_box = (90..130).contains(&r) && (90..130).contains(&c);
            0.6 + 0.1 * r as f32 / 224.0 - if on_box { 0.03 } else { 0.0 }
        })
        .collect();
    let frame = DepthFrame::Metres {
        data: &depth,
        width: 224,
        height: 224,
    };
    let quality = |model: &Model<'_>| {
        let mut words = Vec::new();
        let bytes = model.plan().arena_bytes();
        let mut engine = Engine::new(model, arena(&mut words, bytes, 0)).unwrap();
        let stats = engine
            .prepare_depth(&frame, Crop { top: 0, left: 0 })
            .unwrap();
        engine.infer().unwrap();
        let q: Vec<f32> = (0..MAP_PIXELS)
            .map(|p| engine.map_value(Plane::Quality, p).unwrap())
            .collect();
        (stats.mean, q)
    };
    let ((mean_m, q_mean), (mean_t, q_table)) = (quality(&mean_model), quality(&model));
    // Both subtract about the table's mean depth; only the shape differs.
    assert!((mean_m - mean_t).abs() < 0.01, "{mean_m} vs {mean_t}");
    let differ = q_mean.iter().zip(&q_table).filter(|(x, y)| x != y).count();
    assert!(differ > MAP_PIXELS / 2, "only {differ} values differ");
    for byte in [2u8, 7, 0xff] {
        let err = load(&parts.encode_bytes(0, byte)).map(|_| ()).unwrap_err();
        assert_eq!(err, BlobError::UnknownDepthNorm(byte));
        let msg = err.to_string();
        assert!(msg.contains(&format!("normalisation {byte}")), "{msg}");
    }
}

#[test]
fn checksum_mismatch() {
    let good = Parts::new(TINY, Precision::F32).encode();
    let len = good.len;
    // A byte of the data, of the header, of the padding-free tail, of the checksum itself.
    for at in [len / 2, len - 5, 13, 6, len - 1] {
        for flip in [0x01u8, 0x80, 0xff] {
            let mut bytes = AlignedBytes::from_slice(good.bytes());
            bytes.bytes_mut()[at] ^= flip;
            let err = load(&bytes).unwrap_err();
            assert_eq!(err, BlobError::ChecksumMismatch, "byte {at} ^ {flip:#x}");
            assert!(err.to_string().contains("checksum"));
        }
    }
}

#[test]
fn misaligned_blob_address() {
    let good = Parts::new(TINY, Precision::F32).encode();
    let mut shifted = AlignedBytes::zeroed(good.len + BASE_ALIGN);
    for shift in [1, 2, 4, 8, 15] {
        shifted.bytes_mut()[shift..shift + good.len].copy_from_slice(good.bytes());
        let err = Model::from_bytes(&shifted.bytes()[shift..shift + good.len]).unwrap_err();
        assert_eq!(err, BlobError::MisalignedBlob, "shift {shift}");
        assert!(err.to_string().contains("aligned"));
    }
    // A multiple of BASE_ALIGN is fine.
    shifted.bytes_mut()[BASE_ALIGN..].copy_from_slice(good.bytes());
    Model::from_bytes(&shifted.bytes()[BASE_ALIGN..]).unwrap();
}

#[test]
fn malformed_header() {
    let parts = Parts::new(TINY, Precision::F32);
    let good = parts.encode();
    // An absurd header length is rejected before anything is read.
    let mut bytes = AlignedBytes::from_slice(good.bytes());
    bytes.bytes_mut()[8..12].copy_from_slice(&(MAX_HEADER_LEN as u32 + 1).to_le_bytes());
    assert_eq!(load(&bytes).unwrap_err(), BlobError::MalformedHeader);
    // Header bytes that do not decode (an out-of-range enum tag for the precision).
    let mut bytes = AlignedBytes::from_slice(good.bytes());
    let b = bytes.bytes_mut();
    b[12..12 + 40].fill(0xff);
    bytes.reseal();
    assert_eq!(load(&bytes).unwrap_err(), BlobError::MalformedHeader);
    // A header length that stops in the middle of the table.
    let mut bytes = AlignedBytes::from_slice(good.bytes());
    let short = (parts.header_end() - 12 - 3) as u32;
    bytes.bytes_mut()[8..12].copy_from_slice(&short.to_le_bytes());
    bytes.reseal();
    let err = load(&bytes).unwrap_err();
    assert_eq!(err, BlobError::MalformedHeader);
    assert!(!err.to_string().is_empty());
}

// ---------------------------------------------------------------------------
// Header contents: configuration, activation scales
// ---------------------------------------------------------------------------

#[test]
fn invalid_config() {
    type Edit = fn(&mut ModelConfig);
    let cases: [(Edit, ConfigError); 5] = [
        (|c| c.in_chans = 2, ConfigError::InputChannels(2)),
        (|c| c.in_chans = 0, ConfigError::InputChannels(0)),
        (|c| c.embed_dim = 12, ConfigError::EmbedDim(12)),
        (
            |c| c.depths = [2, 2, 6, 2],
            ConfigError::Architecture("depths"),
        ),
        (
            |c| c.layernorm_eps = f32::NAN,
            ConfigError::Architecture("layernorm_eps"),
        ),
    ];
    for (edit, expected) in cases {
        let mut parts = Parts::new(TINY, Precision::F32);
        edit(&mut parts.header.config);
        let err = load_err(&parts);
        assert_eq!(err, BlobError::Config(expected));
        assert!(err.to_string().contains("configuration"), "{err}");
    }
}

#[test]
fn wrong_number_of_activation_scales() {
    // int8 needs one scale per activation point.
    let mut parts = Parts::new(TINY, Precision::Int8);
    parts.header.activation_scales.pop();
    let err = load_err(&parts);
    assert_eq!(
        err,
        BlobError::ActivationScales {
            expected: POINT_COUNT as u16,
            found: POINT_COUNT as u16 - 1
        }
    );
    assert!(
        err.to_string().contains(&(POINT_COUNT - 1).to_string()),
        "{err}"
    );
    parts.header.activation_scales.clear();
    assert_eq!(
        load_err(&parts),
        BlobError::ActivationScales {
            expected: POINT_COUNT as u16,
            found: 0
        }
    );
    // Float blobs have none.
    let mut parts = Parts::new(TINY, Precision::F32);
    parts.header.activation_scales.push(0.1).unwrap();
    assert_eq!(
        load_err(&parts),
        BlobError::ActivationScales {
            expected: 0,
            found: 1
        }
    );
}

#[test]
fn bad_activation_scale() {
    for (at, bad) in [
        (0, 0.0),
        (3, -1.0),
        (7, f32::NAN),
        (POINT_COUNT - 1, f32::INFINITY),
    ] {
        let mut parts = Parts::new(TINY, Precision::Int8);
        parts.header.activation_scales[at] = bad;
        assert_eq!(load_err(&parts), BlobError::BadScale(at as u16), "{bad}");
    }
}

// ---------------------------------------------------------------------------
// The tensor table
// ---------------------------------------------------------------------------

#[test]
fn tensor_out_of_range() {
    let base = Parts::new(TINY, Precision::F32);
    let k = base.index(qkv0());
    let data_len = align_up(base.data.len()) as u32;
    for offset in [data_len, data_len + 64, u32::MAX - 63] {
        let mut parts = base.clone();
        parts.entries[k].offset = offset;
        let err = load_err(&parts);
        assert_eq!(err, BlobError::TensorBounds(qkv0()), "offset {offset}");
        assert!(
            err.to_string()
                .contains("layers.0.blocks.0.attn.qkv.weight"),
            "{err}"
        );
    }
    // The last tensor runs past the end of the data section.
    let mut parts = base.clone();
    let last = parts.entries.len() - 1;
    parts.entries[last].offset += 64;
    assert_eq!(load_err(&parts), BlobError::TensorBounds(parts.names[last]));
}

#[test]
fn tensor_overlapping_its_predecessor() {
    let base = Parts::new(TINY, Precision::F32);
    let k = base.index(qkv0());
    for offset in [base.entries[k - 1].offset, 0] {
        let mut parts = base.clone();
        parts.entries[k].offset = offset;
        assert_eq!(load_err(&parts), BlobError::TensorBounds(qkv0()));
    }
    // Starting where the previous one starts, even for the second tensor.
    let mut parts = base.clone();
    parts.entries[1].offset = parts.entries[0].offset;
    assert_eq!(load_err(&parts), BlobError::TensorBounds(parts.names[1]));
}

#[test]
fn tensor_misaligned() {
    let base = Parts::new(TINY, Precision::F32);
    let k = base.index(qkv0());
    for delta in [4, 16, 32, DATA_ALIGN as u32 - 4] {
        let mut parts = base.clone();
        parts.entries[k].offset += delta;
        assert_eq!(
            load_err(&parts),
            BlobError::TensorBounds(qkv0()),
            "+{delta}"
        );
    }
}

#[test]
fn tensor_length_not_matching_its_shape() {
    let base = Parts::new(TINY, Precision::F32);
    let k = base.index(qkv0());
    for len in [
        0,
        base.entries[k].len - 4,
        base.entries[k].len - 1,
        base.entries[k].len + 4,
    ] {
        let mut parts = base.clone();
        parts.entries[k].len = len;
        assert_eq!(
            load_err(&parts),
            BlobError::TensorBounds(qkv0()),
            "len {len}"
        );
    }
}

#[test]
fn tensor_shape_contradicting_the_config() {
    let base = Parts::new(TINY, Precision::F32);
    let k = base.index(qkv0());
    // qkv is [3C, C] = [24, 8]; the same bytes read as [8, 24] or [192, 1].
    for found in [[8, 24], [192, 1], [1, 192], [12, 16]] {
        let mut parts = base.clone();
        parts.entries[k].shape = found;
        let err = load_err(&parts);
        assert_eq!(
            err,
            BlobError::TensorShape {
                name: qkv0(),
                expected: [24, 8],
                found
            }
        );
        let msg = err.to_string();
        assert!(msg.contains("layers.0.blocks.0.attn.qkv.weight"), "{msg}");
    }
    // A blob written for embed 16 read with an embed-8 header.
    let mut parts = Parts::new(ModelConfig::new(1, 16), Precision::F32);
    parts.header.config.embed_dim = 8;
    assert_eq!(
        load_err(&parts),
        BlobError::TensorShape {
            name: weight(Module::PatchEmbed),
            expected: [8, 16],
            found: [16, 16]
        }
    );
}

#[test]
fn wrong_dtype() {
    let base = Parts::new(TINY, Precision::F32);
    let k = base.index(qkv0());
    for (dtype, size) in [(DType::I8, 1), (DType::F16, 2)] {
        let mut parts = base.clone();
        parts.entries[k].dtype = dtype;
        parts.entries[k].len = 24 * 8 * size;
        let err = load_err(&parts);
        assert_eq!(
            err,
            BlobError::TensorDType {
                name: qkv0(),
                expected: DType::F32,
                found: dtype
            }
        );
        assert!(err
            .to_string()
            .contains("layers.0.blocks.0.attn.qkv.weight"));
    }
    // An int8 blob whose weight is stored as f32.
    let base = Parts::new(TINY, Precision::Int8);
    let k = base.index(qkv0());
    let mut parts = base.clone();
    parts.entries[k].dtype = DType::F32;
    parts.entries[k].shape = [12, 4];
    assert_eq!(
        load_err(&parts),
        BlobError::TensorDType {
            name: qkv0(),
            expected: DType::I8,
            found: DType::F32
        }
    );
}

#[test]
fn missing_tensors() {
    let base = Parts::new(TINY, Precision::F32);
    for keep in [0, 1, base.entries.len() / 2, base.entries.len() - 1] {
        let mut parts = base.clone();
        parts.entries.truncate(keep);
        parts.header.tensor_count = keep as u32;
        let err = load_err(&parts);
        assert_eq!(
            err,
            BlobError::MissingTensor(base.names[keep]),
            "keep {keep}"
        );
        assert!(err.to_string().contains(&base.names[keep].to_string()));
    }
    // The table says more than it holds: the missing record does not decode.
    let mut parts = base.clone();
    parts.entries.pop();
    assert_eq!(load_err(&parts), BlobError::MalformedHeader);
}

#[test]
fn trailing_tensors() {
    let base = Parts::new(TINY, Precision::F32);
    for extra in [1u32, 3] {
        let mut parts = base.clone();
        for _ in 0..extra {
            parts.push(weight(Module::Heads), DType::F32, [2, 1], &[0u8; 8]);
        }
        parts.header.tensor_count += extra;
        let err = load_err(&parts);
        assert_eq!(err, BlobError::TrailingTensors(extra));
        assert!(err.to_string().contains(&extra.to_string()));
    }
}

#[test]
fn non_finite_weights() {
    let base = Parts::new(TINY, Precision::F32);
    for name in [weight(Module::PatchEmbed), qkv0(), weight(Module::Heads)] {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut parts = base.clone();
            let k = parts.index(name);
            let t = parts.tensor_bytes_mut(k);
            let at = t.len() / 8 * 4;
            t[at..at + 4].copy_from_slice(&bad.to_le_bytes());
            let err = load_err(&parts);
            assert_eq!(err, BlobError::NonFiniteWeight(name), "{name} {bad}");
            assert!(err.to_string().contains(&name.to_string()));
        }
    }
    // f16 weights.
    let mut parts = Parts::new(TINY, Precision::F16);
    let k = parts.index(qkv0());
    parts.tensor_bytes_mut(k)[..2].copy_from_slice(&half::f16::NAN.to_le_bytes());
    assert_eq!(load_err(&parts), BlobError::NonFiniteWeight(qkv0()));
    // int8 per-row scales must be positive (and finite).
    let scales = TensorName {
        param: Param::Scales,
        ..qkv0()
    };
    for bad in [0.0f32, -0.5, f32::NAN] {
        let mut parts = Parts::new(TINY, Precision::Int8);
        let k = parts.index(scales);
        parts.tensor_bytes_mut(k)[4..8].copy_from_slice(&bad.to_le_bytes());
        let err = load_err(&parts);
        assert_eq!(err, BlobError::NonFiniteWeight(scales), "{bad}");
        assert!(err.to_string().contains("weight_scales"), "{err}");
    }
}

// ---------------------------------------------------------------------------
// The engine
// ---------------------------------------------------------------------------

/// An aligned arena of `len` bytes starting `skew` bytes past a 16-byte boundary.
fn arena(words: &mut Vec<u128>, len: usize, skew: usize) -> &mut [u8] {
    *words = vec![0; (len + skew).div_ceil(16)];
    &mut bytemuck::cast_slice_mut(words)[skew..skew + len]
}

/// A deterministic normalised input.
fn input(chans: usize) -> Vec<f32> {
    let mut v = Values(0x1234_5678);
    (0..chans * MAP_PIXELS).map(|_| 2.0 * v.next()).collect()
}

#[test]
fn arena_too_small() {
    let bytes = Parts::new(TINY, Precision::F32).encode();
    let model = load(&bytes).unwrap();
    let plan = model.plan();
    let needed = plan.arena_bytes();
    let mut words = Vec::new();
    for (len, skew) in [
        (0, 0),
        (1, 0),
        (plan.working_bytes() - 1, 0),
        (needed - 1, 1),
    ] {
        let err = Engine::new(&model, arena(&mut words, len, skew))
            .map(|_| ())
            .unwrap_err();
        assert_eq!(err, EngineError::ArenaTooSmall { needed, found: len });
        assert!(err.to_string().contains(&needed.to_string()), "{err}");
    }
    // arena_bytes is enough at any alignment; working_bytes at an aligned start.
    Engine::new(&model, arena(&mut words, plan.working_bytes(), 0)).unwrap();
}

#[test]
fn engine_call_order_and_input_errors() {
    let bytes = Parts::new(TINY, Precision::F32).encode();
    let model = load(&bytes).unwrap();
    let mut words = Vec::new();
    let mut engine = Engine::new(&model, arena(&mut words, model.plan().arena_bytes(), 3)).unwrap();
    let params = PostParams::default();
    let mut errors = Vec::new();

    assert_eq!(engine.infer(), Err(EngineError::InputIncomplete));
    assert_eq!(engine.detect::<4>(&params), Err(EngineError::NoOutput));
    assert_eq!(
        engine.map_value(tfgrasp_core::Plane::Quality, 0),
        Err(EngineError::NoOutput)
    );
    errors.extend([EngineError::InputIncomplete, EngineError::NoOutput]);

    for found in [0, MAP_PIXELS - 1, MAP_PIXELS + 1, 4 * MAP_PIXELS] {
        let err = engine.set_input(&vec![0.0; found]).unwrap_err();
        assert_eq!(
            err,
            EngineError::InputLength {
                expected: MAP_PIXELS,
                found
            }
        );
        errors.push(err);
    }
    for bad in [f32::NAN, f32::INFINITY] {
        let mut x = input(1);
        x[MAP_PIXELS / 3] = bad;
        assert_eq!(engine.set_input(&x), Err(EngineError::NonFiniteInput));
    }
    errors.push(EngineError::NonFiniteInput);
    // Rejected inputs leave the engine without input.
    assert_eq!(engine.infer(), Err(EngineError::InputIncomplete));

    let nan = vec![f32::NAN; 224 * 224];
    let frame = DepthFrame::Metres {
        data: &nan,
        width: 224,
        height: 224,
    };
    let crop = Crop { top: 0, left: 0 };
    let err = engine.prepare_depth(&frame, crop).unwrap_err();
    assert_eq!(err, EngineError::Preprocess(PreprocessError::NoValidDepth));
    errors.push(err);
    assert_eq!(engine.infer(), Err(EngineError::InputIncomplete));

    let rgb = vec![128u8; 3 * 224 * 224];
    let rgb = RgbFrame {
        data: &rgb,
        width: 224,
        height: 224,
    };
    let err = engine.prepare_rgb(&rgb, crop).unwrap_err();
    assert_eq!(err, EngineError::WrongChannels { model: 1 });
    errors.push(err);

    // A good input, then a good run; a bad post-processing parameter is typed too.
    engine.set_input(&input(1)).unwrap();
    assert_eq!(engine.detect::<4>(&params), Err(EngineError::NoOutput));
    engine.infer().unwrap();
    let bad = PostParams {
        quality_sigma: f32::NAN,
        ..params
    };
    let err = engine.detect::<4>(&bad).unwrap_err();
    assert!(matches!(err, EngineError::Postprocess(_)), "{err:?}");
    errors.push(err);
    engine.detect::<4>(&params).unwrap();
    // A new input invalidates the output.
    engine.set_input(&input(1)).unwrap();
    assert_eq!(engine.detect::<4>(&params), Err(EngineError::NoOutput));

    for err in errors {
        assert!(!err.to_string().is_empty(), "{err:?}");
    }
}

#[test]
fn channel_mismatch_with_rgb_and_rgbd_models() {
    let crop = Crop { top: 0, left: 0 };
    let depth = vec![0.5f32; 224 * 224];
    let depth = DepthFrame::Metres {
        data: &depth,
        width: 224,
        height: 224,
    };
    let mut words = Vec::new();

    let bytes = Parts::new(ModelConfig::new(3, 8), Precision::F32).encode();
    let model = load(&bytes).unwrap();
    let mut engine = Engine::new(&model, arena(&mut words, model.plan().arena_bytes(), 0)).unwrap();
    let err = engine.prepare_depth(&depth, crop).unwrap_err();
    assert_eq!(err, EngineError::WrongChannels { model: 3 });
    assert!(err.to_string().contains("RGB"));
    assert_eq!(
        engine.set_input(&input(1)),
        Err(EngineError::InputLength {
            expected: 3 * MAP_PIXELS,
            found: MAP_PIXELS
        })
    );

    // RGB-D with only the depth channel prepared.
    let bytes = Parts::new(ModelConfig::new(4, 8), Precision::F32).encode();
    let model = load(&bytes).unwrap();
    let mut engine = Engine::new(&model, arena(&mut words, model.plan().arena_bytes(), 0)).unwrap();
    engine.prepare_depth(&depth, crop).unwrap();
    assert_eq!(engine.infer(), Err(EngineError::InputIncomplete));
}

/// An arena of exactly `arena_bytes` works wherever it starts. Every start is checked
/// with a full inference in release builds; a debug forward pass takes seconds, so
/// debug builds run it at the first and last skew (and `Engine::new` at all of them).
#[test]
fn exact_arena_at_every_misalignment() {
    let (precisions, infer_at): (&[Precision], &[usize]) = if cfg!(debug_assertions) {
        (&[Precision::F32], &[0, 15])
    } else {
        (
            &[Precision::F32, Precision::Int8],
            &[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15],
        )
    };
    for &precision in precisions {
        let bytes = Parts::new(TINY, precision).encode();
        let model = load(&bytes).unwrap();
        let needed = model.plan().arena_bytes();
        let x = input(1);
        let pixels = [0, 1, 224 * 112 + 112, MAP_PIXELS - 1];
        let mut reference: Option<Vec<u32>> = None;
        let mut words = Vec::new();
        for skew in 0..16 {
            let mut engine = Engine::new(&model, arena(&mut words, needed, skew))
                .unwrap_or_else(|e| panic!("{precision:?} skew {skew}: {e}"));
            engine.set_input(&x).unwrap();
            if !infer_at.contains(&skew) {
                continue;
            }
            engine.infer().unwrap();
            let values: Vec<u32> = pixels
                .iter()
                .flat_map(|&p| {
                    use tfgrasp_core::Plane::*;
                    [Quality, Angle, Width]
                        .map(|plane| engine.map_value(plane, p).unwrap().to_bits())
                })
                .collect();
            // Where the arena starts does not change a bit of the output.
            match &reference {
                None => reference = Some(values),
                Some(r) => assert_eq!(r, &values, "{precision:?} skew {skew}"),
            }
            engine.detect::<8>(&PostParams::default()).unwrap();
        }
    }
}

// ---------------------------------------------------------------------------
// Fuzz seeds
// ---------------------------------------------------------------------------

/// Largest seed worth committing; a valid blob (at least ~250 KiB, int8 embed 8) is
/// bigger, so the seeds are blobs cut short and recipes for the fuzz target to build one.
const MAX_SEED: usize = 200 * 1024;

/// The `fuzz/corpus/blob_load` seeds: name, bytes, and what loading them gives.
fn fuzz_seeds() -> Vec<(&'static str, Vec<u8>, BlobError)> {
    let mut seeds = Vec::new();
    let mut add = |name, bytes: &AlignedBytes| {
        let err = load(bytes).map(|_| ()).unwrap_err();
        seeds.push((name, bytes.bytes().to_vec(), err));
    };
    for (name, precision) in [
        ("seed-header-f32-embed8", Precision::F32),
        ("seed-header-f16-embed8", Precision::F16),
        ("seed-header-int8-embed8", Precision::Int8),
    ] {
        // Preamble, header and table, no data; resealed, so it parses up to the first tensor.
        let parts = Parts::new(TINY, precision);
        let end = align_up(parts.header_end());
        let mut bytes = AlignedBytes::from_slice(&parts.encode().bytes()[..end + 4]);
        bytes.reseal();
        add(name, &bytes);
    }
    // The first few tensors only: header, table, and the data of the patch embedding.
    let mut prefix = Parts::new(TINY, Precision::F32);
    let keep = 6;
    prefix.entries.truncate(keep);
    prefix.header.tensor_count = keep as u32;
    let end = (prefix.entries[keep - 1].offset + prefix.entries[keep - 1].len) as usize;
    prefix.data.truncate(end);
    add("seed-prefix-f32-embed8", &prefix.encode());
    // Preamble and checksum only.
    let mut empty = AlignedBytes::zeroed(16);
    empty.bytes_mut()[..4].copy_from_slice(&MAGIC);
    empty.bytes_mut()[4..6].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    empty.reseal();
    add("seed-empty-header", &empty);
    // Recipes (see fuzz/fuzz_targets/blob_load.rs): `GEN\0`, precision (0 f32, 1 f16,
    // 2 int8), input channels (0 depth, 1 RGB, 2 RGB-D), optionally the PatchExpand
    // layout (1 pixel shuffle).
    for (name, recipe) in [
        ("seed-recipe-f32-depth", &[0u8, 0][..]),
        ("seed-recipe-f16-rgbd", &[1, 2]),
        ("seed-recipe-int8-depth", &[2, 0]),
        ("seed-recipe-int8-rgb", &[2, 1]),
        ("seed-recipe-int8-depth-shuffle", &[2, 0, 1]),
        ("seed-recipe-f32-depth-shuffle", &[0, 0, 1]),
    ] {
        let mut bytes = b"GEN\0".to_vec();
        bytes.extend(recipe);
        add(name, &AlignedBytes::from_slice(&bytes));
    }
    seeds
}

fn seed_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/blob_load")
}

/// The committed seeds are what [`fuzz_seeds`] makes (set `TFGRASP_WRITE_SEEDS=1` to
/// rewrite them), stay small, and are rejected where expected.
#[test]
fn committed_fuzz_seeds() {
    let first = weight(Module::PatchEmbed);
    let seventh = Parts::new(TINY, Precision::F32).names[6];
    let dir = seed_dir();
    let write = std::env::var_os("TFGRASP_WRITE_SEEDS").is_some();
    if write {
        std::fs::create_dir_all(&dir).unwrap();
    }
    for (name, bytes, err) in fuzz_seeds() {
        assert!(bytes.len() <= MAX_SEED, "{name}: {} bytes", bytes.len());
        let expected = match name {
            n if n.starts_with("seed-header") => BlobError::TensorBounds(first),
            n if n.starts_with("seed-prefix") => BlobError::MissingTensor(seventh),
            n if n.starts_with("seed-recipe") => BlobError::Truncated,
            _ => BlobError::MalformedHeader,
        };
        assert_eq!(err, expected, "{name}");
        let path = dir.join(name);
        if write {
            std::fs::write(&path, &bytes).unwrap();
        } else if dir.is_dir() {
            let committed = std::fs::read(&path).unwrap_or_else(|e| {
                panic!(
                    "{}: {e}; regenerate with TFGRASP_WRITE_SEEDS=1",
                    path.display()
                )
            });
            assert!(
                committed == bytes,
                "{} is stale; regenerate with TFGRASP_WRITE_SEEDS=1",
                path.display()
            );
        }
    }
}

/// An int8 blob whose matrices are stored as pairs (`blob::encode_pairs`, the
/// firmware's layout) runs exactly as the same values stored plainly; pairs
/// where the precision is float, or in rows too long for them, are refused.
#[test]
fn paired_int8_matrices_run_as_plain_ones_and_are_checked() {
    let mut plain = Parts::new(TINY, Precision::Int8);
    let mut paired = plain.clone();
    for i in 0..plain.entries.len() {
        if plain.entries[i].dtype != DType::I8 {
            continue;
        }
        // Pairs hold -127..=127, as the quantiser writes.
        for b in plain.tensor_bytes_mut(i) {
            *b = (*b as i8).max(-127) as u8;
        }
        let values: Vec<i8> = plain.tensor_bytes_mut(i).iter().map(|b| *b as i8).collect();
        let cols = plain.entries[i].shape[1] as usize;
        encode_pairs(&values, cols, paired.tensor_bytes_mut(i)).unwrap();
        paired.entries[i].dtype = DType::I8Pairs;
    }
    let (a, b) = (plain.encode(), paired.encode());
    assert_ne!(a.bytes(), b.bytes());
    let (pa, pb) = (planes(&load(&a).unwrap()), planes(&load(&b).unwrap()));
    assert!(pa.iter().zip(&pb).all(|(x, y)| x.to_bits() == y.to_bits()));

    let mut float = Parts::new(TINY, Precision::F32);
    let k = float.index(qkv0());
    float.entries[k].dtype = DType::I8Pairs;
    float.entries[k].len /= 4;
    assert_eq!(
        load_err(&float),
        BlobError::TensorDType {
            name: qkv0(),
            expected: DType::F32,
            found: DType::I8Pairs
        }
    );

    // Embed 48's deepest MLP reduces over 1536 values: more than pairs hold.
    let mut wide = Parts::new(ModelConfig::new(1, 48), Precision::Int8);
    let fc2 = block(3, 0, BlockPart::Fc2, Param::Weight);
    let k = wide.index(fc2);
    wide.entries[k].dtype = DType::I8Pairs;
    let err = load_err(&wide);
    assert_eq!(
        err,
        BlobError::PairedRows {
            name: fc2,
            cols: 1536
        }
    );
    assert!(err.to_string().contains("1536"), "{err}");
}
