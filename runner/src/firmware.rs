//! The host side of the microcontroller firmware (`runner/firmware`): the
//! images the flasher writes (model blob, prepared frame), the parsing of the
//! firmware's report.
//!
//! Image layout (the firmware's `image` module reads it): a 64-byte header,
//! a 4-byte magic then little-endian u32 fields, and the payload at offset 64.
//!
//! | image | magic | fields after the magic | payload |
//! |---|---|---|---|
//! | blob  | `TFGB` | payload bytes | the `.tfg` blob |
//! | frame | `TFGF` | version (1), crop top, crop left, f32 count | the prepared input, f32 LE |

use std::collections::BTreeMap;

use tfgrasp_core::config::MAP_PIXELS;
use tfgrasp_core::preprocess::{prepare_depth, prepare_rgb, Crop, DepthFrame, RgbFrame};
use tfgrasp_core::Grasp;

use crate::frame::{DepthImage, RgbImage};
use crate::pipeline::{crop_for, DetectError, DetectOptions};

/// Bytes of an image header.
pub const HEADER: usize = 64;
/// Version of the frame image.
pub const FRAME_VERSION: u32 = 1;

fn header(magic: &[u8; 4], fields: &[u32]) -> Vec<u8> {
    let mut out = vec![0u8; HEADER];
    out[..4].copy_from_slice(magic);
    for (i, f) in fields.iter().enumerate() {
        out[4 + 4 * i..8 + 4 * i].copy_from_slice(&f.to_le_bytes());
    }
    out
}

/// The blob image: header and blob.
pub fn blob_image(blob: &[u8]) -> Vec<u8> {
    let mut out = header(b"TFGB", &[blob.len() as u32]);
    out.extend_from_slice(blob);
    out
}

/// The frame image: header (crop corner, value count) and the input values.
pub fn frame_image(crop: Crop, input: &[f32]) -> Vec<u8> {
    let mut out = header(
        b"TFGF",
        &[
            FRAME_VERSION,
            crop.top as u32,
            crop.left as u32,
            input.len() as u32,
        ],
    );
    for v in input {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// The network input `tfgrasp detect` builds for this frame: the same crop
/// rule and the same core preprocessing, channels `[depth, r, g, b]` as the
/// model takes them (`in_chans` 1, 3 or 4).
pub fn prepared_input(
    in_chans: u8,
    depth: &DepthImage,
    rgb: Option<&RgbImage>,
    opts: &DetectOptions,
) -> Result<(Crop, Vec<f32>), DetectError> {
    let crop = crop_for(depth, opts)?;
    let mut input = vec![0f32; usize::from(in_chans) * MAP_PIXELS];
    if in_chans != 3 {
        let frame = DepthFrame::Metres {
            data: &depth.metres,
            width: depth.width,
            height: depth.height,
        };
        prepare_depth(&frame, crop, &mut input[..MAP_PIXELS])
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
