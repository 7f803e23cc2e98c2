//! Where to put the 224x224 crop in a depth frame: on the largest thing standing on
//! the table, as a user pointing a wrist camera at a table would centre it.
//!
//! [`object_centre`] fits the table as a plane `depth = a + b row + c col` to a grid
//! of valid depths, trimming points that stand above it, then takes the largest
//! 4-connected patch of grid points at least [`MIN_HEIGHT_M`] nearer than the plane
//! and returns its centroid. Frames with too few valid depths, or with nothing
//! standing on the table, give `None` (the caller keeps its default crop).

use crate::frame::DepthImage;

/// Grid step (pixels) at which the frame is sampled.
pub const STEP: usize = 4;
/// How far above the fitted table a point must be to count as an object (m).
pub const MIN_HEIGHT_M: f64 = 0.008;
/// Smallest object patch, in grid points (16 pixels each).
pub const MIN_POINTS: usize = 8;
/// Plane-fit rounds; each drops the points standing above the last fit.
const ROUNDS: usize = 4;

/// The centroid `(row, col)` of the largest object on the table, in frame pixels.
pub fn object_centre(depth: &DepthImage) -> Option<(i64, i64)> {
    let (gw, gh) = (depth.width / STEP, depth.height / STEP);
    if gw < 2 || gh < 2 || depth.metres.len() < depth.width * depth.height {
        return None;
    }
    // Grid samples: (row, col, depth) of valid pixels, NaN where invalid.
    let mut grid = vec![f64::NAN; gw * gh];
    for gr in 0..gh {
        for gc in 0..gw {
            let (r, c) = (gr * STEP + STEP / 2, gc * STEP + STEP / 2);
            let d = f64::from(depth.metres[r * depth.width + c]);
            if d.is_finite() && d > 0.0 {
                grid[gr * gw + gc] = d;
            }
        }
    }
    let plane = fit_table(&grid, gw, gh)?;
    let above: Vec<bool> = (0..gw * gh)
        .map(|i| {
            let d = grid[i];
            d.is_finite() && d < plane_at(&plane, i / gw, i % gw) - MIN_HEIGHT_M
        })
        .collect();
    let (count, sum_r, sum_c) = largest_patch(&above, gw, gh)?;
    if count < MIN_POINTS {
        return None;
    }
    let mean = |sum: usize| (sum as f64 / count as f64) * STEP as f64 + (STEP / 2) as f64;
    Some((mean(sum_r).round() as i64, mean(sum_c).round() as i64))
}

/// Plane coefficients `[a, b, c]`: depth = a + b * row + c * col (grid units).
type Plane = [f64; 3];

fn plane_at(p: &Plane, row: usize, col: usize) -> f64 {
    p[0] + p[1] * row as f64 + p[2] * col as f64
}

/// The table plane: least squares over valid grid points, refitted without the
/// points that stand above the previous fit.
fn fit_table(grid: &[f64], gw: usize, gh: usize) -> Option<Plane> {
    let mut plane: Option<Plane> = None;
    for _ in 0..ROUNDS {
        let mut ata = [[0.0f64; 3]; 3];
        let mut atb = [0.0f64; 3];
        let mut n = 0usize;
        for gr in 0..gh {
            for gc in 0..gw {
                let d = grid[gr * gw + gc];
                if !d.is_finite() {
                    continue;
                }
                if let Some(p) = &plane {
                    if d < plane_at(p, gr, gc) - MIN_HEIGHT_M / 2.0 {
                        continue;
                    }
                }
                let x = [1.0, gr as f64, gc as f64];
                for i in 0..3 {
                    for j in 0..3 {
                        ata[i][j] += x[i] * x[j];
                    }
                    atb[i] += x[i] * d;
                }
                n += 1;
            }
        }
        if n < 3 {
            return plane;
        }
        plane = Some(solve3(ata, atb)?);
    }
    plane
}

