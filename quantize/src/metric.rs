//! The grasp-rectangle metric, as the reference (GG-CNN's `GraspRectangle.iou` and
//! `Grasp.max_iou`, which TF-Grasp uses unchanged) computes it.
//!
//! A detection is correct when its rectangle has IoU > 0.25 with some ground-truth
//! rectangle whose angle is within 30 degrees of its own (angles compared modulo pi).
//! A pair whose angles differ by more counts as IoU 0, so [`Score::best_iou`] is the
//! reference's `max_iou`.
//!
//! Rectangles are `[[row, col]; 4]`. Arithmetic is `f64`, like numpy's.

use tfgrasp_core::Grasp;

/// A rectangle, corners `(row, col)` in the 224x224 network frame.
pub type Rect = [[f32; 2]; 4];

/// IoU threshold above which a detection counts as correct.
pub const IOU_THRESHOLD: f64 = 0.25;
/// Largest angle difference (radians) of a matching ground truth.
pub const ANGLE_THRESHOLD: f64 = core::f64::consts::PI / 6.0;

/// How the overlap of two rectangles is measured.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum IouMethod {
    /// The reference's: both rectangles filled with scikit-image `draw.polygon` and pixels
    /// counted. Use this to compare with published numbers.
    #[default]
    Rasterised,
    /// Exact area of the polygon intersection over the area of the union.
    Exact,
}

/// Verdict for one detection (or the best of several).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Score {
    /// IoU above [`IOU_THRESHOLD`] with an angle-matching ground truth.
    pub correct: bool,
    /// Largest IoU with any ground truth, counting angle mismatches as 0.
    pub best_iou: f32,
}

/// Python's float `%` (the result has the divisor's sign).
fn py_mod(a: f64, b: f64) -> f64 {
    let m = a % b;
    if m != 0.0 && ((m < 0.0) != (b < 0.0)) {
        m + b
    } else {
        m
    }
}

fn rect_angle_f64(r: &[[f64; 2]; 4]) -> f64 {
    let dx = r[1][1] - r[0][1];
    let dy = r[1][0] - r[0][0];
    let half_pi = core::f64::consts::FRAC_PI_2;
    py_mod((-dy).atan2(dx) + half_pi, core::f64::consts::PI) - half_pi
}

/// Angle of a rectangle's first edge (corner 0 to corner 1) to the image horizontal, image
/// y pointing down, in `[-pi/2, pi/2)`: GG-CNN's `GraspRectangle.angle`.
pub fn rect_angle(r: &Rect) -> f32 {
    rect_angle_f64(&widen(r)) as f32
}

fn widen(r: &Rect) -> [[f64; 2]; 4] {
    r.map(|p| [p[0] as f64, p[1] as f64])
}

/// The reference's test: angles differing by more than 30 degrees (modulo pi) never match.
fn angles_match(a: f64, b: f64) -> bool {
    let half_pi = core::f64::consts::FRAC_PI_2;
    (py_mod(a - b + half_pi, core::f64::consts::PI) - half_pi).abs() <= ANGLE_THRESHOLD
}

/// A detection's rectangle computed as the reference computes it from the network's
/// `float32` outputs: the grasp's angle, length and jaw size are numpy `float32` scalars,
/// so `cos`/`sin` and the half-length products are `float32`, and adding them to the
/// integer centre promotes to `float64` (`Grasp.as_gr`). The formula is
/// [`Grasp::corners`]'s.
pub fn detection_corners(g: &Grasp) -> [[f64; 2]; 4] {
    let (dy, dx) = ((g.angle as f64).sin() as f32, (g.angle as f64).cos() as f32);
    let half = g.length / 2.0;
    let (row, col) = (g.row as f64, g.col as f64);
    let (r1, c1) = (row + (half * dy) as f64, col - (half * dx) as f64);
    let (r2, c2) = (row - (half * dy) as f64, col + (half * dx) as f64);
    let j = g.jaw / 2.0;
    let (jx, jy) = ((j * dx) as f64, (j * dy) as f64);
    [
        [r1 - jx, c1 - jy],
        [r2 - jx, c2 - jy],
        [r2 + jx, c2 + jy],
        [r1 + jx, c1 + jy],
    ]
}

