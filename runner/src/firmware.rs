//! The host side of the microcontroller firmware (`runner/firmware`): the
//! images the flasher writes (model blob, frame), the parsing of the
//! firmware's report.
//!
//! Image layout (the firmware's `image` module reads it): a 64-byte header,
//! a 4-byte magic then little-endian u32 fields, and the payload at offset 64.
//!
//! | image | magic | fields after the magic | payload |
//! |---|---|---|---|
//! | blob  | `TFGB` | payload bytes | the `.tfg` blob |
//! | frame | `TFGF` | version 1, crop top, crop left, f32 count | the prepared input, f32 LE |
//! | frame | `TFGF` | version 2, crop top, crop left, width, height | the depth frame in metres, f32 LE (NaN for holes) |
//!
//! A version-1 frame was prepared on the host; the firmware crops, fills and
//! normalises a version-2 frame itself, as a camera's frame buffer would hand it over.

use std::collections::BTreeMap;

use tfgrasp_core::blob::{
    encode_pairs, Blob, BlobError, DType, PairsError, TensorData, TensorEntry, WriteError,
    PAIRS_MAX_COLS,
};
use tfgrasp_core::config::MAP_PIXELS;
use tfgrasp_core::preprocess::{prepare_depth, prepare_rgb, Crop, DepthFrame, RgbFrame};
use tfgrasp_core::{Grasp, ModelConfig};
use tfgrasp_host::blob::AlignedBlob;

use crate::frame::{DepthImage, RgbImage};
use crate::pipeline::{crop_for, DetectError, DetectOptions};

/// Bytes of an image header.
pub const HEADER: usize = 64;
/// Version of the frame image that holds a prepared input.
pub const PREPARED_FRAME_VERSION: u32 = 1;
/// Version of the frame image that holds a whole depth frame.
pub const DEPTH_FRAME_VERSION: u32 = 2;

fn header(magic: &[u8; 4], fields: &[u32]) -> Vec<u8> {
    let mut out = vec![0u8; HEADER];
    out[..4].copy_from_slice(magic);
    for (i, f) in fields.iter().enumerate() {
        out[4 + 4 * i..8 + 4 * i].copy_from_slice(&f.to_le_bytes());
    }
    out
}

/// Why [`paired_blob`] could not rewrite a blob.
#[derive(Debug, thiserror::Error)]
pub enum PairedBlobError {
    /// The blob does not parse.
    #[error("{0}")]
    Blob(BlobError),
    /// A tensor's table entry is malformed or out of bounds.
    #[error("tensor {0}: malformed or out-of-bounds table entry")]
    Entry(usize),
    /// An int8 matrix cannot be paired.
    #[error("tensor {index}: {error}")]
    Pairs {
        /// Position in the table.
        index: usize,
        /// Why.
        error: PairsError,
    },
    /// The rewritten blob does not encode.
    #[error("{0}")]
    Write(WriteError),
}

