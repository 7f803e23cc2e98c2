//! Cornell grasping dataset: `pcdXXXXcpos.txt` annotations and the reference's loader.

use std::path::Path;

use anyhow::{bail, Context, Result};
use tfgrasp_core::config::{IMAGE_SIZE, MAP_PIXELS};
use tfgrasp_core::preprocess::{prepare_depth, prepare_rgb, Crop, DepthFrame, RgbFrame};
use tfgrasp_core::DepthNorm;

use super::{
    read_depth_tiff, read_rgb_png, AnnotationError, AnnotationErrorKind, GroundTruth, Sample,
    SampleRef,
};
use crate::metric::Rect;

/// Cornell frames are 640x480.
pub const WIDTH: usize = 640;
/// Cornell frames are 640x480.
pub const HEIGHT: usize = 480;

/// One coordinate as the reference reads it: Python `float()`, then `round()` (ties to
/// even). `None` for NaN (the reference drops the rectangle).
fn coordinate(token: &str, line: usize) -> Result<Option<f32>, AnnotationError> {
    let v: f64 = token.parse().map_err(|_| AnnotationError {
        line,
        kind: AnnotationErrorKind::NotANumber(token.chars().take(40).collect()),
    })?;
    if v.is_nan() {
        return Ok(None);
    }
    // Finite as f64 is not enough: values beyond f32's range become infinite.
    let rounded = v.round_ties_even() as f32;
    if !rounded.is_finite() {
        return Err(AnnotationError {
            line,
            kind: AnnotationErrorKind::NotFinite(token.chars().take(40).collect()),
        });
    }
    Ok(Some(rounded))
}

/// Parses a Cornell `pcdXXXXcpos.txt` (or `cneg`) file: four lines of `x y` per rectangle.
///
/// Each coordinate is rounded to the nearest integer (ties to even, as Python's `round`)
/// and the point stored as `(row = y, col = x)`. A rectangle with a NaN coordinate is
/// dropped, as the reference drops it. Whitespace-only lines at the end are ignored.
/// Errors name the 1-based line: a line without exactly two fields, a field that is
/// not a number or is infinite, an empty line inside the file, and a trailing
/// rectangle with fewer than four points.
pub fn parse_annotations(text: &str) -> Result<Vec<Rect>, AnnotationError> {
    let lines: Vec<&str> = text.lines().collect();
    let used = lines
        .iter()
        .rposition(|l| !l.trim().is_empty())
        .map_or(0, |i| i + 1);
    let mut rects = Vec::new();
    let mut points: Vec<Option<[f32; 2]>> = Vec::with_capacity(4);
    for (i, raw) in lines[..used].iter().enumerate() {
        let line = i + 1;
        let fields: Vec<&str> = raw.split_whitespace().collect();
        if fields.is_empty() {
            return Err(AnnotationError {
                line,
                kind: AnnotationErrorKind::EmptyLine,
            });
        }
        if fields.len() != 2 {
            return Err(AnnotationError {
                line,
                kind: AnnotationErrorKind::FieldCount {
                    expected: 2,
                    found: fields.len(),
                },
            });
        }
        let x = coordinate(fields[0], line)?;
        let y = coordinate(fields[1], line)?;
        points.push(match (x, y) {
            (Some(x), Some(y)) => Some([y, x]),
            _ => None,
        });
        if points.len() == 4 {
            let all: Option<Vec<[f32; 2]>> = points.drain(..).collect();
            if let Some(p) = all {
                rects.push([p[0], p[1], p[2], p[3]]);
            }
        }
    }
    if !points.is_empty() {
        return Err(AnnotationError {
            line: used,
            kind: AnnotationErrorKind::IncompleteRectangle {
                points: points.len(),
            },
        });
    }
    Ok(rects)
}

/// The reference's crop centre: the mean of all corner points, truncated towards zero
/// (`np.mean(...).astype(int)`), as `(row, col)`.
pub fn crop_centre(rects: &[Rect]) -> Option<(i64, i64)> {
    if rects.is_empty() {
        return None;
    }
    let n = (rects.len() * 4) as f64;
    let (mut sr, mut sc) = (0.0f64, 0.0f64);
    for p in rects.iter().flatten() {
        sr += p[0] as f64;
        sc += p[1] as f64;
    }
    Some(((sr / n) as i64, (sc / n) as i64))
}

/// Loads a Cornell sample as the reference's loader does (see the crate's reference
/// README): crop around the annotations' centre, depth and/or RGB normalised over the
/// crop, ground truth shifted into the crop.
/// Annotations, crop and shifted ground truth of a sample.
fn annotations_and_crop(sample: &SampleRef) -> Result<(Vec<Rect>, Crop)> {
    let text = std::fs::read_to_string(&sample.annotations).with_context(|| {
        format!(
            "reading Cornell annotations {}",
            sample.annotations.display()
        )
    })?;
    let rects = parse_annotations(&text).with_context(|| {
        format!(
            "parsing Cornell annotations {}",
            sample.annotations.display()
        )
    })?;
    let (centre_row, centre_col) = crop_centre(&rects).with_context(|| {
        format!(
            "{}: no usable rectangle, so no crop centre",
            sample.annotations.display()
        )
    })?;
    let crop = Crop::around(centre_row, centre_col, WIDTH, HEIGHT)
        .map_err(|e| anyhow::anyhow!("{e:?}"))
        .with_context(|| format!("crop for {}", sample.id))?;
    let (top, left) = (crop.top as f32, crop.left as f32);
    let ground_truth = rects
        .iter()
        .map(|r| r.map(|p| [p[0] - top, p[1] - left]))
        .collect();
    Ok((ground_truth, crop))
}

