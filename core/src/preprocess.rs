//! Turning a camera frame into the network's 224x224 input planes, as the reference does.
//!
//! The reference (the TF-Grasp / GG-CNN Cornell loader) crops a 224x224 window,
//! normalises depth as `clip(d - mean(d), -1, 1)` over the crop and RGB as
//! `x / 255 - mean(x / 255)` over the crop (all three channels together), and feeds the
//! planes channel-first as `[depth, r, g, b]`.
//!
//! The reference's Cornell depth images were inpainted when they were generated from
//! the point clouds (OpenCV Navier–Stokes inpainting), so the loader itself never sees
//! holes. Frames from a live sensor do have them; [`prepare_depth`] fills them before
//! the normalisation (see there for the method).
//!
//! Everything here works in the caller's buffers: no allocation, no scratch plane.

use crate::config::{DepthNorm, IMAGE_SIZE, MAP_PIXELS};
use crate::table::TableSurface;

/// Side of the crop window (the network input side).
const SIDE: usize = IMAGE_SIZE;
/// Half the crop side: the offset from the crop centre to its top-left corner.
const HALF: i64 = (IMAGE_SIZE / 2) as i64;

/// Relaxation sweeps of the harmonic hole fill (after the seeding sweeps).
pub const FILL_RELAX_SWEEPS: usize = 64;
/// Over-relaxation factor of those sweeps (successive over-relaxation, `1 < ω < 2`).
const FILL_OMEGA: f32 = 1.8;
/// The relaxation stops early once no hole moves by more than this (metres, relative
/// above 1 m).
const FILL_TOLERANCE: f32 = 1e-6;

/// Which pixels of the crop are holes: one bit per pixel (bit `c % 32` of word
/// `c / 32` of row `r`), so that the fill visits the holes only.
struct HoleMask([[u32; SIDE / 32]; SIDE]);

impl HoleMask {
    fn set(&mut self, r: usize, c: usize) {
        if let Some(w) = self.0.get_mut(r).and_then(|row| row.get_mut(c / 32)) {
            *w |= 1 << (c % 32);
        }
    }

    /// Calls `f` with each hole's flat index, in raster order or (`reverse`) its
    /// reverse.
    fn for_each(&self, reverse: bool, mut f: impl FnMut(usize)) {
        let words = self.0.as_flattened().iter().enumerate();
        let mut visit = |(w, &bits): (usize, &u32)| {
            let mut bits = bits;
            while bits != 0 {
                let b = if reverse {
                    31 - bits.leading_zeros()
                } else {
                    bits.trailing_zeros()
                };
                bits &= !(1 << b);
                f(w * 32 + b as usize);
            }
        };
        if reverse {
            words.rev().for_each(&mut visit);
        } else {
            words.for_each(&mut visit);
        }
    }
}

/// A depth frame, row-major, `data.len() == width * height`.
#[derive(Clone, Copy, Debug)]
pub enum DepthFrame<'a> {
    /// Depth in metres. NaN, infinite and zero pixels are holes.
    Metres {
        /// Pixels, row-major.
        data: &'a [f32],
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// Depth in millimetres (as most depth cameras deliver it). Zero pixels are holes.
    Millimetres {
        /// Pixels, row-major.
        data: &'a [u16],
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
}

impl DepthFrame<'_> {
    /// Columns of the frame.
    pub fn width(&self) -> usize {
        match *self {
            Self::Metres { width, .. } | Self::Millimetres { width, .. } => width,
        }
    }

    /// Rows of the frame.
    pub fn height(&self) -> usize {
        match *self {
            Self::Metres { height, .. } | Self::Millimetres { height, .. } => height,
        }
    }

    fn data_len(&self) -> usize {
        match *self {
            Self::Metres { data, .. } => data.len(),
            Self::Millimetres { data, .. } => data.len(),
        }
    }

    /// Depth in metres at flat index `i`, or `None` for a hole (or an index past the data).
    #[inline]
    fn metres(&self, i: usize) -> Option<f32> {
        match *self {
            Self::Metres { data, .. } => {
                let d = *data.get(i)?;
                (d.is_finite() && d != 0.0).then_some(d)
            }
            Self::Millimetres { data, .. } => {
                let d = *data.get(i)?;
                (d != 0).then(|| d as f32 / 1000.0)
            }
        }
    }
}

/// An interleaved RGB8 frame, row-major, `data.len() == 3 * width * height`.
#[derive(Clone, Copy, Debug)]
pub struct RgbFrame<'a> {
    /// Pixels as `r, g, b, r, g, b, ...`, row-major.
    pub data: &'a [u8],
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

/// Where the 224x224 network window sits in a frame: its top-left pixel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Crop {
    /// First row of the window.
    pub top: usize,
    /// First column of the window.
    pub left: usize,
}

