//! From the network's output maps to grasps, as the reference post-processes them.
//!
//! The reference (TF-Grasp's `post_process_output` and GG-CNN's `detect_grasps`):
//!
//! 1. angle map `atan2(sin, cos) / 2`, width map `width * 150`;
//! 2. Gaussian blur (scikit-image `gaussian`, i.e. scipy `gaussian_filter`, mode
//!    `'nearest'`, truncate 4): sigma 2 on quality and angle, sigma 1 on width;
//! 3. grasp centres are `peak_local_max(quality, min_distance=20, threshold_abs=0.2,
//!    num_peaks=N)` (scikit-image >= 0.18 semantics), strongest first;
//! 4. a grasp at pixel `p` has angle `angle[p]`, length `width[p]`, jaw size length / 2.
//!
//! One departure, on by default ([`AngleAverage::Axial`]): a grasp angle is a line's
//! direction, so `+pi/2` and `-pi/2` are the same closing line, and the reference's blur
//! of the angle values averages two neighbours on either side of that wrap to about 0,
//! the perpendicular grasp. The default averages the doubled angles as unit vectors
//! instead (the axial mean, same Gaussian weights); [`PostParams::REFERENCE`] keeps the
//! reference's blur for parity with its per-image results.
//!
//! [`detect_grasps`] does all of it without a scratch plane: it blurs the quality plane
//! in place with a line buffer on the stack, evaluates the blurred angle and width only
//! at the detected centres, and finds the peaks with a few scans of the quality plane
//! instead of a maximum-filtered copy.

use crate::config::{IMAGE_SIZE, MAP_PIXELS};
use crate::grasp::Grasp;
use crate::kernels::{FloatBuild, Kernels};
use crate::maps::{GraspMaps, MapElem};

const SIDE: usize = IMAGE_SIZE;

/// Largest Gaussian radius (`int(truncate * sigma + 0.5)`) the fixed kernel holds.
pub const MAX_RADIUS: usize = 32;

/// How the angle plane is averaged around a grasp centre.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum AngleAverage {
    /// The reference: the Gaussian blur of the angle values (`+pi/2` and `-pi/2`
    /// neighbours, the same line, average to 0).
    Linear,
    /// The axial mean: `atan2(sum w sin 2a, sum w cos 2a) / 2` with the blur's weights
    /// (separable, the same order of axes), in `[-pi/2, pi/2]`.
    Axial,
}

/// Post-processing parameters. [`Default`] gives the reference's values with the
/// axial angle average; [`PostParams::REFERENCE`] is the reference exactly.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PostParams {
    /// Gaussian sigma of the quality blur, in pixels (reference: 2).
    pub quality_sigma: f32,
    /// Gaussian sigma of the angle blur (reference: 2).
    pub angle_sigma: f32,
    /// Gaussian sigma of the width blur (reference: 1).
    pub width_sigma: f32,
    /// Kernel radius in sigmas, scipy's `truncate` (reference: 4).
    pub truncate: f32,
    /// Half side of the peak window; also the excluded border and the minimum
    /// Chebyshev spacing of peaks (reference: 20).
    pub min_distance: usize,
    /// A peak's blurred quality must be strictly above this (reference: 0.2).
    pub threshold: f32,
    /// Gripper opening in pixels per unit of the width head (reference: 150).
    pub width_scale: f32,
    /// How the angle plane is averaged at a grasp centre (reference:
    /// [`AngleAverage::Linear`]).
    pub angle_average: AngleAverage,
}

impl PostParams {
    /// The reference's post-processing, parameter for parameter.
    pub const REFERENCE: Self = Self {
        quality_sigma: 2.0,
        angle_sigma: 2.0,
        width_sigma: 1.0,
        truncate: 4.0,
        min_distance: 20,
        threshold: 0.2,
        width_scale: 150.0,
        angle_average: AngleAverage::Linear,
    };
}

impl Default for PostParams {
    fn default() -> Self {
        Self {
            angle_average: AngleAverage::Axial,
            ..Self::REFERENCE
        }
    }
}

/// One of the three output planes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Plane {
    /// The quality plane.
    Quality,
    /// The angle plane.
    Angle,
    /// The width plane.
    Width,
}

/// One of the [`PostParams`] fields.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Param {
    /// [`PostParams::quality_sigma`].
    QualitySigma,
    /// [`PostParams::angle_sigma`].
    AngleSigma,
    /// [`PostParams::width_sigma`].
    WidthSigma,
    /// [`PostParams::truncate`].
    Truncate,
    /// [`PostParams::threshold`].
    Threshold,
    /// [`PostParams::width_scale`].
    WidthScale,
}

/// Why the maps could not be post-processed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum PostError {
    /// A plane does not hold 224 * 224 elements.
    PlaneLength {
        /// Which plane.
        plane: Plane,
        /// Elements required.
        expected: usize,
        /// Elements the plane holds.
        found: usize,
    },
    /// A parameter is NaN, or negative / infinite where that makes no sense.
    InvalidParam(Param),
    /// A blur's radius `int(truncate * sigma + 0.5)` exceeds [`MAX_RADIUS`].
    KernelTooLarge {
        /// The sigma that asked for it.
        param: Param,
        /// The radius it asked for (saturated).
        radius: usize,
    },
}

impl core::fmt::Display for PostError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::PlaneLength {
                plane,
                expected,
                found,
            } => write!(
                f,
                "{plane:?} plane holds {found} elements, {expected} are needed"
            ),
            Self::InvalidParam(p) => write!(f, "post-processing parameter {p:?} is invalid"),
            Self::KernelTooLarge { param, radius } => write!(
                f,
                "{param:?} asks for a Gaussian radius of {radius}, at most {MAX_RADIUS} is supported"
            ),
        }
    }
}

/// The angle plane's per-pixel value: `atan2(sin, cos) / 2`, in `[-pi/2, pi/2]`.
#[inline]
pub fn pixel_angle(cos: f32, sin: f32) -> f32 {
    libm::atan2f(sin, cos) / 2.0
}

/// A normalised, symmetric Gaussian: `w[0]` is the centre, `w[k]` the weight at `±k`.
struct Kernel {
    w: [f32; MAX_RADIUS + 1],
    radius: usize,
}

