//! Fitting a detection to the depth profile under its closing line: the
//! planning step that centres the jaws on the object the line crosses and
//! opens them wide enough to clear it, from the depth frame alone.
//!
//! The network places a grasp on an object and gives it an opening, both
//! to within some pixels; a jaw that lands on the object instead of beside
//! it fails the pick. A robot that sees depth can check where the object
//! starts and ends along the closing line before it moves:
//!
//! 1. sample the depth along the closing line, one sample per pixel, out to
//!    [`ProfileParams::reach_m`] each side of the centre (at the centre's depth);
//! 2. the **support** is the farthest of those depths (the table, or the
//!    object the target stands on); a sample is **raised** if it is at least
//!    [`ProfileParams::min_height_m`] nearer the camera than the support;
//! 3. the **object run** is the run of raised samples (gaps of missing depth
//!    up to [`ProfileParams::max_gap_px`] pixels bridged) that holds the
//!    centre, or else the nearest one within the detection's own half-length;
//!    (runs narrower than [`ProfileParams::min_run_m`], such as a mug's
//!    rim, are not taken);
//! 4. if that run plus [`ProfileParams::margin_m`] a side fits in the hand's
//!    opening ([`ProfileParams::max_opening_m`]) and ends inside the sampled
//!    reach on both sides, the grasp moves to the run's middle and opens to
//!    at least the run's length plus the margin a side.
//!
//! Anything else (no valid depth, the whole line raised, nothing raised near
//! the centre, a run too wide to grasp across) means the profile shows no
//! object the hand can close on along that line; the planner then tries the
//! next detection ([`crate::sim::Simulator::evaluate`], [`crate::pipeline::Detector::detect`]).

use serde::{Deserialize, Serialize};

use crate::camera::{Intrinsics, PixelGrasp};
use crate::frame::{is_valid_depth, DepthImage};

/// Settings of [`fit_to_profile`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProfileParams {
    /// How far each side of the centre the profile is sampled (m at the centre's depth).
    pub reach_m: f64,
    /// Height above the support that makes a sample part of an object (m).
    pub min_height_m: f64,
    /// Longest run of missing depths bridged inside an object (pixels).
    pub max_gap_px: usize,
    /// Narrowest object run taken (m).
    pub min_run_m: f64,
    /// Widest object run the hand can close on (m): its stroke.
    pub max_opening_m: f64,
    /// Clearance added each side of the run to the opening (m).
    pub margin_m: f64,
}

impl Default for ProfileParams {
    fn default() -> Self {
        ProfileParams {
            reach_m: 0.06,
            min_height_m: 0.008,
            max_gap_px: 3,
            min_run_m: 0.015,
            max_opening_m: 0.08,
            margin_m: 0.005,
        }
    }
}

impl ProfileParams {
    /// The widest object the fit accepts: the stroke less the clearance each side (m).
    pub fn widest_object_m(&self) -> f64 {
        self.max_opening_m - 2.0 * self.margin_m
    }
}

/// `g` centred on, and opened to clear, the object run under its closing
/// line in `depth` (see the module docs); `None` where there is none.
pub fn fit_to_profile(
    g: &PixelGrasp,
    depth: &DepthImage,
    k: &Intrinsics,
    p: &ProfileParams,
) -> Option<PixelGrasp> {
    let (row, col, angle, length) = (
        f64::from(g.row),
        f64::from(g.col),
        f64::from(g.angle),
        f64::from(g.length),
    );
    if ![row, col, angle, length].iter().all(|v| v.is_finite()) || length < 0.0 {
        return None;
    }
    let d_centre = depth.robust_depth(col, row)?;
    let px_per_m = k.fx / d_centre;
    let reach = (p.reach_m * px_per_m).round();
    if !(1.0..=f64::from(u16::MAX)).contains(&reach) {
        return None;
    }
    let reach = reach as i64;
    let (dc, dr) = (angle.cos(), -angle.sin());
    // Sample i is t = i - reach pixels along the line: `None` outside the
    // frame, else the depth if valid. The line crosses the frame once, so
    // the samples inside it are one interval.
    let samples: Vec<Option<Option<f32>>> = (-reach..=reach)
        .map(|t| {
            let (c, r) = (col + dc * t as f64, row + dr * t as f64);
            if c < -0.5 || r < -0.5 {
                return None;
            }
            let d = depth.get(r.round() as usize, c.round() as usize)?;
            Some(Some(d).filter(|d| is_valid_depth(*d)))
        })
        .collect();
    let first_in = samples.iter().position(Option::is_some)?;
    let last_in = samples.iter().rposition(Option::is_some)?;
    let samples: Vec<Option<f32>> = samples.into_iter().map(Option::flatten).collect();
    let support = samples.iter().flatten().copied().fold(f32::NAN, f32::max);
    if !support.is_finite() {
        return None;
    }
    let raised_below = f64::from(support) - p.min_height_m;
    let raised: Vec<Option<bool>> = samples
        .iter()
        .map(|d| d.map(|d| f64::from(d) <= raised_below))
        .collect();
    let min_run = p.min_run_m * px_per_m;
    let runs = object_runs(&raised, p.max_gap_px);
    let centre = reach as usize;
    let half = (length / 2.0).max(1.0);
    let distance = |&(lo, hi): &(usize, usize)| {
        if lo <= centre && centre <= hi {
            0.0
        } else {
            (lo as f64 - centre as f64)
                .abs()
                .min((hi as f64 - centre as f64).abs())
        }
    };
    let &(lo, hi) = runs
        .iter()
        .filter(|&&(lo, hi)| (hi - lo + 1) as f64 >= min_run)
        .filter(|run| distance(run) <= half)
        .min_by(|a, b| distance(a).total_cmp(&distance(b)))?;
    // A run that reaches the sampled ends or the frame's edge may go on beyond them.
    if lo <= first_in || hi >= last_in {
        return None;
    }
    let needed = (hi - lo + 1) as f64 + 2.0 * p.margin_m * px_per_m;
    if needed > p.max_opening_m * px_per_m {
        return None;
    }
    let mid = (lo + hi) as f64 / 2.0 - reach as f64;
    let opening = needed.max(length);
    Some(PixelGrasp {
        row: (row + dr * mid) as f32,
        col: (col + dc * mid) as f32,
        length: opening as f32,
        ..*g
    })
}