/// Why a frame could not be turned into network input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum PreprocessError {
    /// The frame is smaller than 224x224.
    FrameTooSmall {
        /// Frame columns.
        width: usize,
        /// Frame rows.
        height: usize,
    },
    /// `width * height` (times the channels) does not fit in `usize`.
    SizeOverflow {
        /// Frame columns.
        width: usize,
        /// Frame rows.
        height: usize,
    },
    /// The pixel slice does not hold `width * height` pixels (times the channels).
    DataLength {
        /// Elements the frame size calls for.
        expected: usize,
        /// Elements the slice holds.
        found: usize,
    },
    /// The crop window does not lie inside the frame.
    CropOutOfBounds {
        /// Crop top row.
        top: usize,
        /// Crop left column.
        left: usize,
        /// Frame columns.
        width: usize,
        /// Frame rows.
        height: usize,
    },
    /// Every pixel of the crop is a hole: there is nothing to fill from.
    NoValidDepth,
    /// A plane given to [`normalise_depth`] holds a NaN or infinite value (at this
    /// flat index).
    NonFiniteDepth(usize),
    /// The output slice has the wrong length.
    OutputLength {
        /// Elements required.
        expected: usize,
        /// Elements the slice holds.
        found: usize,
    },
}

impl core::fmt::Display for PreprocessError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::FrameTooSmall { width, height } => write!(
                f,
                "frame {width}x{height} is smaller than the {SIDE}x{SIDE} network input"
            ),
            Self::SizeOverflow { width, height } => {
                write!(f, "frame size {width}x{height} overflows")
            }
            Self::DataLength { expected, found } => write!(
                f,
                "frame data holds {found} elements, its size calls for {expected}"
            ),
            Self::CropOutOfBounds {
                top,
                left,
                width,
                height,
            } => write!(
                f,
                "{SIDE}x{SIDE} crop at top {top}, left {left} leaves the {width}x{height} frame"
            ),
            Self::NoValidDepth => write!(f, "no valid depth pixel in the crop"),
            Self::NonFiniteDepth(i) => {
                write!(
                    f,
                    "depth plane value {i} is NaN or infinite: fill holes first"
                )
            }
            Self::OutputLength { expected, found } => write!(
                f,
                "output buffer holds {found} elements, {expected} are needed"
            ),
        }
    }
}

/// What [`prepare_depth`] found and did.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct HoleStats {
    /// Hole pixels in the crop that were filled.
    pub filled: usize,
    /// Mean depth of the (filled) crop in metres: what was subtracted.
    pub mean: f32,
}

fn check_size(width: usize, height: usize) -> Result<(), PreprocessError> {
    if width < SIDE || height < SIDE {
        Err(PreprocessError::FrameTooSmall { width, height })
    } else {
        Ok(())
    }
}

fn check_crop(crop: Crop, width: usize, height: usize) -> Result<(), PreprocessError> {
    let fits = |start: usize, len: usize| start.checked_add(SIDE).is_some_and(|end| end <= len);
    if fits(crop.top, height) && fits(crop.left, width) {
        Ok(())
    } else {
        Err(PreprocessError::CropOutOfBounds {
            top: crop.top,
            left: crop.left,
            width,
            height,
        })
    }
}

fn check_data(
    width: usize,
    height: usize,
    channels: usize,
    found: usize,
) -> Result<(), PreprocessError> {
    let expected = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(channels))
        .ok_or(PreprocessError::SizeOverflow { width, height })?;
    if expected != found {
        return Err(PreprocessError::DataLength { expected, found });
    }
    Ok(())
}

fn check_out(expected: usize, found: usize) -> Result<(), PreprocessError> {
    if expected != found {
        Err(PreprocessError::OutputLength { expected, found })
    } else {
        Ok(())
    }
}

impl Crop {
    /// The window centred in a `width` x `height` frame (rounded towards the top-left).
    pub fn centred(width: usize, height: usize) -> Result<Crop, PreprocessError> {
        check_size(width, height)?;
        Ok(Crop {
            top: (height - SIDE) / 2,
            left: (width - SIDE) / 2,
        })
    }

    /// The reference Cornell rule: `left = clamp(centre_col - 112, 0, width - 224)`,
    /// `top = clamp(centre_row - 112, 0, height - 224)`.
    ///
    /// The reference takes the centre as the mean of all ground-truth rectangle corners,
    /// truncated to integers.
    pub fn around(
        centre_row: i64,
        centre_col: i64,
        width: usize,
        height: usize,
    ) -> Result<Crop, PreprocessError> {
        check_size(width, height)?;
        let clamp = |centre: i64, len: usize| -> usize {
            let max = len - SIDE;
            let start = centre.saturating_sub(HALF);
            if start <= 0 {
                0
            } else {
                // `start` is positive here, so it fits a u64; clamp before narrowing.
                let start = start as u64;
                if start >= max as u64 {
                    max
                } else {
                    start as usize
                }
            }
        };
        Ok(Crop {
            top: clamp(centre_row, height),
            left: clamp(centre_col, width),
        })
    }
}