/// Solves the 3x3 system by Cramer's rule; `None` if it is (nearly) singular.
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&a);
    let scale = a[0][0].abs() * a[1][1].abs() * a[2][2].abs();
    if !d.is_finite() || d.abs() <= 1e-12 * scale {
        return None;
    }
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let mut m = a;
        for i in 0..3 {
            m[i][k] = b[i];
        }
        *o = det(&m) / d;
    }
    Some(out)
}

/// The largest 4-connected patch of `mask`: (points, sum of rows, sum of cols).
fn largest_patch(mask: &[bool], gw: usize, gh: usize) -> Option<(usize, usize, usize)> {
    let mut seen = vec![false; mask.len()];
    let mut stack = Vec::new();
    let mut best: Option<(usize, usize, usize)> = None;
    for start in 0..mask.len() {
        if !mask[start] || seen[start] {
            continue;
        }
        let (mut n, mut sr, mut sc) = (0, 0, 0);
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (r, c) = (i / gw, i % gw);
            n += 1;
            sr += r;
            sc += c;
            let mut visit = |j: usize| {
                if mask[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if r > 0 {
                visit(i - gw);
            }
            if r + 1 < gh {
                visit(i + gw);
            }
            if c > 0 {
                visit(i - 1);
            }
            if c + 1 < gw {
                visit(i + 1);
            }
        }
        if best.is_none_or(|(bn, _, _)| n > bn) {
            best = Some((n, sr, sc));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 640x480 tilted table at about 0.6 m with axis-aligned boxes
    /// `(top, left, height_px, width_px, height_m)` standing on it.
    fn scene(boxes: &[(usize, usize, usize, usize, f32)]) -> DepthImage {
        let (w, h) = (640, 480);
        let mut metres = vec![0.0f32; w * h];
        for r in 0..h {
            for c in 0..w {
                let mut d = 0.6 + 0.0002 * r as f32 - 0.00005 * c as f32;
                for &(t, l, bh, bw, z) in boxes {
                    if (t..t + bh).contains(&r) && (l..l + bw).contains(&c) {
                        d -= z;
                    }
                }
                metres[r * w + c] = d;
            }
        }
        DepthImage {
            width: w,
            height: h,
            metres,
        }
    }

    #[test]
    fn finds_the_largest_object_on_a_tilted_table() {
        let depth = scene(&[(100, 400, 60, 80, 0.04), (300, 100, 20, 20, 0.05)]);
        let (r, c) = object_centre(&depth).unwrap();
        assert!((r - 130).abs() <= 3 && (c - 440).abs() <= 3, "{r},{c}");
    }

    #[test]
    fn ignores_holes_and_picks_the_bigger_of_two() {
        let mut depth = scene(&[(50, 50, 30, 30, 0.03), (250, 300, 90, 120, 0.02)]);
        for p in depth.metres.iter_mut().step_by(7) {
            *p = f32::NAN;
        }
        let (r, c) = object_centre(&depth).unwrap();
        assert!((r - 295).abs() <= 3 && (c - 360).abs() <= 3, "{r},{c}");
    }

    #[test]
    fn nothing_on_the_table_or_nothing_valid_gives_none() {
        assert_eq!(object_centre(&scene(&[])), None);
        // Flatter than MIN_HEIGHT_M.
        assert_eq!(object_centre(&scene(&[(100, 100, 80, 80, 0.004)])), None);
        let mut holes = scene(&[(100, 100, 80, 80, 0.05)]);
        holes.metres.iter_mut().for_each(|d| *d = f32::NAN);
        assert_eq!(object_centre(&holes), None);
        let tiny = DepthImage {
            width: 5,
            height: 5,
            metres: vec![0.5; 25],
        };
        assert_eq!(object_centre(&tiny), None);
        let short = DepthImage {
            width: 64,
            height: 64,
            metres: vec![0.5; 10],
        };
        assert_eq!(object_centre(&short), None);
    }
}