/// `blob` with every int8 matrix whose rows pairs can hold (even, at most
/// [`PAIRS_MAX_COLS`]) stored as [`DType::I8Pairs`], the layout the
/// Cortex-M DSP kernel multiplies in 17 instructions per 24 multiply-adds
/// instead of 18; the same values, so the same bits from every kernel.
/// Other tensors, the header and the order are unchanged.
pub fn paired_blob(blob: &[u8]) -> Result<AlignedBlob, PairedBlobError> {
    let aligned = AlignedBlob::from_bytes(blob);
    let parsed = Blob::parse(aligned.as_bytes()).map_err(PairedBlobError::Blob)?;
    let mut reader = parsed.tensors();
    let mut tensors: Vec<(TensorEntry, &[u8])> = Vec::new();
    while let Some(next) = reader.next_tensor() {
        tensors.push(next.map_err(|_| PairedBlobError::Entry(tensors.len()))?);
    }
    // The paired bytes of each tensor that pairs can hold (`None` for the others).
    let paired = tensors
        .iter()
        .enumerate()
        .map(|(index, (entry, bytes))| {
            let cols = entry.shape[1] as usize;
            if entry.dtype != DType::I8 || !cols.is_multiple_of(2) || cols > PAIRS_MAX_COLS {
                return Ok(None);
            }
            let mut out = vec![0u8; bytes.len()];
            encode_pairs(bytemuck::cast_slice(bytes), cols, &mut out)
                .map_err(|error| PairedBlobError::Pairs { index, error })?;
            Ok(Some(out))
        })
        .collect::<Result<Vec<_>, PairedBlobError>>()?;
    let data = tensors
        .iter()
        .zip(&paired)
        .enumerate()
        .map(|(index, ((entry, bytes), paired))| {
            let misaligned = |_| PairedBlobError::Entry(index);
            let data = match (entry.dtype, paired) {
                (_, Some(paired)) => TensorData::I8Pairs(paired),
                (DType::I8, None) => TensorData::I8(bytemuck::cast_slice(bytes)),
                (DType::I8Pairs, None) => TensorData::I8Pairs(bytes),
                (DType::F16, None) => {
                    TensorData::F16(bytemuck::try_cast_slice(bytes).map_err(misaligned)?)
                }
                (DType::F32, None) => {
                    TensorData::F32(bytemuck::try_cast_slice(bytes).map_err(misaligned)?)
                }
            };
            Ok((entry.shape, data))
        })
        .collect::<Result<Vec<_>, PairedBlobError>>()?;
    AlignedBlob::encode_views(parsed.header(), &data).map_err(PairedBlobError::Write)
}

/// The blob image: header and blob.
pub fn blob_image(blob: &[u8]) -> Vec<u8> {
    let mut out = header(b"TFGB", &[blob.len() as u32]);
    out.extend_from_slice(blob);
    out
}

/// The frame image of a prepared input: header (crop corner, value count)
/// and the input values.
pub fn frame_image(crop: Crop, input: &[f32]) -> Vec<u8> {
    let fields = [
        PREPARED_FRAME_VERSION,
        crop.top as u32,
        crop.left as u32,
        input.len() as u32,
    ];
    with_values(header(b"TFGF", &fields), input)
}

/// The frame image of a whole depth frame, for the firmware to prepare:
/// header (crop corner, frame size) and the depths in metres.
pub fn depth_frame_image(crop: Crop, depth: &DepthImage) -> Vec<u8> {
    let fields = [
        DEPTH_FRAME_VERSION,
        crop.top as u32,
        crop.left as u32,
        depth.width as u32,
        depth.height as u32,
    ];
    with_values(header(b"TFGF", &fields), &depth.metres)
}

fn with_values(mut out: Vec<u8>, values: &[f32]) -> Vec<u8> {
    out.reserve(4 * values.len());
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// The network input `tfgrasp detect` builds for this frame: the same crop
/// rule and the same core preprocessing, channels `[depth, r, g, b]` as the
/// model of `config` takes them (`in_chans` 1, 3 or 4, depth normalised by its
/// `depth_norm`).
pub fn prepared_input(
    config: &ModelConfig,
    depth: &DepthImage,
    rgb: Option<&RgbImage>,
    opts: &DetectOptions,
) -> Result<(Crop, Vec<f32>), DetectError> {
    let in_chans = config.in_chans;
    let crop = crop_for(depth, opts)?;
    let mut input = vec![0f32; usize::from(in_chans) * MAP_PIXELS];
    if in_chans != 3 {
        let frame = DepthFrame::Metres {
            data: &depth.metres,
            width: depth.width,
            height: depth.height,
        };
        prepare_depth(&frame, crop, config.depth_norm, &mut input[..MAP_PIXELS])
            .map_err(|e| DetectError::Engine(e.into()))?;
    }
    if in_chans != 1 {
        let rgb = rgb.ok_or(DetectError::Channels {
            model: in_chans,
            rgb_given: false,
        })?;
        rgb.check_matches(depth)?;
        let frame = RgbFrame {
            data: &rgb.data,
            width: rgb.width,
            height: rgb.height,
        };
        let first = usize::from(in_chans) - 3;
        prepare_rgb(&frame, crop, &mut input[first * MAP_PIXELS..])
            .map_err(|e| DetectError::Engine(e.into()))?;
    }
    Ok((crop, input))
}

/// What the firmware reported for one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FirmwareReport {
    /// Grasps in frame pixels, strongest first.
    pub grasps: Vec<Grasp>,
    /// Ticks of each phase, in order (`set_input`, the forward phases, `detect`).
    pub phases: Vec<(String, u64)>,
    /// Ticks of the calibration loop and the instructions it runs.
    pub calibration: (u64, u64),
    /// `memory` fields: arena, stack, image, blob, ram, frame (bytes).
    pub memory: BTreeMap<String, u64>,
    /// The matrix kernels the firmware ran.
    pub kernels: String,
}

