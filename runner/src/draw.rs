//! Pictures for people: depth frames and output maps as colour images, grasp
//! rectangles drawn over them, and PNG output.
//!
//! Colour maps are closed-form fits evaluated per pixel, with no tables to
//! load: [turbo] (Google's polynomial fit) for depth, [viridis] (a degree-6
//! fit) for quality and width, and a [cyclic] wheel of constant lightness and
//! chroma in OKLCH for angles.
//!
//! Drawing never panics: grasps that are partly or wholly outside the image are
//! clipped, and grasps with non-finite or absurd coordinates are skipped.

use std::fmt;
use std::path::{Path, PathBuf};

use tfgrasp_core::config::IMAGE_SIZE as MAP_SIDE;
use tfgrasp_core::preprocess::Crop;

use crate::frame::{DepthImage, RgbImage};

/// A grasp to draw, in pixels of the image it is drawn on (not the 224x224
/// network frame): the core's grasp type, whose [`corners`](DrawGrasp::corners)
/// are the reference's grasp-to-rectangle rule.
pub type DrawGrasp = tfgrasp_core::Grasp;

/// Colour of pixels without a valid depth or value.
pub const MISSING_COLOUR: [u8; 3] = [0, 0, 0];
/// Colour of the jaw edges: the two rectangle sides across the closing line,
/// where the fingers sit.
pub const JAW_COLOUR: [u8; 3] = [255, 0, 255];
/// Colour of the opening edges: the two sides along the closing line.
pub const OPENING_COLOUR: [u8; 3] = [255, 255, 255];
/// Colour of the best grasp's centre mark.
pub const BEST_CENTRE_COLOUR: [u8; 3] = [255, 255, 0];

/// Line widths in pixels: other grasps, the best grasp, and the dark outline
/// under each for contrast on light and dark backgrounds.
const LINE: f32 = 2.0;
const BEST_LINE: f32 = 3.0;
const OUTLINE: f32 = 2.0;
/// Coordinates beyond this many pixels from the image are not drawn.
const MAX_COORD: f32 = 1.0e6;

/// How values become colours in [`map_png`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ColourMap {
    /// Viridis from `lo` (dark blue) to `hi` (yellow), clamped outside.
    Viridis {
        /// Value shown darkest.
        lo: f32,
        /// Value shown brightest.
        hi: f32,
    },
    /// Turbo from `lo` (dark blue) to `hi` (dark red), clamped outside.
    Turbo {
        /// Value shown blue.
        lo: f32,
        /// Value shown red.
        hi: f32,
    },
    /// A cyclic wheel: `start` and `start + period` get the same colour.
    Cyclic {
        /// Value at the wheel's origin.
        start: f32,
        /// Values this far apart get the same colour.
        period: f32,
    },
}

impl ColourMap {
    /// Grasp quality, 0 to 1.
    pub const QUALITY: Self = Self::Viridis { lo: 0.0, hi: 1.0 };
    /// Grasp angle in radians, cyclic with period π (a grasp at −π/2 is the
    /// grasp at π/2).
    pub const ANGLE: Self = Self::Cyclic {
        start: -std::f32::consts::FRAC_PI_2,
        period: std::f32::consts::PI,
    };

    /// Viridis over the finite range of `values` (0 to 1 if there is none).
    pub fn viridis_fit(values: &[f32]) -> Self {
        let (lo, hi) = finite_range(values).unwrap_or((0.0, 1.0));
        Self::Viridis { lo, hi }
    }

    /// The colour of `value`; [`MISSING_COLOUR`] for NaN.
    pub fn colour(&self, value: f32) -> [u8; 3] {
        if value.is_nan() {
            return MISSING_COLOUR;
        }
        match *self {
            Self::Viridis { lo, hi } => viridis(unit(value, lo, hi)),
            Self::Turbo { lo, hi } => turbo(unit(value, lo, hi)),
            Self::Cyclic { start, period } => {
                if !(period.is_finite() && period != 0.0 && value.is_finite()) {
                    return MISSING_COLOUR;
                }
                cyclic((value - start) / period)
            }
        }
    }
}

