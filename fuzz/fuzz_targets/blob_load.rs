//! Weight-blob loading: any bytes give a typed `BlobError` or a model whose engine
//! runs, never a panic.
//!
//! An input starting with the blob magic is loaded twice from 16-byte aligned
//! memory: as it is, and with its trailing CRC-32 recomputed, so that mutations get
//! past the checksum into the header and table checks. A model that loads is run
//! through an engine (when its plan is small).
//!
//! A valid blob is at least ~250 KiB (embed 8, int8), too big for a seed, so an input
//! starting with [`RECIPE`] instead describes one: precision, input channels, PatchExpand
//! layout and a fixed set of weights for the embed-8 family member. The writer's blob must load,
//! and the engine must run it to grasps.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp_core::blob::{DType, Header, Precision, MAGIC};
use tfgrasp_core::config::MAP_PIXELS;
use tfgrasp_core::network::{tensor_specs, Param};
use tfgrasp_core::points::POINT_COUNT;
use tfgrasp_core::postprocess::PostParams;
use tfgrasp_core::{BlobError, Engine, EngineError, ExpandLayout, Model, ModelConfig, Plane};
use tfgrasp_host::blob::{AlignedBlob, OwnedTensor};

/// Marks an input that describes a blob rather than being one.
const RECIPE: &[u8; 4] = b"GEN\0";
/// Loaded models with a larger plan are not run (an iteration must stay fast).
const MAX_WORKING_BYTES: usize = 4 << 20;

fuzz_target!(|data: &[u8]| {
    if let Some(recipe) = data.strip_prefix(RECIPE) {
        run_recipe(recipe);
        return;
    }
    if !data.starts_with(&MAGIC) {
        // Only the magic check runs; keep it exercised without spending time on it.
        let blob = AlignedBlob::from_bytes(data);
        let err = Model::from_bytes(blob.as_bytes()).unwrap_err();
        assert!(
            matches!(err, BlobError::Truncated | BlobError::BadMagic),
            "{err:?}"
        );
        return;
    }
    let blob = AlignedBlob::from_bytes(data);
    check_load(blob.as_bytes());
    if data.len() >= 16 {
        let mut resealed = data.to_vec();
        let body = resealed.len() - 4;
        let crc = crc32(&resealed[..body]);
        resealed[body..].copy_from_slice(&crc.to_le_bytes());
        let blob = AlignedBlob::from_bytes(&resealed);
        check_load(blob.as_bytes());
    }
});

/// Loads `bytes`; an error must display, a model must run or fail with a typed error.
fn check_load(bytes: &[u8]) {
    match Model::from_bytes(bytes) {
        Err(e) => assert!(!e.to_string().is_empty()),
        Ok(model) => {
            if model.plan().working_bytes() <= MAX_WORKING_BYTES {
                run_engine(&model, 0x5a);
            }
        }
    }
}

/// Builds an engine for `model` (a too-small arena must be refused), runs one frame
/// of a deterministic input and post-processes it.
fn run_engine(model: &Model<'_>, fill: u8) {
    let plan = model.plan();
    let mut arena = vec![0u8; plan.arena_bytes()];
    let short = plan.working_bytes() - 1;
    assert_eq!(
        Engine::new(model, &mut arena[..short]).err(),
        Some(EngineError::ArenaTooSmall {
            needed: plan.arena_bytes(),
            found: short,
        })
    );
    let mut engine = Engine::new(model, &mut arena).expect("arena_bytes is enough");
    assert_eq!(engine.infer(), Err(EngineError::InputIncomplete));
    let chans = model.config().input_channels();
    let input: Vec<f32> = (0..chans * MAP_PIXELS)
        .map(|i| {
            ((i as u32).wrapping_mul(2_654_435_761) >> 24) as f32 / 128.0 - 1.0
                + fill as f32 / 1024.0
        })
        .collect();
    engine
        .set_input(&input)
        .expect("finite input of the right length");
    engine.infer().expect("input is complete");
    let grasps = engine
        .detect::<8>(&PostParams::default())
        .expect("default parameters are valid");
    assert!(grasps.len() <= 8);
    for plane in [Plane::Quality, Plane::Angle, Plane::Width] {
        engine
            .map_value(plane, MAP_PIXELS / 2)
            .expect("output exists");
    }
}

