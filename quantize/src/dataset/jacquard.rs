//! Jacquard dataset: `*_grasps.txt` annotations and the reference's loader.

use anyhow::{bail, Context, Result};
use tfgrasp_core::config::{IMAGE_SIZE, MAP_PIXELS};
use tfgrasp_core::preprocess::normalise_depth;
use tfgrasp_core::{DepthNorm, Grasp};

use super::resize::{resize_f32, resize_rgb8};
use super::{
    read_depth_tiff, read_rgb_png, AnnotationError, AnnotationErrorKind, Sample, SampleRef,
};
use crate::metric::Rect;

/// Side of a Jacquard image.
pub const SIDE: usize = 1024;

/// One annotated Jacquard grasp, as written in the file (image pixels, degrees).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JacquardGrasp {
    /// Centre column.
    pub x: f64,
    /// Centre row.
    pub y: f64,
    /// Angle in degrees, counter-clockwise with y pointing down as Jacquard writes it.
    pub theta: f64,
    /// Opening (length along the closing line).
    pub w: f64,
    /// Jaw size.
    pub h: f64,
}

impl JacquardGrasp {
    /// The reference's reading: centre `(row = y, col = x)`, angle `-theta` in radians,
    /// length `w`, jaw size `h`.
    pub fn to_grasp(&self) -> Grasp {
        Grasp {
            row: self.y as f32,
            col: self.x as f32,
            angle: (-self.theta / 180.0 * core::f64::consts::PI) as f32,
            length: self.w as f32,
            jaw: self.h as f32,
            quality: 1.0,
        }
    }

    /// Its rectangle in the 224 network frame, as the reference's loader leaves it:
    /// [`Grasp::corners`]'s rule (the reference's `Grasp.as_gr`) on the file's values,
    /// scaled by `224 / 1024`, then **truncated towards zero**.
    ///
    /// The truncation is not in the reference README: the reference's `get_gtbb` calls
    /// `rotate(0, ..)` and `zoom(1.0, ..)` on the rectangles, and both end in
    /// `.astype(np.int)`. Without it 10 of 23 top-1 IoUs differ from the reference's;
    /// with it all 23 agree (see `tests/dataset_metric.rs`).
    ///
    /// Computed in `f64`, as numpy computes it from Python floats; the same formula as
    /// [`Grasp::corners`] (a test checks they agree), which is `f32`.
    pub fn rectangle(&self) -> Rect {
        let scale = IMAGE_SIZE as f64 / SIDE as f64;
        self.rectangle_f64()
            .map(|p| [(p[0] * scale).trunc() as f32, (p[1] * scale).trunc() as f32])
    }

    /// The unscaled, untruncated rectangle in 1024x1024 image pixels, `(row, col)`.
    pub fn rectangle_f64(&self) -> [[f64; 2]; 4] {
        let angle = -self.theta / 180.0 * core::f64::consts::PI;
        let (dy, dx) = (angle.sin(), angle.cos());
        let half = self.w / 2.0;
        let (r1, c1) = (self.y + half * dy, self.x - half * dx);
        let (r2, c2) = (self.y - half * dy, self.x + half * dx);
        let j = self.h / 2.0;
        [
            [r1 - j * dx, c1 - j * dy],
            [r2 - j * dx, c2 - j * dy],
            [r2 + j * dx, c2 + j * dy],
            [r1 + j * dx, c1 + j * dy],
        ]
    }
}