/// `value` mapped from `[lo, hi]` to `[0, 1]`, clamped; 0.5 for an empty range.
fn unit(value: f32, lo: f32, hi: f32) -> f32 {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return 0.5;
    }
    ((value - lo) / span).clamp(0.0, 1.0)
}

/// Smallest and largest finite value.
fn finite_range(values: &[f32]) -> Option<(f32, f32)> {
    values
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Converts a channel in `[0, 1]` (clamped) to 8 bits.
fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// Turbo at `t` in `[0, 1]` (clamped): Google's polynomial approximation,
/// whose first 3% strays from dark blue to brown and is skipped.
pub fn turbo(t: f32) -> [u8; 3] {
    let x = 0.03 + 0.97 * t.clamp(0.0, 1.0);
    let (x2, x3) = (x * x, x * x * x);
    let (x4, x5) = (x2 * x2, x2 * x3);
    let r = 0.135_721_38 + 4.615_392_6 * x - 42.660_32 * x2 + 132.131_08 * x3 - 152.942_39 * x4
        + 59.286_38 * x5;
    let g = 0.091_402_61 + 2.194_188_4 * x + 4.842_966_6 * x2 - 14.185_033 * x3
        + 4.277_298_6 * x4
        + 2.829_566 * x5;
    let b = 0.106_673_3 + 12.641_946 * x - 60.582_05 * x2 + 110.362_77 * x3 - 89.903_11 * x4
        + 27.348_25 * x5;
    [to_u8(r), to_u8(g), to_u8(b)]
}

/// Viridis at `t` in `[0, 1]` (clamped): a degree-6 polynomial fit.
pub fn viridis(t: f32) -> [u8; 3] {
    const C: [[f32; 3]; 7] = [
        [0.277_727_33, 0.005_407_344_5, 0.334_099_8],
        [0.105_093_04, 1.404_613_5, 1.384_590_2],
        [-0.330_861_83, 0.214_847_56, 0.095_095_16],
        [-4.634_230_6, -5.799_101, -19.332_441],
        [6.228_27, 14.179_933, 56.690_55],
        [4.776_385, -13.745_145, -65.353_03],
        [-5.435_456, 4.645_852_6, 26.312_435],
    ];
    let x = t.clamp(0.0, 1.0);
    let mut rgb = [0.0f32; 3];
    for (ch, out) in rgb.iter_mut().enumerate() {
        *out = C.iter().rev().fold(0.0, |acc, c| acc * x + c[ch]);
    }
    rgb.map(to_u8)
}

/// A cyclic colour wheel at `t` (period 1): hue turns once in OKLCH at
/// constant lightness 0.7 and chroma 0.11, so no angle looks brighter than
/// another and `t` and `t + 1` match.
pub fn cyclic(t: f32) -> [u8; 3] {
    let hue = t.rem_euclid(1.0) * std::f32::consts::TAU;
    let (l, c) = (0.7f32, 0.11f32);
    let (a, b) = (c * hue.cos(), c * hue.sin());
    // OKLab to linear sRGB (Björn Ottosson's matrices).
    let l_ = (l + 0.396_337_78 * a + 0.215_803_76 * b).powi(3);
    let m_ = (l - 0.105_561_346 * a - 0.063_854_17 * b).powi(3);
    let s_ = (l - 0.089_484_18 * a - 1.291_485_5 * b).powi(3);
    let rgb = [
        4.076_741_7 * l_ - 3.307_711_6 * m_ + 0.230_969_94 * s_,
        -1.268_438 * l_ + 2.609_757_4 * m_ - 0.341_319_4 * s_,
        -0.004_196_086_3 * l_ - 0.703_418_6 * m_ + 1.707_614_7 * s_,
    ];
    rgb.map(|v| to_u8(srgb_encode(v)))
}

/// Linear light to the sRGB transfer curve.
fn srgb_encode(v: f32) -> f32 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// The depth frame in turbo, near in red and far in blue, relative to the
/// surface the objects stand on: the plane of the farthest surface under the
/// valid depths inside `window` (the 224x224 network window; the whole frame for
/// `None`; see [`Plane::fit_surface`]) is subtracted, so a tilted table is one colour and what stands on it
/// stands out, even when the frame's background is metres deep. The colours
/// span the 0.5th to 99.5th percentile of what is left inside the window, so a
/// few outliers do not wash it out; values outside that span are clamped.
/// Missing pixels are [`MISSING_COLOUR`].
pub fn colourise_depth(depth: &DepthImage, window: Option<Crop>) -> RgbImage {
    let (rows, cols) = match window {
        Some(c) => (
            c.top..c.top.saturating_add(MAP_SIDE),
            c.left..c.left.saturating_add(MAP_SIDE),
        ),
        None => (0..depth.height, 0..depth.width),
    };
    let inside: Vec<(usize, usize, f32)> = rows
        .flat_map(|r| cols.clone().map(move |c| (r, c)))
        .filter_map(|(r, c)| depth.get(r, c).map(|d| (r, c, d)))
        .filter(|(_, _, d)| d.is_finite())
        .collect();
    let plane = Plane::fit_surface(&inside);
    let mut residuals: Vec<f32> = inside.iter().map(|&(r, c, d)| d - plane.at(r, c)).collect();
    let (near, far) = percentile_range(&mut residuals, 0.005, 0.995);
    let mut img = RgbImage::new(depth.width, depth.height);
    let width = depth.width.max(1);
    for (i, (px, &d)) in img.data.chunks_exact_mut(3).zip(&depth.metres).enumerate() {
        let colour = if d.is_finite() {
            turbo(1.0 - unit(d - plane.at(i / width, i % width), near, far))
        } else {
            MISSING_COLOUR
        };
        px.copy_from_slice(&colour);
    }
    img
}

/// A depth plane over pixels, `d = offset + row_slope * row + col_slope * col`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Plane {
    offset: f64,
    row_slope: f64,
    col_slope: f64,
}