/// Crops `frame` at `crop`, fills its holes and normalises it by `norm`: as the
/// reference does, `clip(d - mean(d over the crop), -1, 1)` with `d` in metres
/// ([`DepthNorm::Mean`]), or `clip(d - table, -1, 1)` with the table's fitted
/// surface ([`DepthNorm::TableSurface`], see [`crate::table`]). `out` receives the
/// 224x224 plane row-major (`out.len() == 224 * 224`).
///
/// Holes are NaN, infinite and zero pixels of a [`DepthFrame::Metres`] frame and zero
/// pixels of a [`DepthFrame::Millimetres`] frame (which is converted to metres first:
/// the normalisation only shifts, so the units decide what the clip does).
///
/// # Hole filling
///
/// The paper's pipeline inpaints depth with OpenCV's Navier–Stokes method before
/// inference. This is an allocation-free stand-in with the same intent, run on the
/// crop only and inside `out`:
///
/// 1. *Seeding*: raster sweeps, alternately forward and backward, give every hole that
///    touches an already known pixel (8-neighbourhood) the mean of its known
///    neighbours, until no hole is left (two sweeps in practice; at most one per ring
///    of distance).
/// 2. *Relaxation*: up to [`FILL_RELAX_SWEEPS`] successive over-relaxation sweeps
///    (Gauss–Seidel, ω = 1.8, in raster order) move every hole towards the
///    mean of its 4-neighbours inside the crop, converging to the harmonic (membrane)
///    interpolation of the surrounding valid depth; holes a few tens of pixels across
///    converge within the sweeps, larger ones keep some of the seeding's shape. The
///    sweeps stop early once no hole moves by more than 1 µm. Valid pixels never
///    change. Cost: at most 64 passes over the holes (a bit mask of them on the stack,
///    6 KiB, finds them).
///
/// The result is deterministic. It is smooth and bounded by the surrounding depth,
/// but it is not OpenCV's inpainting pixel for pixel (which also propagates
/// isophote direction), so filled pixels differ from an OpenCV-inpainted frame.
/// Only pixels inside the crop are used as sources.
///
/// Returns how many pixels were filled and the mean of what was subtracted; an
/// all-hole crop is [`PreprocessError::NoValidDepth`].
pub fn prepare_depth(
    frame: &DepthFrame<'_>,
    crop: Crop,
    norm: DepthNorm,
    out: &mut [f32],
) -> Result<HoleStats, PreprocessError> {
    let (width, height) = (frame.width(), frame.height());
    check_size(width, height)?;
    check_data(width, height, 1, frame.data_len())?;
    check_crop(crop, width, height)?;
    let out = map_plane(out)?;

    // Copy the crop in metres; holes become NaN, the hole marker while filling.
    let mut holes = 0usize;
    let mut mask = HoleMask([[0; SIDE / 32]; SIDE]);
    for (r, row) in out.chunks_exact_mut(SIDE).enumerate() {
        let base = (crop.top + r) * width + crop.left;
        for (c, o) in row.iter_mut().enumerate() {
            *o = match frame.metres(base + c) {
                Some(d) => d,
                None => {
                    holes += 1;
                    mask.set(r, c);
                    f32::NAN
                }
            };
        }
    }
    if holes == MAP_PIXELS {
        return Err(PreprocessError::NoValidDepth);
    }
    if holes > 0 {
        fill_holes(out, &mask);
    }

    // Valid pixels are finite and the filling averages them: no check needed.
    let mean = normalise_finite(out, norm);
    Ok(HoleStats {
        filled: holes,
        mean,
    })
}

/// Normalises a 224x224 depth plane in metres (holes filled) in place by `norm`,
/// the last step of [`prepare_depth`]; returns the mean of what was subtracted.
/// A NaN or infinite value is [`PreprocessError::NonFiniteDepth`].
pub fn normalise_depth(plane: &mut [f32], norm: DepthNorm) -> Result<f32, PreprocessError> {
    let plane = map_plane(plane)?;
    if let Some(i) = plane.iter().position(|v| !v.is_finite()) {
        return Err(PreprocessError::NonFiniteDepth(i));
    }
    Ok(normalise_finite(plane, norm))
}

/// `plane` as a 224x224 map, or [`PreprocessError::OutputLength`].
fn map_plane(plane: &mut [f32]) -> Result<&mut [f32; MAP_PIXELS], PreprocessError> {
    let found = plane.len();
    plane.try_into().map_err(|_| PreprocessError::OutputLength {
        expected: MAP_PIXELS,
        found,
    })
}

/// [`normalise_depth`] of a plane known to be finite.
fn normalise_finite(plane: &mut [f32; MAP_PIXELS], norm: DepthNorm) -> f32 {
    match norm {
        DepthNorm::Mean => subtract_mean(plane),
        DepthNorm::TableSurface => subtract_table(plane),
    }
}

/// `clip(d - mean(d), -1, 1)` in place; returns the mean.
fn subtract_mean(out: &mut [f32]) -> f32 {
    // Mean in f64: exact enough to match numpy's float32 pairwise mean and immune to
    // overflow for any finite f32 input.
    let sum: f64 = out.iter().map(|&d| d as f64).sum();
    let mean = (sum / MAP_PIXELS as f64) as f32;
    for o in out.iter_mut() {
        // Both finite, so the difference is never NaN (it may be ±inf, clipped to ±1).
        *o = (*o - mean).clamp(-1.0, 1.0);
    }
    mean
}