/// The finite-quality grasps of `detections` in the order the planner tries
/// them: by quality, highest first; of equal qualities the later detection
/// first (the one `Iterator::max_by` takes).
pub fn by_quality(detections: &[PixelGrasp]) -> Vec<PixelGrasp> {
    let mut ranked: Vec<PixelGrasp> = detections
        .iter()
        .rev()
        .filter(|g| g.quality.is_finite())
        .copied()
        .collect();
    ranked.sort_by(|a, b| b.quality.total_cmp(&a.quality));
    ranked
}

/// A detection after the profile fit ([`fit_all`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Planned {
    /// Its index in the detections given.
    pub detection: usize,
    /// The grasp: fitted, or as detected.
    pub grasp: PixelGrasp,
    /// Whether the profile fit took it ([`fit_to_profile`] gave `Some`).
    pub fitted: bool,
}

/// `detections` each fitted where the profile allows ([`fit_to_profile`]):
/// the fitted ones first, then the others as detected, each group in the
/// order given.
pub fn fit_all(
    detections: &[PixelGrasp],
    depth: &DepthImage,
    k: &Intrinsics,
    p: &ProfileParams,
) -> Vec<Planned> {
    let mut planned: Vec<Planned> = detections
        .iter()
        .enumerate()
        .map(|(detection, g)| {
            let fit = fit_to_profile(g, depth, k, p);
            Planned {
                detection,
                grasp: fit.unwrap_or(*g),
                fitted: fit.is_some(),
            }
        })
        .collect();
    planned.sort_by_key(|d| !d.fitted);
    planned
}

/// The grasp to execute of `detections`: the first by [`by_quality`] that
/// fits the profile, fitted, else the best as detected; `None` without a
/// finite-quality detection.
pub fn plan(
    detections: &[PixelGrasp],
    depth: &DepthImage,
    k: &Intrinsics,
    p: &ProfileParams,
) -> Option<PixelGrasp> {
    fit_all(&by_quality(detections), depth, k, p)
        .first()
        .map(|d| d.grasp)
}