/// A xorshift stream of bytes.
struct Xorshift(u32);

impl Xorshift {
    fn u8(&mut self) -> u8 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 17;
        self.0 ^= self.0 << 5;
        (self.0 >> 24) as u8
    }
}

/// Byte 0 picks the precision (0 f32, 1 f16, 2 int8, 3 int8 stored as pairs), byte 1 the input channels
/// (0 depth, 1 RGB, 2 RGB-D), an optional byte 2 the PatchExpand layout (0 reference,
/// 1 pixel shuffle); the weights (small, finite), int8 scales (positive) and input come
/// from a fixed stream. Only these 36 exact recipes run: each costs a forward pass,
/// and the fuzzer is to spend its time on the parser.
fn run_recipe(recipe: &[u8]) {
    let (p, c, l) = match *recipe {
        [p, c] => (p, c, 0),
        [p, c, l] => (p, c, l),
        _ => return,
    };
    let Some(layout) = ExpandLayout::from_byte(l) else {
        return;
    };
    let (precision, paired) = match p {
        0 => (Precision::F32, false),
        1 => (Precision::F16, false),
        2 => (Precision::Int8, false),
        3 => (Precision::Int8, true),
        _ => return,
    };
    let in_chans = match c {
        0 => 1,
        1 => 3,
        2 => 4,
        _ => return,
    };
    let cfg = ModelConfig::new(in_chans, 8).with_expand_layout(layout);
    let mut bytes = Xorshift(0x9e37_79b9);

    let mut specs = Vec::new();
    tensor_specs(&cfg, precision, |s| specs.push(s));
    let tensors: Vec<([u32; 2], OwnedTensor)> = specs
        .iter()
        .map(|s| {
            let n = s.shape[0] * s.shape[1];
            let data = match (s.dtype, s.name.param) {
                (DType::F32, Param::Scales) => OwnedTensor::F32(
                    (0..n)
                        .map(|_| (1 + bytes.u8() as u32) as f32 / 8192.0)
                        .collect(),
                ),
                (DType::F32, _) => OwnedTensor::F32(
                    (0..n)
                        .map(|_| (bytes.u8() as i8) as f32 / (64.0 * s.shape[1] as f32).sqrt())
                        .collect(),
                ),
                // half::f16 from a small integer (the fuzz crate does not name `half`).
                (DType::F16, _) => OwnedTensor::F16(
                    (0..n)
                        .map(|_| From::from((bytes.u8() % 5) as i8 - 2))
                        .collect(),
                ),
                // Any bytes decode as pairs.
                (DType::I8, _) if paired => {
                    OwnedTensor::I8Pairs((0..n).map(|_| bytes.u8()).collect())
                }
                (DType::I8, _) => OwnedTensor::I8((0..n).map(|_| bytes.u8() as i8).collect()),
                (DType::I8Pairs, _) => unreachable!("tensor_specs names no pairs"),
            };
            ([s.shape[0] as u32, s.shape[1] as u32], data)
        })
        .collect();
    let mut header = Header {
        config: cfg,
        precision,
        activation_scales: Default::default(),
        tensor_count: tensors.len() as u32,
    };
    if precision == Precision::Int8 {
        for _ in 0..POINT_COUNT {
            let s = 0.002 + bytes.u8() as f32 / 1024.0;
            header.activation_scales.push(s).expect("POINT_COUNT fits");
        }
    }
    let blob = AlignedBlob::encode(&header, &tensors).expect("specs are consistent");
    let model = Model::from_bytes(blob.as_bytes()).expect("the writer's blob loads");
    assert_eq!(model.precision(), precision);
    assert_eq!(*model.config(), cfg);
    run_engine(&model, bytes.u8());
}

/// CRC-32 (ISO-HDLC, as zlib's), the blob's checksum.
fn crc32(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    !bytes.iter().fold(!0u32, |c, &b| {
        TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8)
    })
}