impl Plane {
    /// The least-squares plane through `(row, col, depth)` samples; a flat plane
    /// at their mean if they do not fix one (fewer than three, or all on a line),
    /// and depth 0 if there are none.
    fn fit(samples: &[(usize, usize, f32)]) -> Self {
        let n = samples.len().max(1) as f64;
        let mean = |f: fn(&(usize, usize, f32)) -> f64| samples.iter().map(f).sum::<f64>() / n;
        // Centred coordinates keep the normal equations well conditioned.
        let (mr, mc, md) = (
            mean(|s| s.0 as f64),
            mean(|s| s.1 as f64),
            mean(|s| f64::from(s.2)),
        );
        let (mut rr, mut cc, mut rc, mut rd, mut cd) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for &(r, c, d) in samples {
            let (r, c, d) = (r as f64 - mr, c as f64 - mc, f64::from(d) - md);
            rr += r * r;
            cc += c * c;
            rc += r * c;
            rd += r * d;
            cd += c * d;
        }
        let det = rr * cc - rc * rc;
        let (row_slope, col_slope) = if det > 1e-9 * (rr * cc).max(1.0) {
            ((rd * cc - cd * rc) / det, (cd * rr - rd * rc) / det)
        } else {
            (0.0, 0.0)
        };
        Self {
            offset: md - row_slope * mr - col_slope * mc,
            row_slope,
            col_slope,
        }
    }