impl FirmwareReport {
    /// Instructions of `ticks` SysTick ticks, by the calibration loop's ratio
    /// (rounded to whole instructions per tick: QEMU's icount makes it exact).
    pub fn instructions(&self, ticks: u64) -> u64 {
        let (t, i) = self.calibration;
        let per_tick = (i as f64 / t.max(1) as f64).round() as u64;
        ticks * per_tick
    }

    /// Instructions of the whole frame: every phase.
    pub fn frame_instructions(&self) -> u64 {
        self.instructions(self.phases.iter().map(|(_, t)| t).sum())
    }
}

/// Parses the firmware's semihosting output (see `runner/firmware/src/main.rs`).
pub fn parse_report(text: &str) -> Result<FirmwareReport, String> {
    let mut report = FirmwareReport::default();
    let mut done = false;
    let number = |s: &str| s.parse::<u64>().map_err(|_| format!("not a number: {s:?}"));
    for line in text.lines() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("error") => return Err(format!("firmware: {}", &line[6..])),
            Some("calibration") => {
                let t = number(words.next().unwrap_or(""))?;
                let i = number(words.next().unwrap_or(""))?;
                report.calibration = (t, i);
            }
            Some("kernels") => report.kernels = words.next().unwrap_or("").to_string(),
            Some("phase") => {
                let name = words.next().ok_or("phase without a name")?.to_string();
                report
                    .phases
                    .push((name, number(words.next().unwrap_or(""))?));
            }
            Some("grasp") => {
                let mut f = [0f32; 6];
                for v in &mut f {
                    let w = words.next().ok_or("short grasp line")?;
                    let bits = u32::from_str_radix(w, 16).map_err(|_| format!("bad bits {w:?}"))?;
                    *v = f32::from_bits(bits);
                }
                report.grasps.push(Grasp {
                    row: f[0],
                    col: f[1],
                    angle: f[2],
                    length: f[3],
                    jaw: f[4],
                    quality: f[5],
                });
            }
            Some("memory") => {
                for kv in words {
                    let (k, v) = kv.split_once('=').ok_or("memory field without =")?;
                    report.memory.insert(k.to_string(), number(v)?);
                }
            }
            Some("done") => done = true,
            _ => {}
        }
    }
    if !done {
        return Err("the firmware did not finish (no `done` line)".into());
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_carry_their_headers() {
        let b = blob_image(&[1, 2, 3]);
        assert_eq!(&b[..4], b"TFGB");
        assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), 3);
        assert_eq!(&b[HEADER..], &[1, 2, 3]);
        let f = frame_image(Crop { top: 7, left: 9 }, &[1.5, -2.0]);
        assert_eq!(&f[..4], b"TFGF");
        let field = |i: usize| u32::from_le_bytes(f[4 + 4 * i..8 + 4 * i].try_into().unwrap());
        assert_eq!([field(0), field(1), field(2), field(3)], [1, 7, 9, 2]);
        assert_eq!(f.len(), HEADER + 8);
        assert_eq!(&f[HEADER..HEADER + 4], &1.5f32.to_le_bytes());

        let depth = DepthImage {
            width: 3,
            height: 2,
            metres: vec![0.5, f32::NAN, 0.75, 1.0, 1.25, 1.5],
        };
        let d = depth_frame_image(Crop { top: 1, left: 2 }, &depth);
        let field = |i: usize| u32::from_le_bytes(d[4 + 4 * i..8 + 4 * i].try_into().unwrap());
        assert_eq!(&d[..4], b"TFGF");
        assert_eq!(
            [field(0), field(1), field(2), field(3), field(4)],
            [2, 1, 2, 3, 2]
        );
        assert_eq!(d.len(), HEADER + 6 * 4);
        let at = |i: usize| {
            f32::from_le_bytes(d[HEADER + 4 * i..HEADER + 4 * i + 4].try_into().unwrap())
        };
        assert!(at(1).is_nan());
        assert_eq!(at(5), 1.5);
    }

    #[test]
    fn paired_blobs_hold_the_same_values() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../weights/tfgrasp_c24_d_rotmix.int8.tfg"
        );
        let blob = std::fs::read(path).unwrap();
        let paired = paired_blob(&blob).unwrap();
        assert_eq!(paired.as_bytes().len(), blob.len());
        let plain = AlignedBlob::from_bytes(&blob);
        let (a, b) = (
            Blob::parse(plain.as_bytes()).unwrap(),
            Blob::parse(paired.as_bytes()).unwrap(),
        );
        assert_eq!(a.header(), b.header());
        let (mut ra, mut rb) = (a.tensors(), b.tensors());
        let mut pairs = 0;
        while let Some(ta) = ra.next_tensor() {
            let ((ea, da), (eb, db)) = (ta.unwrap(), rb.next_tensor().unwrap().unwrap());
            assert_eq!(ea.shape, eb.shape);
            let cols = ea.shape[1] as usize;
            if ea.dtype == DType::I8 && cols <= PAIRS_MAX_COLS {
                assert_eq!(eb.dtype, DType::I8Pairs);
                for (p, v) in db.chunks_exact(2).zip(da.chunks_exact(2)) {
                    let lane = i16::from_le_bytes([p[0], p[1]]);
                    assert_eq!(lane, 256 * i16::from(v[1] as i8) + i16::from(v[0] as i8));
                }
                pairs += 1;
            } else {
                assert_eq!((ea.dtype, da), (eb.dtype, db));
            }
        }
        assert!(rb.next_tensor().is_none());
        // Every matrix but the deepest MLPs' second layers (rows of 768).
        assert!(pairs > 50, "{pairs} paired");
        assert!(matches!(
            paired_blob(&blob[..100]),
            Err(PairedBlobError::Blob(
                BlobError::ChecksumMismatch | BlobError::Truncated
            ))
        ));
    }

    #[test]
    fn reports_parse_and_count_instructions() {
        let text =
            "calibration 50000 2000000\nkernels arm-dsp\nphase set_input 10\nphase heads 30\n\
                    grasp 42c80000 3f800000 00000000 3f800000 3f000000 3f400000\n\
                    memory arena=5 stack=6\ndone\n";
        let r = parse_report(text).unwrap();
        assert_eq!(r.frame_instructions(), 40 * 40);
        assert_eq!(r.grasps.len(), 1);
        assert_eq!(r.grasps[0].row, 100.0);
        assert_eq!(r.grasps[0].quality, 0.75);
        assert_eq!(r.memory["stack"], 6);
        assert_eq!(r.kernels, "arm-dsp");
        assert!(parse_report("calibration 1 2\n").is_err());
        assert!(parse_report("error arena too small\n")
            .unwrap_err()
            .contains("arena too small"));
    }
}