/// Parses a Jacquard `*_grasps.txt`: one grasp per line, `x;y;theta;w;h`.
///
/// Whitespace around fields and whitespace-only lines at the end are ignored. Errors
/// name the 1-based line: a line without exactly five `;`-separated fields, a field
/// that is not a finite number, an empty line inside the file.
pub fn parse_annotations(text: &str) -> Result<Vec<JacquardGrasp>, AnnotationError> {
    let lines: Vec<&str> = text.lines().collect();
    let used = lines
        .iter()
        .rposition(|l| !l.trim().is_empty())
        .map_or(0, |i| i + 1);
    let mut grasps = Vec::with_capacity(used);
    for (i, raw) in lines[..used].iter().enumerate() {
        let line = i + 1;
        if raw.trim().is_empty() {
            return Err(AnnotationError {
                line,
                kind: AnnotationErrorKind::EmptyLine,
            });
        }
        let fields: Vec<&str> = raw.split(';').map(str::trim).collect();
        if fields.len() != 5 {
            return Err(AnnotationError {
                line,
                kind: AnnotationErrorKind::FieldCount {
                    expected: 5,
                    found: fields.len(),
                },
            });
        }
        let mut v = [0.0f64; 5];
        for (slot, field) in v.iter_mut().zip(&fields) {
            let x: f64 = field.parse().map_err(|_| AnnotationError {
                line,
                kind: AnnotationErrorKind::NotANumber(field.chars().take(40).collect()),
            })?;
            if !x.is_finite() {
                return Err(AnnotationError {
                    line,
                    kind: AnnotationErrorKind::NotFinite(field.chars().take(40).collect()),
                });
            }
            *slot = x;
        }
        grasps.push(JacquardGrasp {
            x: v[0],
            y: v[1],
            theta: v[2],
            w: v[3],
            h: v[4],
        });
    }
    Ok(grasps)
}

/// The ground-truth rectangles of a grasps file, in the 224 network frame.
pub fn rectangles(grasps: &[JacquardGrasp]) -> Vec<Rect> {
    grasps.iter().map(JacquardGrasp::rectangle).collect()
}

/// The depth input. [`DepthNorm::Mean`] is the reference's: `clip(d - mean(d), -1, 1)`
/// over the whole 1024x1024 image, then [`resize_f32`] to 224x224 (scikit-image
/// `resize` defaults). [`DepthNorm::TableSurface`] resizes first and subtracts the
/// table fitted to the 224x224 view, as the trainer normalises its views.
pub fn prepare_depth(
    depth: &[f32],
    width: usize,
    height: usize,
    norm: DepthNorm,
) -> Result<Vec<f32>> {
    match norm {
        DepthNorm::Mean => {
            // numpy's float32 mean; accumulated here in f64 and rounded to f32.
            let mean =
                (depth.iter().map(|&d| d as f64).sum::<f64>() / depth.len().max(1) as f64) as f32;
            let norm: Vec<f32> = depth.iter().map(|&d| (d - mean).clamp(-1.0, 1.0)).collect();
            Ok(resize_f32(&norm, height, width, IMAGE_SIZE, IMAGE_SIZE))
        }
        DepthNorm::TableSurface => {
            let mut plane = resize_f32(depth, height, width, IMAGE_SIZE, IMAGE_SIZE);
            normalise_depth(&mut plane, norm).map_err(|e| anyhow::anyhow!("{e}"))?;
            Ok(plane)
        }
    }
}

/// The reference's RGB input: resized to 224x224 as `uint8` (scikit-image `resize`, then
/// `astype(uint8)`), then `/ 255` minus the mean over all channels, channel-first.
pub fn prepare_rgb(rgb: &[u8], width: usize, height: usize) -> Vec<f32> {
    let small = resize_rgb8(rgb, height, width, IMAGE_SIZE, IMAGE_SIZE);
    let scaled: Vec<f32> = small.iter().map(|&v| v as f32 / 255.0).collect();
    let mean = (scaled.iter().map(|&v| v as f64).sum::<f64>() / scaled.len() as f64) as f32;
    let mut out = vec![0.0f32; 3 * MAP_PIXELS];
    for (i, px) in scaled.chunks_exact(3).enumerate() {
        for ch in 0..3 {
            out[ch * MAP_PIXELS + i] = px[ch] - mean;
        }
    }
    out
}

pub(super) fn ground_truth(sample: &SampleRef) -> Result<Vec<Rect>> {
    let text = std::fs::read_to_string(&sample.annotations).with_context(|| {
        format!(
            "reading Jacquard annotations {}",
            sample.annotations.display()
        )
    })?;
    let grasps = parse_annotations(&text).with_context(|| {
        format!(
            "parsing Jacquard annotations {}",
            sample.annotations.display()
        )
    })?;
    Ok(rectangles(&grasps))
}