    /// The plane of the farthest surface under `samples` (a table below objects): a
    /// least-squares fit, refitted twice to the samples at or beyond the median
    /// distance from it, so that objects, which stand nearer, stop pulling it.
    fn fit_surface(samples: &[(usize, usize, f32)]) -> Self {
        let mut plane = Self::fit(samples);
        let mut kept = samples.to_vec();
        for _ in 0..2 {
            let mut residuals: Vec<f32> =
                kept.iter().map(|&(r, c, d)| d - plane.at(r, c)).collect();
            let Some(mid) = residuals.len().checked_sub(1).map(|last| last / 2) else {
                break;
            };
            let median = *residuals.select_nth_unstable_by(mid, f32::total_cmp).1;
            kept.retain(|&(r, c, d)| d - plane.at(r, c) >= median);
            plane = Self::fit(&kept);
        }
        plane
    }

    /// The plane's depth at `(row, col)`.
    fn at(&self, row: usize, col: usize) -> f32 {
        (self.offset + self.row_slope * row as f64 + self.col_slope * col as f64) as f32
    }
}

/// The `lo` and `hi` quantiles of `values` (reordered in place); `(0, 1)` when
/// empty.
fn percentile_range(values: &mut [f32], lo: f32, hi: f32) -> (f32, f32) {
    if values.is_empty() {
        return (0.0, 1.0);
    }
    let last = values.len() - 1;
    let mut quantile = |q: f32| {
        let k = ((last as f32 * q).round() as usize).min(last);
        *values.select_nth_unstable_by(k, f32::total_cmp).1
    };
    let low = quantile(lo);
    let high = quantile(hi);
    (low, high)
}

/// An output map (row-major, `width * height` values) as a colour image.
///
/// # Panics
/// If `values.len() != width * height`.
pub fn map_png(values: &[f32], width: usize, height: usize, map: ColourMap) -> RgbImage {
    assert_eq!(
        values.len(),
        width * height,
        "map_png: {} values for a {width}x{height} map",
        values.len()
    );
    let mut img = RgbImage::new(width, height);
    for (px, &v) in img.data.chunks_exact_mut(3).zip(values) {
        px.copy_from_slice(&map.colour(v));
    }
    img
}

/// Draws each grasp's rectangle: jaw edges in [`JAW_COLOUR`], opening edges in
/// [`OPENING_COLOUR`], anti-aliased over a dark outline. The best grasp
/// (highest quality, the first of equals) is drawn last, thicker, with a
/// [`BEST_CENTRE_COLOUR`] dot at its centre.
pub fn draw_grasps(img: &mut RgbImage, grasps: &[DrawGrasp]) {
    let best = grasps
        .iter()
        .enumerate()
        .filter(|(_, g)| !g.quality.is_nan())
        .fold(None, |best: Option<(usize, f32)>, (i, g)| match best {
            Some((_, q)) if q >= g.quality => best,
            _ => Some((i, g.quality)),
        })
        .map(|(i, _)| i);
    for (i, g) in grasps.iter().enumerate() {
        if Some(i) != best {
            draw_one(img, g, LINE);
        }
    }
    if let Some(g) = best.and_then(|i| grasps.get(i)) {
        draw_one(img, g, BEST_LINE);
        let centre = [g.row, g.col];
        if centre.iter().all(|v| v.is_finite() && v.abs() < MAX_COORD) {
            stroke(img, centre, centre, BEST_LINE + 2.0 * OUTLINE, [0; 3], 0.7);
            stroke(
                img,
                centre,
                centre,
                BEST_LINE + 1.0,
                BEST_CENTRE_COLOUR,
                1.0,
            );
        }
    }
}

/// Draws one grasp rectangle with lines `width` pixels wide.
fn draw_one(img: &mut RgbImage, grasp: &DrawGrasp, width: f32) {
    let corners = grasp.corners();
    if !corners
        .iter()
        .flatten()
        .all(|v| v.is_finite() && v.abs() < MAX_COORD)
    {
        return;
    }
    // corners[0]→[1] and [2]→[3] run along the closing line (the opening);
    // [1]→[2] and [3]→[0] cross it at the two ends (the jaws).
    let edges = [
        (corners[0], corners[1], OPENING_COLOUR),
        (corners[2], corners[3], OPENING_COLOUR),
        (corners[1], corners[2], JAW_COLOUR),
        (corners[3], corners[0], JAW_COLOUR),
    ];
    for &(a, b, _) in &edges {
        stroke(img, a, b, width + 2.0 * OUTLINE, [0; 3], 0.6);
    }
    for &(a, b, colour) in &edges {
        stroke(img, a, b, width, colour, 1.0);
    }
}