impl Kernel {
    /// scipy's `_gaussian_kernel1d`: radius `int(truncate * sigma + 0.5)`, weights
    /// `exp(-x^2 / (2 sigma^2))` normalised to sum 1 (computed in f64). A sigma of at most
    /// 1e-15 is the identity, as scipy skips such axes.
    fn new(sigma: f32, truncate: f32, param: Param) -> Result<Self, PostError> {
        if !(sigma >= 0.0 && sigma.is_finite()) {
            return Err(PostError::InvalidParam(param));
        }
        let mut w = [0f32; MAX_RADIUS + 1];
        if (sigma as f64) <= 1e-15 {
            w[0] = 1.0;
            return Ok(Self { w, radius: 0 });
        }
        let r = libm::floor(truncate as f64 * sigma as f64 + 0.5);
        // `as` saturates; anything past MAX_RADIUS is refused anyway.
        let radius = r as usize;
        if radius > MAX_RADIUS {
            return Err(PostError::KernelTooLarge { param, radius });
        }
        let mut phi = [0f64; MAX_RADIUS + 1];
        let s2 = sigma as f64 * sigma as f64;
        let mut sum = 0.0;
        for (k, p) in phi.iter_mut().enumerate().take(radius + 1) {
            let x = k as f64;
            *p = libm::exp(-0.5 / s2 * x * x);
            sum += if k == 0 { *p } else { 2.0 * *p };
        }
        for (wk, p) in w.iter_mut().zip(phi).take(radius + 1) {
            *wk = (p / sum) as f32;
        }
        Ok(Self { w, radius })
    }

    /// The blurred value at `i` of a line read through `at` (indices clamped to the
    /// line: scipy's mode `'nearest'`), summed as scipy's symmetric correlation does.
    #[inline]
    fn apply(&self, i: usize, at: impl Fn(usize) -> f32) -> f32 {
        let mut acc = self.w[0] * at(i);
        for k in 1..=self.radius.min(MAX_RADIUS) {
            let lo = i.saturating_sub(k);
            let hi = (i + k).min(SIDE - 1);
            acc += (at(hi) + at(lo)) * self.w[k];
        }
        acc
    }
}

/// `a > b`; false when either is NaN, so NaN is never above anything and nothing is
/// above NaN.
#[inline(always)]
fn above(a: f32, b: f32) -> bool {
    a > b
}

fn plane<T>(p: &[T], which: Plane) -> Result<&[T; MAP_PIXELS], PostError> {
    p.try_into().map_err(|_| PostError::PlaneLength {
        plane: which,
        expected: MAP_PIXELS,
        found: p.len(),
    })
}

/// Pixels at a time in the blur passes and the peak scans of the baseline
/// build: one (the line buffers stay small for the embedded targets).
const BASELINE_LANES: usize = 1;
/// Pixels at a time in the x86 vector builds (a 16-lane AVX-512 register).
#[cfg(target_arch = "x86_64")]
const VECTOR_LANES: usize = 16;

/// Blurs a 224x224 plane in place, axis 0 (down the columns) first, then axis 1, as
/// scipy does; the intermediate is stored in the plane's own element type.
///
/// Both passes work on `L` pixels at a time, each pixel with [`Kernel::apply`]'s
/// operations in its order: axis 0 on strips of `L` columns (a `SIDE x L` buffer of
/// the strip's original values), axis 1 on `L` neighbours of a row (a copy of the row
/// with its end values repeated `MAX_RADIUS` times each side, mode `'nearest'`).
#[inline(always)]
fn blur_in_place<Q: MapElem, const L: usize>(p: &mut [Q; MAP_PIXELS], scale: f32, k: &Kernel) {
    const { assert!(L > 0 && SIDE.is_multiple_of(L)) };
    if k.radius == 0 {
        return;
    }
    let (w, radius) = (&k.w, k.radius.min(MAX_RADIUS));
    if L == 1 {
        // The one-pixel build (embedded targets): a column, then a row, in a
        // line buffer with its end values repeated `MAX_RADIUS` times each
        // side (mode `'nearest'`, as `Kernel::apply`'s clamped indices),
        // each pixel with `Kernel::apply`'s operations in its order (fewer
        // instructions than the strips' `L = 1` form on a scalar core, and
        // than `Kernel::apply`'s two index clamps per tap).
        let mut line = [0f32; SIDE + 2 * MAX_RADIUS];
        // Pixel `i` of a line blurred from its padded copy.
        let blurred = |line: &[f32; SIDE + 2 * MAX_RADIUS], i: usize| {
            let win = &line[i..][..2 * MAX_RADIUS + 1];
            let mut acc = w[0] * win[MAX_RADIUS];
            for kk in 1..radius + 1 {
                acc += (win[MAX_RADIUS + kk] + win[MAX_RADIUS - kk]) * w[kk];
            }
            acc
        };
        let pad = |line: &mut [f32; SIDE + 2 * MAX_RADIUS]| {
            let (first, last) = (line[MAX_RADIUS], line[MAX_RADIUS + SIDE - 1]);
            line[..MAX_RADIUS].fill(first);
            line[MAX_RADIUS + SIDE..].fill(last);
        };
        for c in 0..SIDE {
            for (r, l) in line[MAX_RADIUS..][..SIDE].iter_mut().enumerate() {
                *l = p[r * SIDE + c].decode(scale);
            }
            pad(&mut line);
            for r in 0..SIDE {
                p[r * SIDE + c] = Q::encode(blurred(&line, r), scale);
            }
        }
        for row in p.chunks_exact_mut(SIDE) {
            for (l, v) in line[MAX_RADIUS..][..SIDE].iter_mut().zip(row.iter()) {
                *l = v.decode(scale);
            }
            pad(&mut line);
            for (c, v) in row.iter_mut().enumerate() {
                *v = Q::encode(blurred(&line, c), scale);
            }
        }
        return;
    }
    let mut strip = [[0f32; L]; SIDE];
    for c0 in (0..SIDE).step_by(L) {
        for (r, s) in strip.iter_mut().enumerate() {
            for (v, e) in s.iter_mut().zip(&p[r * SIDE + c0..][..L]) {
                *v = e.decode(scale);
            }
        }
        for r in 0..SIDE {
            let mut acc = [0f32; L];
            for (a, v) in acc.iter_mut().zip(&strip[r]) {
                *a = w[0] * v;
            }
            for (kk, wk) in w.iter().enumerate().take(radius + 1).skip(1) {
                let (hi, lo) = (&strip[(r + kk).min(SIDE - 1)], &strip[r.saturating_sub(kk)]);
                for l in 0..L {
                    acc[l] += (hi[l] + lo[l]) * wk;
                }
            }
            for (e, a) in p[r * SIDE + c0..][..L].iter_mut().zip(acc) {
                *e = Q::encode(a, scale);
            }
        }
    }
    let mut line = [0f32; SIDE + 2 * MAX_RADIUS];
    for row in p.chunks_exact_mut(SIDE) {
        for (i, l) in line.iter_mut().enumerate() {
            *l = row[i.saturating_sub(MAX_RADIUS).min(SIDE - 1)].decode(scale);
        }
        for c0 in (0..SIDE).step_by(L) {
            let at = |offset: usize| &line[offset + c0..][..L];
            let mut acc = [0f32; L];
            for (a, v) in acc.iter_mut().zip(at(MAX_RADIUS)) {
                *a = w[0] * v;
            }
            for (kk, wk) in w.iter().enumerate().take(radius + 1).skip(1) {
                let (hi, lo) = (at(MAX_RADIUS + kk), at(MAX_RADIUS - kk));
                for l in 0..L {
                    acc[l] += (hi[l] + lo[l]) * wk;
                }
            }
            for (e, a) in row[c0..][..L].iter_mut().zip(acc) {
                *e = Q::encode(a, scale);
            }
        }
    }
}