/// The runs `(first, last)` of `true` in `raised`, each bridging up to
/// `max_gap` consecutive missing (`None`) samples between raised ones.
fn object_runs(raised: &[Option<bool>], max_gap: usize) -> Vec<(usize, usize)> {
    let mut runs = Vec::new();
    let mut open: Option<(usize, usize)> = None;
    let mut gap = 0;
    for (i, v) in raised.iter().enumerate() {
        match v {
            Some(true) => {
                open = Some(match open {
                    Some((lo, _)) => (lo, i),
                    None => (i, i),
                });
                gap = 0;
            }
            None if open.is_some() && gap < max_gap => gap += 1,
            _ => {
                runs.extend(open.take());
                gap = 0;
            }
        }
    }
    runs.extend(open);
    runs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::fixtures::{self, SMALL as K};

    /// Table at 0.5 m with a block (depth 0.45) over columns `cols`.
    fn block(cols: std::ops::Range<usize>) -> DepthImage {
        fixtures::block(cols, |_, _| false)
    }

    fn grasp(col: f32, length: f32) -> PixelGrasp {
        PixelGrasp {
            row: 50.0,
            col,
            angle: 0.0,
            length,
            quality: 0.9,
        }
    }

    #[test]
    fn fitted_detections_come_first_and_the_plan_takes_the_best_of_them() {
        // Block over columns 45..=54; a stronger detection on the table at
        // column 20 (nothing raised under it) and a weaker one on the block.
        let depth = block(45..55);
        let p = ProfileParams::default();
        let on_table = grasp(20.0, 6.0);
        let on_block = PixelGrasp {
            quality: 0.5,
            ..grasp(50.0, 6.0)
        };
        let planned = fit_all(&[on_table, on_block], &depth, &K, &p);
        let order: Vec<(usize, bool)> = planned.iter().map(|d| (d.detection, d.fitted)).collect();
        assert_eq!(order, [(1, true), (0, false)]);
        assert_eq!(planned[1].grasp, on_table);
        assert!(planned[0].grasp.length > on_block.length);
        let executed = plan(&[on_table, on_block], &depth, &K, &p);
        assert_eq!(executed, Some(planned[0].grasp));
        // Nothing fits: the best as detected.
        assert_eq!(plan(&[on_table], &depth, &K, &p), Some(on_table));
        assert_eq!(plan(&[], &depth, &K, &p), None);
    }

    #[test]
    fn an_off_centre_grasp_moves_onto_the_block_and_opens_past_it() {
        // Block over columns 45..=54 (10 px = 4.5 cm at 0.45 m); detection
        // centred on its edge, opening 6 px.
        let depth = block(45..55);
        let p = ProfileParams::default();
        let g = fit_to_profile(&grasp(53.0, 6.0), &depth, &K, &p).unwrap();
        assert!((g.col - 49.5).abs() < 1e-4, "{g:?}");
        assert!((g.row - 50.0).abs() < 1e-4);
        let want = 10.0 + 2.0 * 0.005 * 100.0 / 0.45;
        assert!((f64::from(g.length) - want).abs() < 1e-3, "{g:?}");
        assert_eq!((g.angle, g.quality), (0.0, 0.9));
        // Beside the block (on the table, 12 px of reach), within its
        // half-length: pulled onto it.
        let g = fit_to_profile(&grasp(56.0, 6.0), &depth, &K, &p).unwrap();
        assert!((g.col - 49.5).abs() < 1e-4, "{g:?}");
        // Farther than its half-length: no fit.
        let far = grasp(58.0, 6.0);
        assert_eq!(fit_to_profile(&far, &depth, &K, &p), None);
        // Where the block reaches the end of the sampled line, it may go on
        // beyond it: no fit.
        let short = grasp(60.0, 30.0);
        assert_eq!(fit_to_profile(&short, &depth, &K, &p), None);
        // A wide detection keeps its opening.
        let g = fit_to_profile(&grasp(50.0, 40.0), &depth, &K, &p).unwrap();
        assert_eq!(g.length, 40.0);
    }

    #[test]
    fn runs_bridge_short_holes_and_split_at_long_ones() {
        let r = |s: &str| -> Vec<Option<bool>> {
            s.chars()
                .map(|c| match c {
                    '#' => Some(true),
                    '.' => Some(false),
                    _ => None,
                })
                .collect()
        };
        assert_eq!(object_runs(&r("..##?##.."), 1), vec![(2, 6)]);
        assert_eq!(object_runs(&r("..##??##.."), 1), vec![(2, 3), (6, 7)]);
        assert_eq!(object_runs(&r("##..#"), 3), vec![(0, 1), (4, 4)]);
        assert_eq!(object_runs(&r("??.."), 3), vec![]);
    }

    #[test]
    fn what_cannot_be_fitted_gives_none() {
        let p = ProfileParams::default();
        // Wider than the hand opens (20 px = 9 cm at 0.45 m).
        let g = grasp(50.0, 10.0);
        assert_eq!(fit_to_profile(&g, &block(40..60), &K, &p), None);
        // Raised all along the sampled line.
        assert_eq!(fit_to_profile(&g, &block(0..100), &K, &p), None);
        // No depth at all, non-finite and negative detections.
        let empty = DepthImage {
            width: 100,
            height: 100,
            metres: vec![f32::NAN; 100 * 100],
        };
        assert_eq!(fit_to_profile(&g, &empty, &K, &p), None);
        for bad in [
            PixelGrasp { col: f32::NAN, ..g },
            PixelGrasp { length: -1.0, ..g },
            PixelGrasp {
                angle: f32::INFINITY,
                ..g
            },
        ] {
            assert_eq!(fit_to_profile(&bad, &block(45..55), &K, &p), None);
        }
        // At the frame's edge the block may go on beyond the image: no fit.
        let edge = grasp(1.0, 4.0);
        assert_eq!(fit_to_profile(&edge, &block(0..3), &K, &p), None);
    }
}