/// Blends an anti-aliased segment from `a` to `b` (`(row, col)`, pixel centres
/// at integer coordinates) of `width` pixels with round caps, clipped to the
/// image.
fn stroke(img: &mut RgbImage, a: [f32; 2], b: [f32; 2], width: f32, colour: [u8; 3], alpha: f32) {
    let (w, h) = (img.width, img.height);
    if w == 0 || h == 0 || img.data.len() < w * h * 3 {
        return;
    }
    let reach = width / 2.0 + 1.0;
    let lo = |p: f32, q: f32| (p.min(q) - reach).floor();
    let hi = |p: f32, q: f32| (p.max(q) + reach).ceil();
    let (r0, r1) = (lo(a[0], b[0]).max(0.0), hi(a[0], b[0]).min(h as f32 - 1.0));
    let (c0, c1) = (lo(a[1], b[1]).max(0.0), hi(a[1], b[1]).min(w as f32 - 1.0));
    if !(r0 <= r1 && c0 <= c1) {
        return;
    }
    let (dr, dc) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dr * dr + dc * dc;
    for row in r0 as usize..=r1 as usize {
        for col in c0 as usize..=c1 as usize {
            let (pr, pc) = (row as f32 - a[0], col as f32 - a[1]);
            let t = if len2 > 0.0 {
                ((pr * dr + pc * dc) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (er, ec) = (pr - t * dr, pc - t * dc);
            let dist = (er * er + ec * ec).sqrt();
            let coverage = (width / 2.0 + 0.5 - dist).clamp(0.0, 1.0) * alpha;
            if coverage > 0.0 {
                let i = (row * w + col) * 3;
                for (dst, &src) in img.data[i..i + 3].iter_mut().zip(&colour) {
                    let mixed = f32::from(*dst) * (1.0 - coverage) + f32::from(src) * coverage;
                    *dst = (mixed + 0.5) as u8;
                }
            }
        }
    }
}

/// Why an image could not be saved.
#[derive(Debug)]
pub enum SaveError {
    /// The image's data does not hold `width * height` RGB pixels, or a side
    /// does not fit a PNG.
    InvalidImage {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
        /// Bytes of data.
        bytes: usize,
    },
    /// Encoding or writing failed.
    Write {
        /// The file.
        path: PathBuf,
        /// What the encoder or the operating system said.
        source: image::ImageError,
    },
}

impl fmt::Display for SaveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidImage {
                width,
                height,
                bytes,
            } => write!(
                f,
                "cannot save a {width}x{height} RGB image from {bytes} bytes"
            ),
            Self::Write { path, source } => {
                write!(f, "cannot write {}: {source}", path.display())
            }
        }
    }
}

impl std::error::Error for SaveError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Write { source, .. } => Some(source),
            Self::InvalidImage { .. } => None,
        }
    }
}