/// The blurred value of a plane at one pixel (same order of axes as [`blur_in_place`],
/// without storing the intermediate).
fn blur_at<A: MapElem>(p: &[A; MAP_PIXELS], scale: f32, k: &Kernel, r: usize, c: usize) -> f32 {
    blur_of(k, r, c, |rr, cc| p[rr * SIDE + cc].decode(scale))
}

/// The blur of the per-pixel values `px(row, col)` at one pixel.
#[inline]
fn blur_of(k: &Kernel, r: usize, c: usize, px: impl Fn(usize, usize) -> f32) -> f32 {
    let column = |cc: usize| k.apply(r, |rr| px(rr, cc));
    k.apply(c, column)
}

/// The grasp angle at one pixel, averaged over the angle plane as `how` says.
fn angle_at<A: MapElem>(
    p: &[A; MAP_PIXELS],
    scale: f32,
    k: &Kernel,
    r: usize,
    c: usize,
    how: AngleAverage,
) -> f32 {
    match how {
        AngleAverage::Linear => blur_at(p, scale, k, r, c),
        AngleAverage::Axial => {
            let doubled = |rr: usize, cc: usize| 2.0 * p[rr * SIDE + cc].decode(scale);
            let sin = blur_of(k, r, c, |rr, cc| libm::sinf(doubled(rr, cc)));
            let cos = blur_of(k, r, c, |rr, cc| libm::cosf(doubled(rr, cc)));
            libm::atan2f(sin, cos) / 2.0
        }
    }
}

/// Finds grasps in `maps` as the reference does, strongest first, into `out` (cleared
/// first; at most its capacity `N`, the reference's `num_peaks`).
///
/// * `maps.quality` is blurred in place (Gaussian, sigma `quality_sigma`, scipy
///   semantics: mode `'nearest'`, radius `int(truncate * sigma + 0.5)`, normalised
///   weights, axis 0 then axis 1). For i16/i8 planes the blurred values, including the
///   result of the first axis, are re-encoded at the plane's scale.
/// * Peaks are exactly scikit-image's `peak_local_max(q, min_distance, threshold_abs =
///   threshold, num_peaks = N)` with its defaults: a pixel is a candidate if it equals
///   the maximum of its `(2 * min_distance + 1)^2` window (clipped to the plane, which is
///   what mode `'nearest'` amounts to) and is strictly above `threshold`; a border of
///   `min_distance` pixels is excluded; a constant plane has no peaks; candidates are
///   taken strongest first, ties in raster order, and one closer than `min_distance`
///   (Chebyshev, strictly) to an already accepted peak is dropped. With `min_distance`
///   0 every pixel above the threshold is a candidate (scikit-image's 1-pixel
///   footprint). NaN pixels are never peaks and never beat a candidate in its window.
/// * For each peak the angle and width planes are blurred at that pixel only (sigmas
///   `angle_sigma` and `width_sigma`): `length = width_scale * width`, `jaw = length / 2`,
///   `quality` is the blurred quality.
///
/// # Memory and time
///
/// No plane-sized scratch and no candidate list: the accepted peaks are found one
/// scan of the plane at a time, each scan looking for the strongest candidate that
/// comes after the last accepted one in (quality, raster) order and keeps its spacing.
/// That is the same greedy as scikit-image's `ensure_spacing`, so plateaus with any
/// number of tied candidates stay exact. A scan tests the 3x3 neighbourhood first (a
/// window maximum is a 3x3 maximum) and the full window only for a pixel that would
/// beat the scan's best so far.
pub fn detect_grasps<Q: MapElem, A: MapElem, W: MapElem, const N: usize>(
    maps: &mut GraspMaps<'_, Q, A, W>,
    params: &PostParams,
    out: &mut heapless::Vec<Grasp, N>,
) -> Result<(), PostError> {
    detect_body::<Q, A, W, N, BASELINE_LANES>(maps, params, out)
}

/// [`detect_grasps`] in the build of the float steps that `kernels` run with
/// (the x86 vector builds handle 16 pixels at a time; the same results).
pub(crate) fn detect_grasps_with<Q: MapElem, A: MapElem, W: MapElem, const N: usize>(
    kernels: &Kernels,
    maps: &mut GraspMaps<'_, Q, A, W>,
    params: &PostParams,
    out: &mut heapless::Vec<Grasp, N>,
) -> Result<(), PostError> {
    match kernels.float_build() {
        FloatBuild::Baseline => detect_grasps(maps, params, out),
        // SAFETY: `FloatBuild::X86Avx2` only comes with kernel sets whose
        // unsafe constructors require AVX2.
        #[cfg(target_arch = "x86_64")]
        FloatBuild::X86Avx2 => unsafe { detect_avx2(maps, params, out) },
        // SAFETY: `FloatBuild::X86Avx512` only comes with the AVX-512 VNNI
        // kernel set, whose unsafe constructor requires AVX-512 F and BW.
        #[cfg(target_arch = "x86_64")]
        FloatBuild::X86Avx512 => unsafe { detect_avx512(maps, params, out) },
    }
}

/// [`detect_body`] on 16 pixels at a time, compiled with AVX2 enabled (not
/// FMA: the compiler never fuses or reorders float operations).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn detect_avx2<Q: MapElem, A: MapElem, W: MapElem, const N: usize>(
    maps: &mut GraspMaps<'_, Q, A, W>,
    params: &PostParams,
    out: &mut heapless::Vec<Grasp, N>,
) -> Result<(), PostError> {
    detect_body::<Q, A, W, N, VECTOR_LANES>(maps, params, out)
}