pub(super) fn load(sample: &SampleRef, in_chans: usize, norm: DepthNorm) -> Result<Sample> {
    let ground_truth = ground_truth(sample)?;
    if !matches!(in_chans, 1 | 3 | 4) {
        bail!(
            "{in_chans} input channels: Jacquard samples load as 1 (depth), 3 (RGB) or 4 (RGB-D)"
        );
    }
    let mut input = Vec::with_capacity(in_chans * MAP_PIXELS);
    if in_chans != 3 {
        let (data, width, height) = read_depth_tiff(&sample.depth)?;
        if (width, height) != (SIDE, SIDE) {
            bail!(
                "{}: depth is {width}x{height}, a Jacquard image is {SIDE}x{SIDE}",
                sample.depth.display()
            );
        }
        input.extend(prepare_depth(&data, width, height, norm)?);
    }
    if in_chans != 1 {
        let (data, width, height) = read_rgb_png(&sample.rgb)?;
        if (width, height) != (SIDE, SIDE) {
            bail!(
                "{}: RGB is {width}x{height}, a Jacquard image is {SIDE}x{SIDE}",
                sample.rgb.display()
            );
        }
        input.extend(prepare_rgb(&data, width, height));
    }
    Ok(Sample {
        id: sample.id.clone(),
        input,
        ground_truth,
        crop: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lines() {
        let g =
            parse_annotations("470.14815;253.89551;68.2615;25.5;25.6211\r\n1;2;3;4;5\n\n").unwrap();
        assert_eq!(g.len(), 2);
        assert_eq!(g[0].x, 470.14815);
        assert_eq!(g[0].h, 25.6211);
        assert_eq!(
            g[1],
            JacquardGrasp {
                x: 1.0,
                y: 2.0,
                theta: 3.0,
                w: 4.0,
                h: 5.0
            }
        );
    }

    #[test]
    fn errors_name_lines() {
        let e = parse_annotations("1;2;3;4;5\n1;2;3;4\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(matches!(
            e.kind,
            AnnotationErrorKind::FieldCount {
                expected: 5,
                found: 4
            }
        ));
        let e = parse_annotations("1;2;3;4;five\n").unwrap_err();
        assert!(matches!(e.kind, AnnotationErrorKind::NotANumber(ref s) if s == "five"));
        let e = parse_annotations("1;2;nan;4;5\n").unwrap_err();
        assert!(matches!(e.kind, AnnotationErrorKind::NotFinite(_)));
        let e = parse_annotations("1;2;3;4;5\n\n1;2;3;4;5").unwrap_err();
        assert_eq!((e.line, e.kind), (2, AnnotationErrorKind::EmptyLine));
    }

    #[test]
    fn rectangle_follows_the_reference_rule() {
        // theta = 0: horizontal closing line of length w, jaws h tall, centre (y, x).
        let g = JacquardGrasp {
            x: 512.0,
            y: 256.0,
            theta: 0.0,
            w: 100.0,
            h: 40.0,
        };
        let want = [
            [236.0, 462.0],
            [236.0, 562.0],
            [276.0, 562.0],
            [276.0, 462.0],
        ];
        assert_eq!(g.rectangle_f64(), want);
        // Scaled by 224 / 1024 and truncated: 236 * 0.21875 = 51.625 -> 51.
        let s = 224.0f64 / 1024.0;
        let trunc = want.map(|p| [(p[0] * s).trunc() as f32, (p[1] * s).trunc() as f32]);
        assert_eq!(g.rectangle(), trunc);
        assert_eq!(g.rectangle()[0], [51.0, 101.0]);
        // theta = 90 degrees: angle -pi/2, the first edge runs downwards.
        let g = JacquardGrasp { theta: 90.0, ..g };
        let r = g.rectangle_f64();
        assert!(r[1][0] > r[0][0] && (r[1][1] - r[0][1]).abs() < 1e-9);
    }

    #[test]
    fn f64_rectangle_is_the_core_rule() {
        for (i, theta) in [-179.5, -90.0, -33.3, 0.0, 12.5, 68.2615, 90.0, 180.0]
            .iter()
            .enumerate()
        {
            let g = JacquardGrasp {
                x: 470.14815,
                y: 253.89551 + i as f64,
                theta: *theta,
                w: 25.5,
                h: 38.4316,
            };
            let core = g.to_grasp().corners();
            for (p, q) in g.rectangle_f64().iter().zip(core.iter()) {
                assert!(
                    (p[0] - q[0] as f64).abs() < 1e-3 && (p[1] - q[1] as f64).abs() < 1e-3,
                    "{p:?} {q:?}"
                );
            }
        }
    }
}