/// `clip(d - table, -1, 1)` in place, the difference taken in f64 as numpy takes
/// it (float32 depth minus a float64 surface); returns the surface's mean.
fn subtract_table(out: &mut [f32; MAP_PIXELS]) -> f32 {
    let table = TableSurface::fit(out);
    let mut sum = 0.0f64;
    for (r, row) in out.chunks_exact_mut(SIDE).enumerate() {
        for (c, o) in row.iter_mut().enumerate() {
            let base = table.at(r, c);
            sum += base;
            // A finite f32 minus a surface fitted to finite f32s: never NaN (an
            // infinite surface from huge depths gives ±inf, clipped to ±1).
            *o = (f64::from(*o) - base).clamp(-1.0, 1.0) as f32;
        }
    }
    (sum / MAP_PIXELS as f64) as f32
}

/// Fills the NaN pixels of the 224x224 crop in `out` (see [`prepare_depth`]),
/// the holes of `mask`, which tells them from valid pixels once they carry values.
/// Both phases visit the holes only, in the order of a sweep over every pixel (valid
/// pixels are never NaN and never change).
fn fill_holes(out: &mut [f32], mask: &HoleMask) {
    let at = |out: &[f32], r: usize, c: usize| out.get(r * SIDE + c).copied();

    // 1. Seeding: mean of the known 8-neighbours, alternating sweep directions.
    // Every sweep fills at least the holes next to a known pixel, so the distance to
    // the nearest valid pixel (< 2 * SIDE) bounds the number of sweeps.
    for sweep in 0..2 * SIDE {
        let mut left = false;
        mask.for_each(sweep % 2 == 1, |i| {
            let (r, c) = (i / SIDE, i % SIDE);
            if !at(out, r, c).is_some_and(f32::is_nan) {
                return;
            }
            let (mut n, mut vals) = (0u32, [0f32; 8]);
            for dr in -1i32..=1 {
                for dc in -1i32..=1 {
                    if dr == 0 && dc == 0 {
                        continue;
                    }
                    let (rr, cc) = (r as i32 + dr, c as i32 + dc);
                    if rr < 0 || cc < 0 || rr >= SIDE as i32 || cc >= SIDE as i32 {
                        continue;
                    }
                    if let Some(v) = at(out, rr as usize, cc as usize).filter(|v| !v.is_nan()) {
                        if let Some(slot) = vals.get_mut(n as usize) {
                            *slot = v;
                            n += 1;
                        }
                    }
                }
            }
            if n > 0 {
                let w = 1.0 / n as f32;
                // Scale before summing so that huge depths cannot overflow.
                let v = vals.iter().take(n as usize).map(|&v| v * w).sum();
                if let Some(o) = out.get_mut(i) {
                    *o = v;
                }
            } else {
                left = true;
            }
        });
        if !left {
            break;
        }
    }

    // 2. Relaxation towards the harmonic fill, holes only, in raster order,
    // until no hole moves by more than FILL_TOLERANCE (relative above 1 m).
    for _ in 0..FILL_RELAX_SWEEPS {
        let mut moved = false;
        mask.for_each(false, |i| {
            let (r, c) = (i / SIDE, i % SIDE);
            let mut n = 0u32;
            let mut vals = [0f32; 4];
            let neighbours = [
                (r.wrapping_sub(1), c),
                (r + 1, c),
                (r, c.wrapping_sub(1)),
                (r, c + 1),
            ];
            for (rr, cc) in neighbours {
                if rr < SIDE && cc < SIDE {
                    if let (Some(v), Some(slot)) = (at(out, rr, cc), vals.get_mut(n as usize)) {
                        *slot = v;
                        n += 1;
                    }
                }
            }
            if let (true, Some(o)) = (n > 0, out.get_mut(r * SIDE + c)) {
                let w = 1.0 / n as f32;
                let mean: f32 = vals.iter().take(n as usize).map(|&v| v * w).sum();
                // Over-relaxed step; near f32::MAX it could overflow, then take the
                // plain (bounded) Gauss–Seidel step instead.
                let v = *o + FILL_OMEGA * (mean - *o);
                let v = if v.is_finite() { v } else { mean };
                moved |= (v - *o).abs() > FILL_TOLERANCE * v.abs().max(1.0);
                *o = v;
            }
        });
        if !moved {
            break;
        }
    }
}