/// [`detect_body`] on 16 pixels at a time, compiled with AVX-512 F and BW
/// enabled.
///
/// # Safety
/// The CPU must support AVX2, AVX-512 F and AVX-512 BW.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,avx512f,avx512bw")]
unsafe fn detect_avx512<Q: MapElem, A: MapElem, W: MapElem, const N: usize>(
    maps: &mut GraspMaps<'_, Q, A, W>,
    params: &PostParams,
    out: &mut heapless::Vec<Grasp, N>,
) -> Result<(), PostError> {
    detect_body::<Q, A, W, N, VECTOR_LANES>(maps, params, out)
}

/// [`detect_grasps`], blurring and scanning `L` pixels at a time (see
/// [`blur_in_place`]; the scans test `L` pixels of a row with the cheap tests
/// before testing them one by one).
#[inline(always)]
fn detect_body<Q: MapElem, A: MapElem, W: MapElem, const N: usize, const L: usize>(
    maps: &mut GraspMaps<'_, Q, A, W>,
    params: &PostParams,
    out: &mut heapless::Vec<Grasp, N>,
) -> Result<(), PostError> {
    out.clear();
    let angle = plane(maps.angle, Plane::Angle)?;
    let width = plane(maps.width, Plane::Width)?;
    let found = maps.quality.len();
    let quality: &mut [Q; MAP_PIXELS] =
        (&mut *maps.quality)
            .try_into()
            .map_err(|_| PostError::PlaneLength {
                plane: Plane::Quality,
                expected: MAP_PIXELS,
                found,
            })?;
    if !(params.truncate >= 0.0 && params.truncate.is_finite()) {
        return Err(PostError::InvalidParam(Param::Truncate));
    }
    if params.threshold.is_nan() {
        return Err(PostError::InvalidParam(Param::Threshold));
    }
    if !params.width_scale.is_finite() {
        return Err(PostError::InvalidParam(Param::WidthScale));
    }
    let kq = Kernel::new(params.quality_sigma, params.truncate, Param::QualitySigma)?;
    let ka = Kernel::new(params.angle_sigma, params.truncate, Param::AngleSigma)?;
    let kw = Kernel::new(params.width_sigma, params.truncate, Param::WidthSigma)?;
    let scales = maps.scales;

    blur_in_place::<Q, L>(quality, scales.quality, &kq);
    let quality: &[Q; MAP_PIXELS] = quality;
    let q = |r: usize, c: usize| quality[r * SIDE + c].decode(scales.quality);

    let md = params.min_distance;
    // Rows and columns outside the excluded border.
    let (lo, hi) = (md, SIDE.saturating_sub(md));
    if lo >= hi || N == 0 {
        return Ok(());
    }
    // scikit-image: a plane equal to its maximum filter everywhere, i.e. a constant
    // plane, has no peaks (not applied to the 1-pixel footprint of min_distance 0).
    let first = q(0, 0);
    if md > 0 && quality.iter().all(|v| v.decode(scales.quality) == first) {
        return Ok(());
    }

    // A window maximum is a 3x3 maximum: the cheap test first (md >= 1 keeps
    // these inside the plane), then the whole window.
    let is_3x3_max = |r: usize, c: usize, v: f32| -> bool {
        md == 0 || (r - 1..=r + 1).all(|rr| (c - 1..=c + 1).all(|cc| !above(q(rr, cc), v)))
    };
    let is_window_max = |r: usize, c: usize, v: f32| -> bool {
        if md == 0 {
            return true;
        }
        let (r0, r1) = (r.saturating_sub(md), (r + md).min(SIDE - 1));
        let (c0, c1) = (c.saturating_sub(md), (c + md).min(SIDE - 1));
        (r0..=r1).all(|rr| (c0..=c1).all(|cc| !above(q(rr, cc), v)))
    };

    // The tests that need no neighbours: above the threshold, after the last
    // accepted peak (raster index `idx`) in the greedy's order, and above the
    // best so far (raster order: an equal value found later never beats it).
    let may_beat = |v: f32,
                    idx: usize,
                    last: Option<(f32, usize)>,
                    best: Option<(f32, usize, usize)>|
     -> bool {
        above(v, params.threshold)
            && last.is_none_or(|(lv, li)| v < lv || (v == lv && idx > li))
            && best.is_none_or(|(bv, _, _)| above(v, bv))
    };

    let mut accepted: heapless::Vec<(usize, usize), N> = heapless::Vec::new();
    // (quality, raster index) of the last accepted peak.
    let mut last: Option<(f32, usize)> = None;
    while !out.is_full() {
        let mut best: Option<(f32, usize, usize)> = None;
        // The one-pixel build (embedded targets): each pixel's tests in
        // turn, the cheap ones first, without the lane tests' bookkeeping.
        let (lean_rows, scan_rows) = if L == 1 {
            (lo..hi, hi..hi)
        } else {
            (hi..hi, lo..hi)
        };
        for r in lean_rows {
            for c in lo..hi {
                let v = q(r, c);
                if !may_beat(v, r * SIDE + c, last, best) {
                    continue;
                }
                let spaced = accepted
                    .iter()
                    .all(|&(ar, ac)| r.abs_diff(ar).max(c.abs_diff(ac)) >= md);
                if spaced && is_3x3_max(r, c, v) && is_window_max(r, c, v) {
                    best = Some((v, r, c));
                }
            }
        }
        for r in scan_rows {
            let row = &quality[r * SIDE..][..SIDE];
            for c0 in (lo..hi).step_by(L) {
                // The tests below that need no neighbours, on `L` pixels at once
                // (lanes past `hi` read the row's last pixel and are masked).
                let best_v = best.map_or(f32::NEG_INFINITY, |(bv, _, _)| bv);
                let mut any = false;
                for l in 0..L {
                    let c = c0 + l;
                    let v = row[c.min(SIDE - 1)].decode(scales.quality);
                    let idx = r * SIDE + c;
                    let after_last = last.is_none_or(|(lv, li)| v < lv || (v == lv && idx > li));
                    // Beating `best_v` implies being above the threshold but for
                    // the first candidate, whose `best_v` is -inf.
                    any |= c < hi && above(v, params.threshold) && after_last && above(v, best_v);
                }
                if !any {
                    continue;
                }
                for c in c0..(c0 + L).min(hi) {
                    let v = q(r, c);
                    if !may_beat(v, r * SIDE + c, last, best) {
                        continue;
                    }
                    let spaced = || {
                        accepted
                            .iter()
                            .all(|&(ar, ac)| r.abs_diff(ar).max(c.abs_diff(ac)) >= md)
                    };
                    if is_3x3_max(r, c, v) && spaced() && is_window_max(r, c, v) {
                        best = Some((v, r, c));
                    }
                }
            }
        }
        let Some((v, r, c)) = best else { break };
        last = Some((v, r * SIDE + c));
        let length = params.width_scale * blur_at(width, scales.width, &kw, r, c);
        let grasp = Grasp {
            row: r as f32,
            col: c as f32,
            angle: angle_at(angle, scales.angle, &ka, r, c, params.angle_average),
            length,
            jaw: length / 2.0,
            quality: v,
        };
        if out.push(grasp).is_err() || accepted.push((r, c)).is_err() {
            break;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::maps::MapScales;
    use std::vec;
    use std::vec::Vec;

    /// A deterministic pseudo-random stream in [0, 1).
    fn lcg(seed: &mut u64) -> f32 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 40) as f32 / (1u64 << 24) as f32
    }

    fn bump(q: &mut [f32], r0: f32, c0: f32, amp: f32, s: f32) {
        for r in 0..SIDE {
            for c in 0..SIDE {
                let d2 = (r as f32 - r0).powi(2) + (c as f32 - c0).powi(2);
                q[r * SIDE + c] += amp * libm::expf(-d2 / (2.0 * s * s));
            }
        }
    }

    fn run<const N: usize>(
        q: &mut [f32],
        a: &[f32],
        w: &[f32],
        p: &PostParams,
    ) -> Result<heapless::Vec<Grasp, N>, PostError> {
        let mut maps = GraspMaps {
            quality: q,
            angle: a,
            width: w,
            scales: MapScales::UNIT,
        };
        let mut out = heapless::Vec::new();
        detect_grasps(&mut maps, p, &mut out)?;
        Ok(out)
    }

    /// A literal port of scikit-image's `peak_local_max` (footprint of ones, mode
    /// 'nearest', exclude_border = min_distance, stable sort, `ensure_spacing`).
    fn reference_peaks(q: &[f32], md: usize, thr: f32, num: usize) -> Vec<(usize, usize)> {
        let n = SIDE;
        let mut mask = vec![false; n * n];
        if md == 0 {
            for i in 0..n * n {
                mask[i] = q[i] > thr;
            }
        } else {
            // Separable maximum filter (exact for a rectangular footprint).
            let mut rows = vec![f32::NEG_INFINITY; n * n];
            for r in 0..n {
                for c in 0..n {
                    let win = c.saturating_sub(md)..=(c + md).min(n - 1);
                    rows[r * n + c] = win
                        .map(|cc| q[r * n + cc])
                        .fold(f32::NEG_INFINITY, f32::max);
                }
            }
            let mut maxf = vec![f32::NEG_INFINITY; n * n];
            for r in 0..n {
                for c in 0..n {
                    let win = r.saturating_sub(md)..=(r + md).min(n - 1);
                    maxf[r * n + c] = win
                        .map(|rr| rows[rr * n + c])
                        .fold(f32::NEG_INFINITY, f32::max);
                }
            }
            for i in 0..n * n {
                mask[i] = q[i] == maxf[i];
            }
            if mask.iter().all(|&m| m) {
                mask.iter_mut().for_each(|m| *m = false);
            }
            for i in 0..n * n {
                mask[i] &= q[i] > thr;
            }
            for r in 0..n {
                for c in 0..n {
                    if r < md || r >= n - md || c < md || c >= n - md {
                        mask[r * n + c] = false;
                    }
                }
            }
        }
        let mut coords: Vec<usize> = (0..n * n).filter(|&i| mask[i]).collect();
        coords.sort_by(|&a, &b| q[b].partial_cmp(&q[a]).unwrap());
        let mut acc: Vec<(usize, usize)> = Vec::new();
        for i in coords {
            let (r, c) = (i / n, i % n);
            if acc
                .iter()
                .all(|&(ar, ac)| r.abs_diff(ar).max(c.abs_diff(ac)) >= md)
            {
                acc.push((r, c));
                if acc.len() >= num {
                    break;
                }
            }
        }
        acc
    }

    fn no_blur() -> PostParams {
        PostParams {
            quality_sigma: 0.0,
            angle_sigma: 0.0,
            width_sigma: 0.0,
            ..PostParams::default()
        }
    }

    fn check_against_reference(q: &[f32], p: &PostParams) {
        let zeros = vec![0f32; MAP_PIXELS];
        let mut qq = q.to_vec();
        let got = run::<12>(&mut qq, &zeros, &zeros, p).unwrap();
        let want = reference_peaks(q, p.min_distance, p.threshold, 12);
        let got: Vec<(usize, usize)> = got
            .iter()
            .map(|g| (g.row as usize, g.col as usize))
            .collect();
        assert_eq!(got, want);
    }

    #[test]
    fn kernel_matches_scipy() {
        // scipy.ndimage._gaussian_kernel1d(2.0, 0, 8)
        let k = Kernel::new(2.0, 4.0, Param::QualitySigma).unwrap();
        assert_eq!(k.radius, 8);
        let want = [
            0.19947465, 0.17603576, 0.12098749, 0.06475994, 0.02699596, 0.0087643, 0.00221596,
            0.00043635, 6.692e-05,
        ];
        for (a, b) in k.w.iter().zip(want) {
            assert!((a - b).abs() < 1e-7, "{a} vs {b}");
        }
        assert_eq!(Kernel::new(1.0, 4.0, Param::WidthSigma).unwrap().radius, 4);
        assert_eq!(Kernel::new(1.1, 4.0, Param::WidthSigma).unwrap().radius, 4);
        assert_eq!(Kernel::new(1.2, 4.0, Param::WidthSigma).unwrap().radius, 5);
    }

    #[test]
    fn blur_matches_a_direct_2d_convolution() {
        let mut seed = 7;
        let plane: Vec<f32> = (0..MAP_PIXELS).map(|_| lcg(&mut seed)).collect();
        let k = Kernel::new(2.0, 4.0, Param::QualitySigma).unwrap();
        let mut blurred: [f32; MAP_PIXELS] = plane.clone().try_into().unwrap();
        blur_in_place::<f32, BASELINE_LANES>(&mut blurred, 1.0, &k);
        let src: &[f32; MAP_PIXELS] = plane.as_slice().try_into().unwrap();
        let rad = k.radius as i64;
        let mut worst = 0f64;
        for (r, c) in [(0, 0), (3, 200), (100, 100), (223, 223), (57, 1)] {
            let mut acc = 0f64;
            for dr in -rad..=rad {
                for dc in -rad..=rad {
                    let rr = (r as i64 + dr).clamp(0, 223) as usize;
                    let cc = (c as i64 + dc).clamp(0, 223) as usize;
                    let w = k.w[dr.unsigned_abs() as usize] as f64
                        * k.w[dc.unsigned_abs() as usize] as f64;
                    acc += w * plane[rr * SIDE + cc] as f64;
                }
            }
            worst = worst.max((blurred[r * SIDE + c] as f64 - acc).abs());
            worst = worst.max((blur_at(src, 1.0, &k, r, c) as f64 - acc).abs());
        }
        assert!(worst < 1e-6, "{worst}");
    }

    #[test]
    fn single_bump_gives_one_grasp_at_its_centre() {
        let mut q = vec![0f32; MAP_PIXELS];
        bump(&mut q, 90.0, 130.0, 0.9, 6.0);
        let a = vec![0.3f32; MAP_PIXELS];
        let w = vec![0.2f32; MAP_PIXELS];
        let g = run::<5>(&mut q, &a, &w, &PostParams::default()).unwrap();
        assert_eq!(g.len(), 1);
        let g = g[0];
        assert_eq!((g.row, g.col), (90.0, 130.0));
        assert!((g.angle - 0.3).abs() < 1e-6);
        assert!((g.length - 30.0).abs() < 1e-4);
        assert!((g.jaw - 15.0).abs() < 1e-4);
        // Blurring a sigma-6 bump with sigma 2: peak amp * 36 / 40.
        assert!(
            (g.quality - 0.9 * 36.0 / 40.0).abs() < 2e-3,
            "{}",
            g.quality
        );
    }

    #[test]
    fn threshold_is_strict() {
        let mut q = vec![0f32; MAP_PIXELS];
        q[100 * SIDE + 100] = 0.5;
        let z = vec![0f32; MAP_PIXELS];
        let mut p = no_blur();
        p.threshold = 0.5;
        assert!(run::<5>(&mut q.clone(), &z, &z, &p).unwrap().is_empty());
        p.threshold = 0.4999;
        assert_eq!(run::<5>(&mut q, &z, &z, &p).unwrap().len(), 1);
    }

    #[test]
    fn border_is_excluded() {
        let z = vec![0f32; MAP_PIXELS];
        let p = no_blur();
        for (r, c, found) in [
            (19, 100, false),
            (20, 100, true),
            (100, 203, true),
            (100, 204, false),
            (203, 20, true),
            (5, 5, false),
        ] {
            let mut q = vec![0f32; MAP_PIXELS];
            q[r * SIDE + c] = 0.9;
            let g = run::<5>(&mut q, &z, &z, &p).unwrap();
            assert_eq!(g.len(), found as usize, "({r}, {c})");
        }
        // A border maximum also hides weaker interior pixels within its window.
        let mut q = vec![0f32; MAP_PIXELS];
        q[10 * SIDE + 100] = 0.9;
        q[25 * SIDE + 100] = 0.8;
        q[46 * SIDE + 100] = 0.7;
        let g = run::<5>(&mut q, &z, &z, &p).unwrap();
        assert_eq!(g.len(), 1);
        assert_eq!((g[0].row, g[0].col), (46.0, 100.0));
    }

    #[test]
    fn close_peaks_keep_the_stronger() {
        let z = vec![0f32; MAP_PIXELS];
        // Distinct values: the weaker is not a window maximum.
        let mut q = vec![0f32; MAP_PIXELS];
        bump(&mut q, 100.0, 100.0, 0.8, 3.0);
        bump(&mut q, 100.0, 112.0, 0.9, 3.0);
        let g = run::<5>(&mut q, &z, &z, &PostParams::default()).unwrap();
        assert_eq!(g.len(), 1);
        assert_eq!((g[0].row, g[0].col), (100.0, 112.0));
        // Equal values 19 px apart (both window maxima): the first in raster order stays.
        let p = no_blur();
        let mut q = vec![0f32; MAP_PIXELS];
        q[100 * SIDE + 119] = 0.6;
        q[101 * SIDE + 100] = 0.6;
        let g = run::<5>(&mut q, &z, &z, &p).unwrap();
        assert_eq!(g.len(), 1);
        assert_eq!((g[0].row, g[0].col), (100.0, 119.0));
        // Exactly min_distance apart: both stay.
        q[101 * SIDE + 100] = 0.0;
        q[120 * SIDE + 100] = 0.6;
        let g = run::<5>(&mut q, &z, &z, &p).unwrap();
        assert_eq!(g.len(), 2);
        // Strongest first.
        q[160 * SIDE + 160] = 0.7;
        let g = run::<5>(&mut q, &z, &z, &p).unwrap();
        let rc: Vec<_> = g.iter().map(|g| (g.row, g.col)).collect();
        assert_eq!(rc, [(160.0, 160.0), (100.0, 119.0), (120.0, 100.0)]);
        // Capacity limits the count, keeping the strongest.
        let g = run::<2>(&mut q, &z, &z, &p).unwrap();
        assert_eq!(g.len(), 2);
        assert_eq!((g[1].row, g[1].col), (100.0, 119.0));
    }

    #[test]
    fn constant_planes_have_no_peaks() {
        let z = vec![0f32; MAP_PIXELS];
        let mut q = vec![0.7f32; MAP_PIXELS];
        assert!(run::<5>(&mut q, &z, &z, &PostParams::default())
            .unwrap()
            .is_empty());
        // ... but min_distance 0 (a 1-pixel footprint) takes every pixel above threshold.
        let mut p = no_blur();
        p.min_distance = 0;
        let g = run::<3>(&mut q, &z, &z, &p).unwrap();
        let rc: Vec<_> = g.iter().map(|g| (g.row, g.col)).collect();
        assert_eq!(rc, [(0.0, 0.0), (0.0, 1.0), (0.0, 2.0)]);
    }

    #[test]
    fn plateaus_stay_exact() {
        let p = no_blur();
        // A large plateau: thousands of tied window maxima.
        let mut q = vec![0.1f32; MAP_PIXELS];
        for r in 30..190 {
            for c in 25..200 {
                q[r * SIDE + c] = 0.5;
            }
        }
        check_against_reference(&q, &p);
        let zeros = vec![0f32; MAP_PIXELS];
        let g = run::<12>(&mut q.clone(), &zeros, &zeros, &p).unwrap();
        assert_eq!(g.len(), 12);
        assert_eq!((g[0].row, g[0].col, g[1].col), (30.0, 25.0, 45.0));
        // Nested plateaus and a higher ridge.
        for r in 60..70 {
            for c in 20..204 {
                q[r * SIDE + c] = 0.8;
            }
        }
        check_against_reference(&q, &p);
        // Quantised noise: many ties at every level.
        let mut seed = 3;
        let q: Vec<f32> = (0..MAP_PIXELS)
            .map(|_| libm::floorf(lcg(&mut seed) * 6.0) / 5.0)
            .collect();
        check_against_reference(&q, &p);
        for md in [0, 1, 2, 5, 20, 111, 112, 500] {
            let pp = PostParams {
                min_distance: md,
                ..p
            };
            check_against_reference(&q, &pp);
        }
    }

    /// One grasp at a quality bump at `(112, 112)` on the angle plane `a`.
    fn angle_at_bump(a: &[f32], p: &PostParams) -> f32 {
        let mut q = vec![0f32; MAP_PIXELS];
        bump(&mut q, 112.0, 112.0, 1.0, 4.0);
        let w = vec![0.2f32; MAP_PIXELS];
        let g = run::<1>(&mut q, a, &w, p).unwrap();
        assert_eq!((g[0].row, g[0].col), (112.0, 112.0));
        g[0].angle
    }

    #[test]
    fn axial_average_keeps_a_line_across_the_wrap() {
        // Left of the centre column 1.5 rad, from it on -1.5 rad: all but the same
        // near-vertical line (pi - 3 = 0.14 rad apart).
        let a: Vec<f32> = (0..MAP_PIXELS)
            .map(|i| if i % SIDE < 112 { 1.5 } else { -1.5 })
            .collect();
        let axial = angle_at_bump(&a, &PostParams::default());
        assert!(axial.abs() > 1.5, "axial mean {axial}");
        let linear = angle_at_bump(&a, &PostParams::REFERENCE);
        assert!(linear.abs() < 0.5, "the reference's blur {linear}");
    }

    #[test]
    fn axial_average_of_a_constant_plane_is_that_angle() {
        for k in -7..=7 {
            let want = k as f32 * 0.22;
            let a = vec![want; MAP_PIXELS];
            for p in [PostParams::default(), PostParams::REFERENCE] {
                let got = angle_at_bump(&a, &p);
                assert!((got - want).abs() < 1e-5, "{p:?}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn axial_average_of_a_nan_neighbour_is_nan() {
        let mut a = vec![0.3f32; MAP_PIXELS];
        a[110 * SIDE + 113] = f32::NAN;
        assert!(angle_at_bump(&a, &PostParams::default()).is_nan());
    }

    #[test]
    fn random_smooth_maps_match_the_reference_port() {
        let mut seed = 11;
        for _ in 0..4 {
            let mut q = vec![0f32; MAP_PIXELS];
            for _ in 0..12 {
                let (r, c) = (lcg(&mut seed) * 224.0, lcg(&mut seed) * 224.0);
                bump(&mut q, r, c, lcg(&mut seed), 2.0 + 8.0 * lcg(&mut seed));
            }
            // Blur with the real kernel, then compare the peak search alone.
            let zeros = vec![0f32; MAP_PIXELS];
            let mut blurred = q.clone();
            let g = run::<12>(&mut blurred, &zeros, &zeros, &PostParams::default()).unwrap();
            let want = reference_peaks(&blurred, 20, 0.2, 12);
            let got: Vec<_> = g.iter().map(|g| (g.row as usize, g.col as usize)).collect();
            assert_eq!(got, want);
        }
    }

    type Detect<Q, const N: usize> = fn(
        &mut GraspMaps<'_, Q, i16, f32>,
        &PostParams,
        &mut heapless::Vec<Grasp, N>,
    ) -> Result<(), PostError>;

    /// Runs `detect` on copies of the planes; returns the blurred quality plane
    /// and the grasps.
    fn detect_copy<Q: MapElem, const N: usize>(
        q: &[Q],
        a: &[i16],
        w: &[f32],
        scales: MapScales,
        p: &PostParams,
        detect: Detect<Q, N>,
    ) -> (Vec<Q>, Vec<[u32; 6]>) {
        let mut q = q.to_vec();
        let mut maps = GraspMaps {
            quality: &mut q,
            angle: a,
            width: w,
            scales,
        };
        let mut out = heapless::Vec::new();
        detect(&mut maps, p, &mut out).unwrap();
        let grasps = out
            .iter()
            .map(|g| [g.row, g.col, g.angle, g.length, g.jaw, g.quality].map(f32::to_bits))
            .collect();
        (q, grasps)
    }

    /// The vector builds' passes (16 pixels at a time) give the baseline's bits:
    /// f32 and i16 quality planes, many peaks and plateaus, radii 0 to
    /// `MAX_RADIUS`, `min_distance` 0 to 20.
    #[test]
    fn wide_passes_match_the_baseline() {
        const N: usize = 64;
        let mut seed = 11;
        let mut qf = vec![0f32; MAP_PIXELS];
        for _ in 0..40 {
            let (r, c, amp) = (
                lcg(&mut seed) * 224.0,
                lcg(&mut seed) * 224.0,
                lcg(&mut seed),
            );
            bump(&mut qf, r, c, amp, 2.0 + 6.0 * lcg(&mut seed));
        }
        for v in qf.iter_mut() {
            *v += 0.05 * lcg(&mut seed);
        }
        let scales = MapScales {
            quality: 1.0 / 4096.0,
            angle: 1.0 / 8192.0,
            width: 1.0,
        };
        let q16: Vec<i16> = qf.iter().map(|&v| i16::encode(v, scales.quality)).collect();
        let a: Vec<i16> = (0..MAP_PIXELS)
            .map(|i| (i * 37 % 9000) as i16 - 4500)
            .collect();
        let w: Vec<f32> = (0..MAP_PIXELS).map(|_| lcg(&mut seed)).collect();
        let mut params = vec![PostParams::default(), no_blur()];
        for (sigma, md) in [(8.0, 3), (0.7, 0), (1.3, 1), (3.0, 7)] {
            params.push(PostParams {
                quality_sigma: sigma,
                min_distance: md,
                threshold: 0.1,
                ..PostParams::default()
            });
        }
        for p in &params {
            let base = detect_body::<f32, i16, f32, N, BASELINE_LANES>;
            let wide = detect_body::<f32, i16, f32, N, 16>;
            let want = detect_copy(&qf, &a, &w, scales, p, base);
            assert!(!want.1.is_empty());
            assert_eq!(want, detect_copy(&qf, &a, &w, scales, p, wide), "{p:?}");
            let base = detect_body::<i16, i16, f32, N, BASELINE_LANES>;
            let wide = detect_body::<i16, i16, f32, N, 16>;
            let want = detect_copy(&q16, &a, &w, scales, p, base);
            assert_eq!(want, detect_copy(&q16, &a, &w, scales, p, wide), "{p:?}");
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512bw")
            {
                // SAFETY: AVX2 and AVX-512 F and BW were detected.
                let avx512: Detect<i16, N> =
                    |m, p, o| unsafe { detect_avx512::<i16, i16, f32, N>(m, p, o) };
                assert_eq!(want, detect_copy(&q16, &a, &w, scales, p, avx512), "{p:?}");
            }
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: AVX2 was detected.
                let avx2: Detect<i16, N> =
                    |m, p, o| unsafe { detect_avx2::<i16, i16, f32, N>(m, p, o) };
                assert_eq!(want, detect_copy(&q16, &a, &w, scales, p, avx2), "{p:?}");
            }
        }
    }

    #[test]
    fn fixed_point_planes_work() {
        let mut qf = vec![0f32; MAP_PIXELS];
        bump(&mut qf, 70.0, 150.0, 0.9, 5.0);
        bump(&mut qf, 150.0, 60.0, 0.6, 5.0);
        let af = vec![-0.4f32; MAP_PIXELS];
        let wf = vec![0.25f32; MAP_PIXELS];
        let want = run::<5>(&mut qf.clone(), &af, &wf, &PostParams::default()).unwrap();
        assert_eq!(want.len(), 2);

        let scales = MapScales {
            quality: 1.0 / 16384.0,
            angle: 1.0 / 8192.0,
            width: 1.0 / 16384.0,
        };
        let mut q16: Vec<i16> = qf.iter().map(|&v| i16::encode(v, scales.quality)).collect();
        let a16: Vec<i16> = af.iter().map(|&v| i16::encode(v, scales.angle)).collect();
        let w8: Vec<i8> = wf.iter().map(|&v| i8::encode(v, 1.0 / 127.0)).collect();
        let mut maps = GraspMaps {
            quality: &mut q16,
            angle: &a16,
            width: &w8,
            scales: MapScales {
                width: 1.0 / 127.0,
                ..scales
            },
        };
        let mut got: heapless::Vec<Grasp, 5> = heapless::Vec::new();
        detect_grasps(&mut maps, &PostParams::default(), &mut got).unwrap();
        assert_eq!(got.len(), 2);
        for (g, w) in got.iter().zip(&want) {
            assert_eq!((g.row, g.col), (w.row, w.col));
            assert!((g.quality - w.quality).abs() < 1e-3);
            assert!((g.angle - w.angle).abs() < 1e-3);
            assert!((g.length - w.length).abs() < 150.0 / 127.0);
        }

        // i8 quality: coarse, with plateaus at the top of each bump; still finds both.
        let qs = 1.0 / 127.0;
        let mut q8: Vec<i8> = qf.iter().map(|&v| i8::encode(v, qs)).collect();
        let mut maps = GraspMaps {
            quality: &mut q8,
            angle: &a16,
            width: &w8,
            scales: MapScales {
                quality: qs,
                width: 1.0 / 127.0,
                ..scales
            },
        };
        detect_grasps(&mut maps, &PostParams::default(), &mut got).unwrap();
        assert_eq!(got.len(), 2);
        assert!((got[0].row - 70.0).abs() <= 2.0 && (got[0].col - 150.0).abs() <= 2.0);
        assert!((got[1].row - 150.0).abs() <= 2.0 && (got[1].col - 60.0).abs() <= 2.0);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let z = vec![0f32; MAP_PIXELS];
        let p = PostParams::default();
        let mut q = vec![0f32; MAP_PIXELS - 1];
        assert_eq!(
            run::<5>(&mut q, &z, &z, &p),
            Err(PostError::PlaneLength {
                plane: Plane::Quality,
                expected: MAP_PIXELS,
                found: MAP_PIXELS - 1
            })
        );
        let mut q = vec![0f32; MAP_PIXELS];
        assert!(matches!(
            run::<5>(&mut q, &z[1..], &z, &p),
            Err(PostError::PlaneLength {
                plane: Plane::Angle,
                ..
            })
        ));
        assert!(matches!(
            run::<5>(&mut q, &z, &[], &p),
            Err(PostError::PlaneLength {
                plane: Plane::Width,
                ..
            })
        ));
        let bad = |f: fn(&mut PostParams)| {
            let mut p = PostParams::default();
            f(&mut p);
            run::<5>(&mut vec![0f32; MAP_PIXELS], &z, &z, &p)
        };
        assert_eq!(
            bad(|p| p.quality_sigma = f32::NAN),
            Err(PostError::InvalidParam(Param::QualitySigma))
        );
        assert_eq!(
            bad(|p| p.angle_sigma = -1.0),
            Err(PostError::InvalidParam(Param::AngleSigma))
        );
        assert_eq!(
            bad(|p| p.width_sigma = f32::INFINITY),
            Err(PostError::InvalidParam(Param::WidthSigma))
        );
        assert_eq!(
            bad(|p| p.truncate = f32::NAN),
            Err(PostError::InvalidParam(Param::Truncate))
        );
        assert_eq!(
            bad(|p| p.threshold = f32::NAN),
            Err(PostError::InvalidParam(Param::Threshold))
        );
        assert_eq!(
            bad(|p| p.width_scale = f32::NAN),
            Err(PostError::InvalidParam(Param::WidthScale))
        );
        assert_eq!(
            bad(|p| p.quality_sigma = 9.0),
            Err(PostError::KernelTooLarge {
                param: Param::QualitySigma,
                radius: 36
            })
        );
        assert!(matches!(
            bad(|p| p.truncate = 1e30),
            Err(PostError::KernelTooLarge { .. })
        ));
        // NaN maps are no error and give no peaks.
        let mut q = vec![f32::NAN; MAP_PIXELS];
        assert!(run::<5>(&mut q, &z, &z, &p).unwrap().is_empty());
    }
}