/// scikit-image's `point_in_polygon` (O'Rourke's crossing test, `skimage/_shared/geometry`):
/// non-zero for inside, on a vertex (within 1e-12) or on an edge. `xp`/`yp` are columns
/// and rows; `(x, y)` is the pixel `(col, row)`.
fn point_in_polygon(xp: &[f64; 4], yp: &[f64; 4], x: f64, y: f64) -> bool {
    const EPS: f64 = 1e-12;
    let n = xp.len();
    let mut x1 = xp[n - 1] - x;
    let mut y1 = yp[n - 1] - y;
    let (mut r_cross, mut l_cross) = (0u32, 0u32);
    for i in 0..n {
        let x0 = xp[i] - x;
        let y0 = yp[i] - y;
        if -EPS < x0 && x0 < EPS && -EPS < y0 && y0 < EPS {
            return true; // vertex
        }
        if (y0 > 0.0) != (y1 > 0.0) && (x0 * y1 - x1 * y0) / (y1 - y0) > 0.0 {
            r_cross += 1;
        }
        if (y0 < 0.0) != (y1 < 0.0) && (x0 * y1 - x1 * y0) / (y1 - y0) < 0.0 {
            l_cross += 1;
        }
        x1 = x0;
        y1 = y0;
    }
    // Odd parity on either side: inside, or on an edge when they differ.
    (r_cross & 1) == 1 || (l_cross & 1) == 1
}

/// Pixels of scikit-image `draw.polygon(rows, cols)`: integer `(row, col)` with
/// `row in int(max(0, min)) ..= ceil(max)` (same for columns) that pass the
/// point-in-polygon test. Returned as a bounding box and a row-major mask.
struct Raster {
    r0: i64,
    c0: i64,
    rows: i64,
    cols: i64,
    mask: Vec<bool>,
    count: usize,
}

/// Largest raster side considered; rectangles in the 224 frame are far smaller, and a
/// bound keeps garbage input from allocating without limit.
const MAX_RASTER_SIDE: f64 = 1.0e4;

fn rasterise(r: &[[f64; 2]; 4]) -> Raster {
    let empty = Raster {
        r0: 0,
        c0: 0,
        rows: 0,
        cols: 0,
        mask: Vec::new(),
        count: 0,
    };
    let yp = r.map(|p| p[0]);
    let xp = r.map(|p| p[1]);
    if yp.iter().chain(xp.iter()).any(|v| !v.is_finite()) {
        return empty;
    }
    let fold = |v: &[f64; 4]| {
        v.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
                (lo.min(x), hi.max(x))
            })
    };
    let ((rmin, rmax), (cmin, cmax)) = (fold(&yp), fold(&xp));
    if rmax.ceil() > MAX_RASTER_SIDE || cmax.ceil() > MAX_RASTER_SIDE {
        return empty;
    }
    // Python's int() truncates; after max(0, .) that is floor.
    let (r0, r1) = (rmin.max(0.0) as i64, rmax.ceil() as i64);
    let (c0, c1) = (cmin.max(0.0) as i64, cmax.ceil() as i64);
    if r1 < r0 || c1 < c0 {
        return empty;
    }
    let (rows, cols) = (r1 - r0 + 1, c1 - c0 + 1);
    let mut mask = vec![false; (rows * cols) as usize];
    let mut count = 0;
    for rr in 0..rows {
        for cc in 0..cols {
            if point_in_polygon(&xp, &yp, (c0 + cc) as f64, (r0 + rr) as f64) {
                mask[(rr * cols + cc) as usize] = true;
                count += 1;
            }
        }
    }
    Raster {
        r0,
        c0,
        rows,
        cols,
        mask,
        count,
    }
}

impl Raster {
    fn get(&self, r: i64, c: i64) -> bool {
        let (rr, cc) = (r - self.r0, c - self.c0);
        rr >= 0
            && cc >= 0
            && rr < self.rows
            && cc < self.cols
            && self.mask[(rr * self.cols + cc) as usize]
    }
}

fn iou_rasterised_f64(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    let (ra, rb) = (rasterise(a), rasterise(b));
    // GG-CNN: `rr1.max()` of an empty polygon raises, and `iou` returns 0.
    if ra.count == 0 || rb.count == 0 {
        return 0.0;
    }
    let mut inter = 0usize;
    for rr in 0..ra.rows {
        for cc in 0..ra.cols {
            if ra.mask[(rr * ra.cols + cc) as usize] && rb.get(ra.r0 + rr, ra.c0 + cc) {
                inter += 1;
            }
        }
    }
    let union = ra.count + rb.count - inter;
    inter as f64 / union as f64
}

/// IoU of two rectangles as the reference rasterises them (no angle test).
pub fn iou_rasterised(a: &Rect, b: &Rect) -> f32 {
    iou_rasterised_f64(&widen(a), &widen(b)) as f32
}