/// Crops `frame` at `crop` and normalises it as the reference does: `x / 255` minus
/// the mean of that over the whole crop (all channels together), written channel-first
/// as `r`, `g`, `b` planes of 224x224 (`out.len() == 3 * 224 * 224`).
pub fn prepare_rgb(
    frame: &RgbFrame<'_>,
    crop: Crop,
    out: &mut [f32],
) -> Result<(), PreprocessError> {
    let (width, height) = (frame.width, frame.height);
    check_size(width, height)?;
    check_data(width, height, 3, frame.data.len())?;
    check_crop(crop, width, height)?;
    check_out(3 * MAP_PIXELS, out.len())?;

    let (planes_r, rest) = out.split_at_mut(MAP_PIXELS);
    let (planes_g, planes_b) = rest.split_at_mut(MAP_PIXELS);
    // The sum of at most 3 * 224 * 224 bytes fits a u32 exactly.
    let mut sum = 0u32;
    for r in 0..SIDE {
        let start = ((crop.top + r) * width + crop.left) * 3;
        let Some(src) = frame.data.get(start..start + 3 * SIDE) else {
            // Unreachable after the checks above; never index out of bounds regardless.
            return Err(PreprocessError::CropOutOfBounds {
                top: crop.top,
                left: crop.left,
                width,
                height,
            });
        };
        let dst = r * SIDE..(r + 1) * SIDE;
        let (Some(dr), Some(dg), Some(db)) = (
            planes_r.get_mut(dst.clone()),
            planes_g.get_mut(dst.clone()),
            planes_b.get_mut(dst),
        ) else {
            return Err(PreprocessError::OutputLength {
                expected: 3 * MAP_PIXELS,
                found: 0,
            });
        };
        for (((px, r), g), b) in src.chunks_exact(3).zip(dr).zip(dg).zip(db) {
            let &[pr, pg, pb] = px else { continue };
            sum += pr as u32 + pg as u32 + pb as u32;
            *r = pr as f32 / 255.0;
            *g = pg as f32 / 255.0;
            *b = pb as f32 / 255.0;
        }
    }
    let mean = (sum as f64 / 255.0 / (3 * MAP_PIXELS) as f64) as f32;
    for o in out.iter_mut() {
        *o -= mean;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;

    #[test]
    fn crop_rules() {
        assert_eq!(
            Crop::centred(640, 480),
            Ok(Crop {
                top: 128,
                left: 208
            })
        );
        assert_eq!(Crop::centred(224, 224), Ok(Crop { top: 0, left: 0 }));
        assert_eq!(
            Crop::centred(223, 480),
            Err(PreprocessError::FrameTooSmall {
                width: 223,
                height: 480
            })
        );
        // The reference's pcd0100: centre (302, 285) -> left 173, top 190.
        assert_eq!(
            Crop::around(302, 285, 640, 480),
            Ok(Crop {
                top: 190,
                left: 173
            })
        );
        // Clamping at both ends, and extreme centres do not overflow.
        assert_eq!(
            Crop::around(10, 5000, 640, 480),
            Ok(Crop { top: 0, left: 416 })
        );
        assert_eq!(
            Crop::around(i64::MAX, i64::MIN, 640, 480),
            Ok(Crop { top: 256, left: 0 })
        );
        assert_eq!(
            Crop::around(i64::MAX, i64::MAX, usize::MAX, usize::MAX),
            Ok(Crop {
                top: i64::MAX as usize - 112,
                left: i64::MAX as usize - 112
            })
        );
        assert!(Crop::around(0, 0, 640, 100).is_err());
    }

    fn ramp(width: usize, height: usize) -> vec::Vec<f32> {
        (0..width * height)
            .map(|i| 0.5 + (i % width) as f32 * 1e-3 + (i / width) as f32 * 2e-3)
            .collect()
    }

    #[test]
    fn depth_without_holes_is_shift_and_clip() {
        let (w, h) = (300, 250);
        let data = ramp(w, h);
        let mut out = vec![0f32; MAP_PIXELS];
        let crop = Crop { top: 10, left: 20 };
        let frame = DepthFrame::Metres {
            data: &data,
            width: w,
            height: h,
        };
        let stats = prepare_depth(&frame, crop, DepthNorm::Mean, &mut out).unwrap();
        assert_eq!(stats.filled, 0);
        let mean: f64 = (0..224)
            .flat_map(|r| (0..224).map(move |c| (r, c)))
            .map(|(r, c)| data[(r + 10) * w + c + 20] as f64)
            .sum::<f64>()
            / MAP_PIXELS as f64;
        assert!((stats.mean as f64 - mean).abs() < 1e-6);
        assert!((out[0] - (data[10 * w + 20] - mean as f32)).abs() < 1e-6);

        // Large offsets clip.
        let far: vec::Vec<f32> = (0..w * h)
            .map(|i| if i % w < 150 { 1.0 } else { 5.0 })
            .collect();
        let frame = DepthFrame::Metres {
            data: &far,
            width: w,
            height: h,
        };
        prepare_depth(&frame, Crop { top: 0, left: 0 }, DepthNorm::Mean, &mut out).unwrap();
        assert_eq!(out[0], -1.0);
        assert_eq!(out[223], 1.0);
    }

    #[test]
    fn millimetres_match_metres() {
        let (w, h) = (224, 224);
        let mm: vec::Vec<u16> = (0..w * h).map(|i| 400 + (i % 97) as u16 * 13).collect();
        let m: vec::Vec<f32> = mm.iter().map(|&v| v as f32 / 1000.0).collect();
        let (mut a, mut b) = (vec![0f32; MAP_PIXELS], vec![0f32; MAP_PIXELS]);
        let crop = Crop { top: 0, left: 0 };
        prepare_depth(
            &DepthFrame::Millimetres {
                data: &mm,
                width: w,
                height: h,
            },
            crop,
            DepthNorm::Mean,
            &mut a,
        )
        .unwrap();
        prepare_depth(
            &DepthFrame::Metres {
                data: &m,
                width: w,
                height: h,
            },
            crop,
            DepthNorm::Mean,
            &mut b,
        )
        .unwrap();
        assert_eq!(a, b);
    }

    /// The fill as it was written before the hole mask: every pixel of each
    /// seeding sweep, every pixel of the holes' bounding box in each relaxation
    /// sweep, holes told by the frame.
    fn fill_by_full_scans(frame: &DepthFrame<'_>, crop: Crop, out: &mut [f32]) {
        let width = frame.width();
        let is_hole = |r: usize, c: usize| {
            frame
                .metres((crop.top + r) * width + crop.left + c)
                .is_none()
        };
        let (mut r0, mut r1, mut c0, mut c1) = (SIDE, 0usize, SIDE, 0usize);
        for (r, row) in out.chunks_exact_mut(SIDE).enumerate() {
            for (c, o) in row.iter_mut().enumerate() {
                *o = frame
                    .metres((crop.top + r) * width + crop.left + c)
                    .unwrap_or(f32::NAN);
                if is_hole(r, c) {
                    (r0, r1, c0, c1) = (r0.min(r), r1.max(r), c0.min(c), c1.max(c));
                }
            }
        }
        for sweep in 0..2 * SIDE {
            let mut left = false;
            for k in 0..MAP_PIXELS {
                let i = if sweep % 2 == 0 {
                    k
                } else {
                    MAP_PIXELS - 1 - k
                };
                let (r, c) = (i / SIDE, i % SIDE);
                if !out[i].is_nan() {
                    continue;
                }
                let mut vals = vec::Vec::new();
                for (dr, dc) in (-1i32..=1).flat_map(|dr| (-1i32..=1).map(move |dc| (dr, dc))) {
                    let (rr, cc) = (r as i32 + dr, c as i32 + dc);
                    if (dr, dc) == (0, 0)
                        || rr < 0
                        || cc < 0
                        || rr >= SIDE as i32
                        || cc >= SIDE as i32
                    {
                        continue;
                    }
                    let v = out[rr as usize * SIDE + cc as usize];
                    if !v.is_nan() {
                        vals.push(v);
                    }
                }
                if vals.is_empty() {
                    left = true;
                } else {
                    let w = 1.0 / vals.len() as f32;
                    out[i] = vals.iter().map(|&v| v * w).sum();
                }
            }
            if !left {
                break;
            }
        }
        for _ in 0..FILL_RELAX_SWEEPS {
            let mut moved = false;
            for r in r0..=r1 {
                for c in c0..=c1 {
                    if !is_hole(r, c) {
                        continue;
                    }
                    let mut vals = vec::Vec::new();
                    for (rr, cc) in [
                        (r.wrapping_sub(1), c),
                        (r + 1, c),
                        (r, c.wrapping_sub(1)),
                        (r, c + 1),
                    ] {
                        if rr < SIDE && cc < SIDE {
                            vals.push(out[rr * SIDE + cc]);
                        }
                    }
                    let o = &mut out[r * SIDE + c];
                    let w = 1.0 / vals.len() as f32;
                    let mean: f32 = vals.iter().map(|&v| v * w).sum();
                    let v = *o + FILL_OMEGA * (mean - *o);
                    let v = if v.is_finite() { v } else { mean };
                    moved |= (v - *o).abs() > FILL_TOLERANCE * v.abs().max(1.0);
                    *o = v;
                }
            }
            if !moved {
                break;
            }
        }
    }

    /// The masked fill gives the full scans' bits: scattered holes, blobs, lines,
    /// holes on the crop's edges and corners, a crop that is mostly holes.
    #[test]
    fn masked_fill_matches_full_scans() {
        let (w, h) = (240, 230);
        let mut seed = 5u32;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed
        };
        for case in 0..4 {
            let mut data = ramp(w, h);
            for (i, d) in data.iter_mut().enumerate() {
                *d += ((i * 7919) % 113) as f32 * 1e-4;
                let hole = match case {
                    0 => next() % 7 == 0,
                    1 => (i / w) % 50 < 12 && (i % w) % 40 < 15,
                    2 => next() % 10 < 9,
                    _ => i / w < 8 || i % w > 225 || next() % 97 == 0,
                };
                if hole {
                    *d = [f32::NAN, 0.0, f32::INFINITY][i % 3];
                }
            }
            let frame = DepthFrame::Metres {
                data: &data,
                width: w,
                height: h,
            };
            let crop = Crop { top: 3, left: 7 };
            let mut want = vec![0f32; MAP_PIXELS];
            fill_by_full_scans(&frame, crop, &mut want);
            let mut got = vec![0f32; MAP_PIXELS];
            let stats = prepare_depth(&frame, crop, DepthNorm::Mean, &mut got).unwrap();
            assert!(stats.filled > 0);
            let sum: f64 = want.iter().map(|&d| d as f64).sum();
            let mean = (sum / MAP_PIXELS as f64) as f32;
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                let w = (w - mean).clamp(-1.0, 1.0);
                assert_eq!(g.to_bits(), w.to_bits(), "case {case} pixel {i}");
            }
        }
    }

    #[test]
    fn holes_are_filled_with_plausible_values() {
        let (w, h) = (256, 240);
        let clean = ramp(w, h);
        let mut data = clean.clone();
        // A NaN blob, an inf line, zeros, and a hole in the crop's corner.
        for r in 60..90 {
            for c in 70..110 {
                data[r * w + c] = f32::NAN;
            }
        }
        for c in 0..w {
            data[150 * w + c] = f32::INFINITY;
        }
        data[200 * w + 30] = 0.0;
        data[200 * w + 31] = f32::NEG_INFINITY;
        data[5 * w + 5] = f32::NAN;
        let crop = Crop { top: 5, left: 5 };
        let mut out = vec![0f32; MAP_PIXELS];
        let frame = DepthFrame::Metres {
            data: &data,
            width: w,
            height: h,
        };
        let stats = prepare_depth(&frame, crop, DepthNorm::Mean, &mut out).unwrap();
        assert_eq!(stats.filled, 30 * 40 + 224 + 2 + 1);
        // The ramp is harmonic, so the fill should nearly reproduce it.
        let mut worst = 0f32;
        for r in 0..224 {
            for c in 0..224 {
                let truth = clean[(r + 5) * w + c + 5] - stats.mean;
                let v = out[r * 224 + c];
                assert!(v.is_finite());
                worst = worst.max((v - truth).abs());
            }
        }
        // The blob's centre is 15 px from valid depth; 64 sweeps get most of the way.
        std::println!("worst fill error {worst} m");
        assert!(worst < 0.02, "worst fill error {worst}");
        // Thin holes are filled almost exactly; at the crop's edge the fill has zero
        // slope across the edge, so it is off by a fraction of the ramp's step there.
        let r = 150 - 5;
        for (c, tol) in [(0usize, 1e-3), (100, 1e-5), (223, 1e-3)] {
            let truth = clean[(r + 5) * w + c + 5] - stats.mean;
            assert!(
                (out[r * 224 + c] - truth).abs() < tol,
                "{c}: {} vs {truth}",
                out[r * 224 + c]
            );
        }

        // Millimetre zeros too.
        let mm: vec::Vec<u16> = (0..224 * 224)
            .map(|i| if i % 7 == 0 { 0 } else { 800 })
            .collect();
        let frame = DepthFrame::Millimetres {
            data: &mm,
            width: 224,
            height: 224,
        };
        let stats =
            prepare_depth(&frame, Crop { top: 0, left: 0 }, DepthNorm::Mean, &mut out).unwrap();
        assert_eq!(stats.filled, (224usize * 224).div_ceil(7));
        assert!((stats.mean - 0.8).abs() < 1e-6);
        assert!(out.iter().all(|v| v.abs() < 1e-6));
    }

    #[test]
    fn a_single_valid_pixel_fills_everything() {
        let mut data = vec![f32::NAN; 224 * 224];
        data[224 * 100 + 50] = 0.7;
        let frame = DepthFrame::Metres {
            data: &data,
            width: 224,
            height: 224,
        };
        let mut out = vec![1f32; MAP_PIXELS];
        let stats =
            prepare_depth(&frame, Crop { top: 0, left: 0 }, DepthNorm::Mean, &mut out).unwrap();
        assert_eq!(stats.filled, 224 * 224 - 1);
        assert!((stats.mean - 0.7).abs() < 1e-6);
        assert!(out.iter().all(|v| v.abs() < 1e-6));
    }

    #[test]
    fn normalise_depth_refuses_non_finite_planes_by_either_norm() {
        for norm in [DepthNorm::Mean, DepthNorm::TableSurface] {
            let mut plane = vec![0.5f32; MAP_PIXELS];
            plane[777] = f32::NAN;
            assert_eq!(
                normalise_depth(&mut plane, norm),
                Err(PreprocessError::NonFiniteDepth(777))
            );
            assert_eq!(
                normalise_depth(&mut plane[1..], norm),
                Err(PreprocessError::OutputLength {
                    expected: MAP_PIXELS,
                    found: MAP_PIXELS - 1
                })
            );
            // A tilted plane: the table norm removes the tilt, the mean only the offset.
            let mut plane: vec::Vec<f32> = (0..MAP_PIXELS)
                .map(|i| 0.5 + (i / SIDE) as f32 * 1e-3)
                .collect();
            let mean = normalise_depth(&mut plane, norm).unwrap();
            assert!((mean - 0.6115).abs() < 1e-3, "{mean}");
            let corner = plane[MAP_PIXELS - 1].abs();
            match norm {
                DepthNorm::Mean => assert!(corner > 0.1, "{corner}"),
                DepthNorm::TableSurface => assert!(corner < 1e-6, "{corner}"),
            }
        }
    }

    #[test]
    fn huge_depths_stay_finite() {
        let mut data = vec![f32::MAX; 224 * 224];
        for (i, d) in data.iter_mut().enumerate() {
            if i % 3 == 0 {
                *d = -f32::MAX;
            } else if i % 5 == 0 {
                *d = f32::NAN;
            }
        }
        let frame = DepthFrame::Metres {
            data: &data,
            width: 224,
            height: 224,
        };
        let mut out = vec![0f32; MAP_PIXELS];
        let stats =
            prepare_depth(&frame, Crop { top: 0, left: 0 }, DepthNorm::Mean, &mut out).unwrap();
        assert!(stats.mean.is_finite());
        assert!(out.iter().all(|v| (-1.0..=1.0).contains(v)));
    }

    #[test]
    fn all_holes_is_an_error() {
        let mut out = vec![0f32; MAP_PIXELS];
        let mut data = vec![f32::NAN; 300 * 230];
        // Valid pixels outside the crop do not count.
        data[0] = 1.0;
        let frame = DepthFrame::Metres {
            data: &data,
            width: 300,
            height: 230,
        };
        assert_eq!(
            prepare_depth(&frame, Crop { top: 6, left: 76 }, DepthNorm::Mean, &mut out),
            Err(PreprocessError::NoValidDepth)
        );
        let zeros = vec![0u16; 224 * 224];
        let frame = DepthFrame::Millimetres {
            data: &zeros,
            width: 224,
            height: 224,
        };
        assert_eq!(
            prepare_depth(&frame, Crop { top: 0, left: 0 }, DepthNorm::Mean, &mut out),
            Err(PreprocessError::NoValidDepth)
        );
    }

    #[test]
    fn bad_sizes_are_errors() {
        let data = vec![0.5f32; 224 * 224];
        let mut out = vec![0f32; MAP_PIXELS];
        let c0 = Crop { top: 0, left: 0 };
        let f = |data, width, height| DepthFrame::Metres {
            data,
            width,
            height,
        };
        assert_eq!(
            prepare_depth(&f(&data, 224, 223), c0, DepthNorm::Mean, &mut out),
            Err(PreprocessError::FrameTooSmall {
                width: 224,
                height: 223
            })
        );
        assert_eq!(
            prepare_depth(&f(&data, 225, 224), c0, DepthNorm::Mean, &mut out),
            Err(PreprocessError::DataLength {
                expected: 225 * 224,
                found: 224 * 224
            })
        );
        assert_eq!(
            prepare_depth(&f(&data, usize::MAX, 300), c0, DepthNorm::Mean, &mut out),
            Err(PreprocessError::SizeOverflow {
                width: usize::MAX,
                height: 300
            })
        );
        assert!(matches!(
            prepare_depth(
                &f(&data, 224, 224),
                Crop { top: 1, left: 0 },
                DepthNorm::Mean,
                &mut out
            ),
            Err(PreprocessError::CropOutOfBounds { .. })
        ));
        assert!(matches!(
            prepare_depth(
                &f(&data, 224, 224),
                Crop {
                    top: 0,
                    left: usize::MAX
                },
                DepthNorm::Mean,
                &mut out
            ),
            Err(PreprocessError::CropOutOfBounds { .. })
        ));
        assert_eq!(
            prepare_depth(&f(&data, 224, 224), c0, DepthNorm::Mean, &mut out[1..]),
            Err(PreprocessError::OutputLength {
                expected: MAP_PIXELS,
                found: MAP_PIXELS - 1
            })
        );

        let rgb = vec![0u8; 3 * 224 * 224];
        let mut out3 = vec![0f32; 3 * MAP_PIXELS];
        let frame = |data, width, height| RgbFrame {
            data,
            width,
            height,
        };
        assert!(prepare_rgb(&frame(&rgb, 224, 224), c0, &mut out3).is_ok());
        assert_eq!(
            prepare_rgb(&frame(&rgb[1..], 224, 224), c0, &mut out3),
            Err(PreprocessError::DataLength {
                expected: 3 * 224 * 224,
                found: 3 * 224 * 224 - 1
            })
        );
        assert_eq!(
            prepare_rgb(&frame(&rgb, 224, 224), c0, &mut out),
            Err(PreprocessError::OutputLength {
                expected: 3 * MAP_PIXELS,
                found: MAP_PIXELS
            })
        );
        assert!(matches!(
            prepare_rgb(&frame(&rgb, usize::MAX / 2, 300), c0, &mut out3),
            Err(PreprocessError::SizeOverflow { .. })
        ));
        assert!(matches!(
            prepare_rgb(&frame(&rgb, 100, 3 * 224 * 224 / 100), c0, &mut out3),
            Err(PreprocessError::FrameTooSmall { .. })
        ));
    }

    #[test]
    fn rgb_is_channel_first_and_mean_free() {
        let (w, h) = (230, 226);
        let rgb: vec::Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 256) as u8).collect();
        let mut out = vec![0f32; 3 * MAP_PIXELS];
        let crop = Crop { top: 2, left: 6 };
        prepare_rgb(
            &RgbFrame {
                data: &rgb,
                width: w,
                height: h,
            },
            crop,
            &mut out,
        )
        .unwrap();
        let mean: f64 = out.iter().map(|&v| v as f64).sum::<f64>() / out.len() as f64;
        assert!(mean.abs() < 1e-6);
        let px = |r: usize, c: usize, ch: usize| rgb[((r + 2) * w + c + 6) * 3 + ch] as f32 / 255.0;
        let shift = px(0, 0, 0) - out[0];
        for (r, c) in [(0, 1), (100, 17), (223, 223)] {
            for ch in 0..3 {
                let v = out[ch * MAP_PIXELS + r * 224 + c];
                assert!((v + shift - px(r, c, ch)).abs() < 1e-6);
            }
        }
    }
}