/// Writes the image as an RGB8 PNG.
pub fn save_png(img: &RgbImage, path: &Path) -> Result<(), SaveError> {
    let invalid = || SaveError::InvalidImage {
        width: img.width,
        height: img.height,
        bytes: img.data.len(),
    };
    let (Ok(w), Ok(h)) = (u32::try_from(img.width), u32::try_from(img.height)) else {
        return Err(invalid());
    };
    if img
        .width
        .checked_mul(img.height)
        .and_then(|n| n.checked_mul(3))
        != Some(img.data.len())
    {
        return Err(invalid());
    }
    image::save_buffer_with_format(
        path,
        &img.data,
        w,
        h,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|source| SaveError::Write {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grasp(row: f32, col: f32, angle: f32, length: f32, quality: f32) -> DrawGrasp {
        DrawGrasp {
            row,
            col,
            angle,
            length,
            jaw: length / 2.0,
            quality,
        }
    }

    #[test]
    fn colour_maps_hit_their_endpoints() {
        assert_eq!(viridis(0.0), [71, 1, 85]);
        assert_eq!(viridis(1.0), [252, 231, 33]);
        let [r, g, b] = turbo(0.0);
        assert!(b > r && b > g, "turbo low end is blue-ish: {:?}", [r, g, b]);
        let [r, g, b] = turbo(1.0);
        assert!(
            r > 100 && g < 30 && b < 30,
            "turbo high end is red: {:?}",
            [r, g, b]
        );
        assert_eq!(ColourMap::QUALITY.colour(f32::NAN), MISSING_COLOUR);
        assert_eq!(ColourMap::QUALITY.colour(7.0), viridis(1.0));
    }

    #[test]
    fn angle_map_is_cyclic_with_period_pi() {
        let a = ColourMap::ANGLE;
        let half_pi = std::f32::consts::FRAC_PI_2;
        let close = |x: [u8; 3], y: [u8; 3]| x.iter().zip(&y).all(|(p, q)| p.abs_diff(*q) <= 1);
        assert!(close(a.colour(-half_pi), a.colour(half_pi)));
        assert!(close(a.colour(0.3), a.colour(0.3 + std::f32::consts::PI)));
        assert_ne!(a.colour(0.0), a.colour(half_pi));
        // Constant lightness: no hue far brighter than another.
        let luma = |[r, g, b]: [u8; 3]| 0.2126 * r as f32 + 0.7152 * g as f32 + 0.0722 * b as f32;
        let lumas: Vec<f32> = (0..36).map(|k| luma(cyclic(k as f32 / 36.0))).collect();
        let (lo, hi) = finite_range(&lumas).unwrap();
        assert!(hi - lo < 60.0, "luma spread {lo}..{hi}");
    }

    #[test]
    fn depth_colouring_is_near_red_far_blue_missing_black() {
        // A table tilted across the frame (0.50 m to 0.95 m) with a 3 cm box and a hole.
        let (w, h) = (224usize, 224usize);
        let mut metres: Vec<f32> = (0..w * h).map(|i| 0.5 + (i % w) as f32 * 0.002).collect();
        for r in 80..120 {
            for c in 150..200 {
                metres[r * w + c] -= 0.03;
            }
        }
        metres[5] = f32::NAN;
        let depth = DepthImage {
            width: w,
            height: h,
            metres,
        };
        let img = colourise_depth(&depth, None);
        assert_eq!(img.data.len(), w * h * 3);
        assert_eq!(img.get(0, 5), Some(MISSING_COLOUR));
        // The box is red and the table blue, on its near side as on its far side.
        let object = img.get(100, 175).unwrap();
        assert!(
            object[0] > 100 && object[0] > 2 * object[2],
            "object {object:?}"
        );
        for col in [10, 210] {
            let table = img.get(200, col).unwrap();
            assert!(table[2] > table[0], "table at col {col}: {table:?}");
        }
        // All-NaN frames and windows outside the frame do not panic.
        let blank = DepthImage {
            width: 3,
            height: 1,
            metres: vec![f32::NAN; 3],
        };
        assert_eq!(colourise_depth(&blank, None).data, MISSING_COLOUR.repeat(3));
        let far_window = Crop {
            top: usize::MAX - 5,
            left: 1000,
        };
        assert_eq!(
            colourise_depth(&blank, Some(far_window)).data,
            MISSING_COLOUR.repeat(3)
        );
    }

    #[test]
    fn depth_colours_span_the_window_not_the_frame() {
        // A 448x224 frame: a far background (2 m) on the left half, a table at
        // 0.60 m with a 2 cm object on it in the right half, the network window.
        let (w, h) = (448usize, 224usize);
        let mut metres = vec![0.60f32; w * h];
        for r in 0..h {
            for c in 0..w {
                if c < 224 {
                    metres[r * w + c] = 2.0;
                } else if (100..140).contains(&r) && (320..360).contains(&c) {
                    metres[r * w + c] = 0.58;
                }
            }
        }
        let depth = DepthImage {
            width: w,
            height: h,
            metres,
        };
        let distance = |img: &RgbImage| {
            let (a, b) = (img.get(110, 330).unwrap(), img.get(10, 300).unwrap());
            a.iter()
                .zip(&b)
                .map(|(x, y)| (i32::from(*x) - i32::from(*y)).abs())
                .sum::<i32>()
        };
        let whole = colourise_depth(&depth, None);
        let window = colourise_depth(&depth, Some(Crop { top: 0, left: 224 }));
        // Over the whole frame the object and the table get nearly one colour; over
        // the window they are near the two ends of the map, red and blue.
        let (dw, dwin) = (distance(&whole), distance(&window));
        assert!(dwin > 2 * dw.max(10), "window {dwin} vs whole frame {dw}");
        let (object, table) = (window.get(110, 330).unwrap(), window.get(10, 300).unwrap());
        assert!(
            object[0] > 2 * object[2] && table[2] > table[0],
            "{object:?} {table:?}"
        );
    }

    #[test]
    fn plane_fit_recovers_a_tilted_table() {
        let samples: Vec<(usize, usize, f32)> = (0..20)
            .flat_map(|r| (0..30).map(move |c| (r, c)))
            .map(|(r, c)| (r, c, 0.6 + 0.001 * r as f32 - 0.002 * c as f32))
            .collect();
        let p = Plane::fit(&samples);
        assert!((p.at(100, 50) - 0.6).abs() < 1e-5, "{p:?}");
        // One row of samples fixes no row slope: flat across it.
        let line: Vec<_> = (0..30).map(|c| (4usize, c, 0.5f32)).collect();
        assert!((Plane::fit(&line).at(90, 3) - 0.5).abs() < 1e-6);
        assert_eq!(Plane::fit(&[]).at(3, 3), 0.0);
        assert_eq!(Plane::fit_surface(&[]).at(3, 3), 0.0);
    }

    #[test]
    fn surface_fit_ignores_the_objects_on_the_table() {
        // A tilted table with a tall box over a third of it, off centre.
        let table = |r: usize, c: usize| 0.6 + 0.001 * r as f32 + 0.0005 * c as f32;
        let samples: Vec<(usize, usize, f32)> = (0..60)
            .flat_map(|r| (0..60).map(move |c| (r, c)))
            .map(|(r, c)| {
                let on_box = r < 20 && c < 60;
                (r, c, table(r, c) - if on_box { 0.05 } else { 0.0 })
            })
            .collect();
        let p = Plane::fit_surface(&samples);
        for (r, c) in [(50, 10), (59, 59), (0, 0)] {
            assert!((p.at(r, c) - table(r, c)).abs() < 1e-4, "{r},{c}: {p:?}");
        }
        // The plain fit is pulled towards the box.
        assert!((Plane::fit(&samples).at(0, 0) - table(0, 0)).abs() > 1e-3);
    }

    #[test]
    fn grasp_edges_get_their_colours() {
        let mut img = RgbImage::new(100, 100);
        // Angle 0: the closing line is horizontal, from col 30 to col 70 at row
        // 50; the jaws are vertical at cols 30 and 70, 20 px tall.
        draw_grasps(&mut img, &[grasp(50.0, 50.0, 0.0, 40.0, 0.9)]);
        assert_eq!(img.get(50, 30), Some(JAW_COLOUR));
        assert_eq!(img.get(45, 70), Some(JAW_COLOUR));
        assert_eq!(img.get(40, 50), Some(OPENING_COLOUR));
        assert_eq!(img.get(60, 45), Some(OPENING_COLOUR));
        assert_eq!(img.get(50, 50), Some(BEST_CENTRE_COLOUR));
        assert_eq!(img.get(5, 5), Some([0, 0, 0]));
        assert_eq!(img.get(50, 5), Some([0, 0, 0]));
        // Lines are at least 2 px wide.
        assert_eq!(img.get(41, 50), Some(OPENING_COLOUR));
    }

    #[test]
    fn best_grasp_is_drawn_thicker() {
        let mut img = RgbImage::new(200, 100);
        draw_grasps(
            &mut img,
            &[
                grasp(50.0, 50.0, 0.0, 40.0, 0.2),
                grasp(50.0, 150.0, 0.0, 40.0, 0.8),
            ],
        );
        let white_rows = |col: usize| {
            (0..100)
                .filter(|&r| img.get(r, col) == Some(OPENING_COLOUR))
                .count()
        };
        assert!(
            white_rows(150) > white_rows(50),
            "{} vs {}",
            white_rows(150),
            white_rows(50)
        );
        assert_ne!(img.get(50, 50), Some(BEST_CENTRE_COLOUR));
        assert_eq!(img.get(50, 150), Some(BEST_CENTRE_COLOUR));
    }

    #[test]
    fn grasps_outside_or_absurd_do_not_panic() {
        let mut img = RgbImage::new(50, 40);
        let before = img.clone();
        draw_grasps(
            &mut img,
            &[
                grasp(-500.0, -500.0, 0.3, 40.0, 0.5),
                grasp(f32::NAN, 10.0, 0.0, 10.0, 0.9),
                grasp(10.0, 10.0, f32::INFINITY, 10.0, 0.9),
                grasp(1e30, -1e30, 1.0, 1e30, 1.0),
                grasp(20.0, 25.0, 0.0, 0.0, f32::NAN),
            ],
        );
        // The zero-size grasp at (20, 25) is drawn (as a dot); the others are not.
        assert_ne!(img, before);
        assert_eq!(img.get(0, 0), before.get(0, 0));
        // Partly outside: clipped.
        draw_grasps(&mut img, &[grasp(0.0, 49.0, 0.7, 80.0, 0.5)]);
        // Degenerate images.
        draw_grasps(&mut RgbImage::new(0, 0), &[grasp(0.0, 0.0, 0.0, 5.0, 1.0)]);
        let mut broken = RgbImage {
            width: 10,
            height: 10,
            data: vec![0; 7],
        };
        draw_grasps(&mut broken, &[grasp(5.0, 5.0, 0.0, 5.0, 1.0)]);
        draw_grasps(&mut img, &[]);
    }

    #[test]
    fn map_png_and_save_png_round_trip() {
        let values: Vec<f32> = (0..224 * 224).map(|i| (i % 224) as f32 / 223.0).collect();
        let img = map_png(&values, 224, 224, ColourMap::QUALITY);
        assert_eq!(img.get(0, 0), Some(viridis(0.0)));
        assert_eq!(img.get(3, 223), Some(viridis(1.0)));
        let fit = ColourMap::viridis_fit(&[2.0, f32::NAN, 4.0]);
        assert_eq!(fit, ColourMap::Viridis { lo: 2.0, hi: 4.0 });

        let path = crate::frame::test_util::scratch_path("map.png");
        save_png(&img, &path).unwrap();
        let back = crate::frame::load_rgb(&path).unwrap();
        std::fs::remove_file(&path).ok();
        assert_eq!(back, img);

        let bad = RgbImage {
            width: 4,
            height: 4,
            data: vec![0; 5],
        };
        assert!(matches!(
            save_png(&bad, &path),
            Err(SaveError::InvalidImage { .. })
        ));
        let err = save_png(&img, Path::new("/nonexistent/dir/map.png")).unwrap_err();
        assert!(matches!(err, SaveError::Write { .. }));
        assert!(err.to_string().contains("/nonexistent/dir/map.png"));
    }
}