fn signed_area(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % n]);
            a[1] * b[0] - b[1] * a[0]
        })
        .sum::<f64>()
        / 2.0
}

/// Sutherland-Hodgman clipping of `subject` by the convex, counter-clockwise (in
/// `(col, row)` axes) polygon `clip`.
fn clip_convex(subject: &[[f64; 2]], clip: &[[f64; 2]]) -> Vec<[f64; 2]> {
    // Points are (row, col); "x" = col, "y" = row.
    let side = |a: [f64; 2], b: [f64; 2], p: [f64; 2]| {
        (b[1] - a[1]) * (p[0] - a[0]) - (b[0] - a[0]) * (p[1] - a[1])
    };
    let mut out: Vec<[f64; 2]> = subject.to_vec();
    for i in 0..clip.len() {
        if out.is_empty() {
            break;
        }
        let (a, b) = (clip[i], clip[(i + 1) % clip.len()]);
        let input = core::mem::take(&mut out);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            let (sp, sq) = (side(a, b, p), side(a, b, q));
            if sp >= 0.0 {
                out.push(p);
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                let t = sp / (sp - sq);
                out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
    }
    out
}

fn iou_exact_f64(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> f64 {
    if a.iter().chain(b.iter()).flatten().any(|v| !v.is_finite()) {
        return 0.0;
    }
    let ccw = |r: &[[f64; 2]; 4]| {
        let mut v = r.to_vec();
        if signed_area(&v) < 0.0 {
            v.reverse();
        }
        v
    };
    let (pa, pb) = (ccw(a), ccw(b));
    let (area_a, area_b) = (signed_area(&pa), signed_area(&pb));
    let inter = signed_area(&clip_convex(&pa, &pb)).max(0.0);
    let union = area_a + area_b - inter;
    if union <= 0.0 {
        0.0
    } else {
        inter / union
    }
}

/// Exact IoU of two convex quadrilaterals (either winding) by polygon clipping, no angle
/// test. A non-convex quadrilateral is clipped as if convex.
pub fn iou_exact(a: &Rect, b: &Rect) -> f32 {
    iou_exact_f64(&widen(a), &widen(b)) as f32
}

fn gated_iou(det: &[[f64; 2]; 4], gt: &[[f64; 2]; 4], method: IouMethod) -> f64 {
    if !angles_match(rect_angle_f64(det), rect_angle_f64(gt)) {
        return 0.0;
    }
    match method {
        IouMethod::Rasterised => iou_rasterised_f64(det, gt),
        IouMethod::Exact => iou_exact_f64(det, gt),
    }
}

fn score_corners(det: &[[f64; 2]; 4], ground_truth: &[Rect], method: IouMethod) -> Score {
    let best = ground_truth
        .iter()
        .map(|gt| gated_iou(det, &widen(gt), method))
        .fold(0.0f64, f64::max);
    Score {
        correct: best > IOU_THRESHOLD,
        best_iou: best as f32,
    }
}

/// Scores one detection (its rectangle from [`detection_corners`]) against the ground
/// truth.
pub fn score(grasp: &Grasp, ground_truth: &[Rect], iou: IouMethod) -> Score {
    score_corners(&detection_corners(grasp), ground_truth, iou)
}

/// Scores a detection given directly as a rectangle.
pub fn score_rect(rect: &Rect, ground_truth: &[Rect], iou: IouMethod) -> Score {
    score_corners(&widen(rect), ground_truth, iou)
}

/// Scores the first `n` detections (strongest first): correct if any of them is, and
/// `best_iou` the largest among them. `n = 1` is the standard protocol; the authors'
/// training script reported `n = 2`.
pub fn score_top_n(grasps: &[Grasp], ground_truth: &[Rect], n: usize, iou: IouMethod) -> Score {
    grasps
        .iter()
        .take(n)
        .map(|g| score(g, ground_truth, iou))
        .fold(
            Score {
                correct: false,
                best_iou: 0.0,
            },
            |acc, s| Score {
                correct: acc.correct || s.correct,
                best_iou: acc.best_iou.max(s.best_iou),
            },
        )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axis_rect(r0: f32, c0: f32, r1: f32, c1: f32) -> Rect {
        [[r0, c0], [r0, c1], [r1, c1], [r1, c0]]
    }

    #[test]
    fn polygon_includes_edges_like_skimage() {
        // skimage.draw.polygon([0, 0, 2, 2], [0, 3, 3, 0]) covers the closed 3x4 block.
        let r = rasterise(&widen(&axis_rect(0.0, 0.0, 2.0, 3.0)));
        assert_eq!(r.count, 12);
        // Shifted by half a pixel: rows 1..=2, cols 1..=3 strictly inside -> 2x3.
        let r = rasterise(&widen(&axis_rect(0.5, 0.5, 2.5, 3.5)));
        assert_eq!(r.count, 6);
    }

    #[test]
    fn negative_coordinates_are_not_drawn() {
        let r = rasterise(&widen(&axis_rect(-5.0, -5.0, 1.0, 1.0)));
        assert_eq!(r.count, 4);
        let r = rasterise(&widen(&axis_rect(-5.0, -5.0, -1.0, -1.0)));
        assert_eq!(r.count, 0);
    }

    #[test]
    fn iou_of_identical_and_disjoint() {
        let a = axis_rect(10.0, 10.0, 20.0, 30.0);
        assert_eq!(iou_rasterised(&a, &a), 1.0);
        assert!((iou_exact(&a, &a) - 1.0).abs() < 1e-6);
        let b = axis_rect(40.0, 40.0, 50.0, 50.0);
        assert_eq!(iou_rasterised(&a, &b), 0.0);
        assert_eq!(iou_exact(&a, &b), 0.0);
        // Half overlap along columns: exact 10x10 / 10x30 = 1/3.
        let c = axis_rect(10.0, 20.0, 20.0, 40.0);
        assert!((iou_exact(&a, &c) - 1.0 / 3.0).abs() < 1e-6);
        // Rasterised: 11x11 shared of 11x21 + 11x21 - 11x11.
        let want = 121.0 / (231.0 + 231.0 - 121.0);
        assert!((iou_rasterised(&a, &c) - want).abs() < 1e-6);
        // Winding does not matter.
        let mut rev = c;
        rev.reverse();
        assert!((iou_exact(&a, &rev) - 1.0 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn angles() {
        let horiz = axis_rect(0.0, 0.0, 5.0, 10.0);
        assert!(rect_angle(&horiz).abs() < 1e-7);
        // First edge going up-right (row decreasing): positive angle.
        let up: Rect = [[10.0, 0.0], [0.0, 10.0], [5.0, 15.0], [15.0, 5.0]];
        assert!((rect_angle(&up) - core::f32::consts::FRAC_PI_4).abs() < 1e-6);
        // Vertical maps to -pi/2 (range [-pi/2, pi/2)).
        let vert: Rect = [[10.0, 0.0], [0.0, 0.0], [0.0, 5.0], [10.0, 5.0]];
        assert!((rect_angle(&vert) + core::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert!(angles_match(1.5, -1.5));
        assert!(!angles_match(0.0, 0.6));
    }

    #[test]
    fn detection_corners_agree_with_core() {
        let g = Grasp {
            row: 118.0,
            col: 115.0,
            angle: -0.3,
            length: 44.5,
            jaw: 22.25,
            quality: 0.9,
        };
        let a = detection_corners(&g);
        let b = g.corners();
        for (p, q) in a.iter().zip(b.iter()) {
            assert!((p[0] - q[0] as f64).abs() < 1e-4 && (p[1] - q[1] as f64).abs() < 1e-4);
        }
    }

    #[test]
    fn score_gates_on_angle() {
        let g = Grasp {
            row: 50.0,
            col: 50.0,
            angle: 0.0,
            length: 40.0,
            jaw: 20.0,
            quality: 1.0,
        };
        let same = g.corners();
        let s = score(&g, &[same], IouMethod::Rasterised);
        assert!(s.correct && s.best_iou > 0.9);
        let turned = Grasp { angle: 1.0, ..g }.corners();
        let s = score(&g, &[turned], IouMethod::Exact);
        assert!(!s.correct && s.best_iou == 0.0);
        let s = score_top_n(
            &[Grasp { angle: 1.0, ..g }, g],
            &[same],
            2,
            IouMethod::Rasterised,
        );
        assert!(s.correct);
        let s = score_top_n(
            &[Grasp { angle: 1.0, ..g }, g],
            &[same],
            1,
            IouMethod::Rasterised,
        );
        assert!(!s.correct);
    }

    #[test]
    fn garbage_does_not_panic() {
        let nan: Rect = [[f32::NAN; 2]; 4];
        let big: Rect = [[1e30, 1e30], [1e30, 0.0], [0.0, 0.0], [0.0, 1e30]];
        let a = axis_rect(0.0, 0.0, 3.0, 3.0);
        for r in [nan, big] {
            assert_eq!(iou_rasterised(&a, &r), 0.0);
            let _ = iou_exact(&a, &r);
            let _ = rect_angle(&r);
        }
    }
}