pub(super) fn ground_truth(sample: &SampleRef) -> Result<GroundTruth> {
    let (gt, crop) = annotations_and_crop(sample)?;
    Ok((gt, Some((crop.top, crop.left))))
}

/// Loads a Cornell sample as the reference's loader does (see the crate's reference
/// README): crop around the annotations' centre, depth (by `norm`) and/or RGB
/// normalised over the crop, ground truth shifted into the crop.
pub(super) fn load(sample: &SampleRef, in_chans: usize, norm: DepthNorm) -> Result<Sample> {
    let (ground_truth, crop) = annotations_and_crop(sample)?;
    let mut input = vec![0.0f32; in_chans * MAP_PIXELS];
    let (depth_planes, rgb_planes) = match in_chans {
        1 => input.split_at_mut(MAP_PIXELS),
        3 => input.split_at_mut(0),
        4 => input.split_at_mut(MAP_PIXELS),
        n => bail!("{n} input channels: Cornell samples load as 1 (depth), 3 (RGB) or 4 (RGB-D)"),
    };
    if in_chans != 3 {
        depth_into(&sample.depth, crop, norm, depth_planes)?;
    }
    if in_chans != 1 {
        rgb_into(&sample.rgb, crop, rgb_planes)?;
    }
    Ok(Sample {
        id: sample.id.clone(),
        input,
        ground_truth,
        crop: Some((crop.top, crop.left)),
    })
}

fn depth_into(path: &Path, crop: Crop, norm: DepthNorm, out: &mut [f32]) -> Result<()> {
    let (data, width, height) = read_depth_tiff(path)?;
    if (width, height) != (WIDTH, HEIGHT) {
        bail!(
            "{}: depth is {width}x{height}, a Cornell frame is {WIDTH}x{HEIGHT}",
            path.display()
        );
    }
    let frame = DepthFrame::Metres {
        data: &data,
        width,
        height,
    };
    prepare_depth(&frame, crop, norm, out)
        .map_err(|e| anyhow::anyhow!("{e:?}"))
        .with_context(|| format!("preparing depth {}", path.display()))?;
    Ok(())
}

fn rgb_into(path: &Path, crop: Crop, out: &mut [f32]) -> Result<()> {
    let (data, width, height) = read_rgb_png(path)?;
    if (width, height) != (WIDTH, HEIGHT) {
        bail!(
            "{}: RGB is {width}x{height}, a Cornell frame is {WIDTH}x{HEIGHT}",
            path.display()
        );
    }
    debug_assert_eq!(out.len(), 3 * IMAGE_SIZE * IMAGE_SIZE);
    let frame = RgbFrame {
        data: &data,
        width,
        height,
    };
    prepare_rgb(&frame, crop, out)
        .map_err(|e| anyhow::anyhow!("{e:?}"))
        .with_context(|| format!("preparing RGB {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rounds_half_to_even() {
        let text = "253 319.5 \n309 324\n307 350.5\n251 345.7\n";
        let r = parse_annotations(text).unwrap();
        // (row = y, col = x); 319.5 -> 320 and 350.5 -> 350 (ties to even).
        assert_eq!(
            r,
            vec![[
                [320.0, 253.0],
                [324.0, 309.0],
                [350.0, 307.0],
                [346.0, 251.0]
            ]]
        );
    }

    #[test]
    fn nan_rectangle_dropped() {
        let text = "1 2\n3 4\n5 6\n7 8\nNaN NaN\n1 1\n2 2\nNaN 3\n9 9\n9 9\n9 9\n9 9\n\n\n";
        let r = parse_annotations(text).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r[1][0], [9.0, 9.0]);
    }

    #[test]
    fn errors_name_lines() {
        let e = parse_annotations("1 2\n3 4\n5 6\n7 8\n1 2\n3 4\n").unwrap_err();
        assert_eq!(e.line, 6);
        assert!(matches!(
            e.kind,
            AnnotationErrorKind::IncompleteRectangle { points: 2 }
        ));
        let e = parse_annotations("1 2\n3 x\n").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.to_string().contains("line 2"), "{e}");
        let e = parse_annotations("1 2 3\n").unwrap_err();
        assert!(matches!(
            e.kind,
            AnnotationErrorKind::FieldCount {
                expected: 2,
                found: 3
            }
        ));
        let e = parse_annotations("1 2\n\n3 4\n5 6\n7 8\n").unwrap_err();
        assert_eq!((e.line, e.kind), (2, AnnotationErrorKind::EmptyLine));
        let e = parse_annotations("1 inf\n").unwrap_err();
        assert!(matches!(e.kind, AnnotationErrorKind::NotFinite(_)));
        assert_eq!(parse_annotations("").unwrap(), Vec::<Rect>::new());
    }

    #[test]
    fn centre_truncates() {
        let r = [[[1.0, 1.0], [2.0, 2.0], [2.0, 2.0], [2.0, 2.0]]];
        assert_eq!(crop_centre(&r), Some((1, 1)));
        assert_eq!(crop_centre(&[]), None);
    }
}

#[cfg(test)]
mod range_tests {
    use super::*;

    #[test]
    fn coordinates_beyond_f32_range_are_rejected() {
        // Finite as f64, infinite as f32 (found by the cornell_annotations fuzz target).
        let huge = format!("7{}", "7".repeat(46));
        let e = coordinate(&huge, 3).unwrap_err();
        assert_eq!(e.line, 3);
        assert!(matches!(e.kind, AnnotationErrorKind::NotFinite(_)));
        assert_eq!(coordinate("12.5", 1).unwrap(), Some(12.0));
    }
}
