//! Where to put the 224x224 crop in a depth frame: on the largest thing standing on
//! the table that the hand can close across, as a user pointing a wrist camera at a
//! table would centre it.
//!
//! [`object_centre`] fits the table as a plane `depth = a + b row + c col` to a grid
//! of valid depths, trimming points that stand above it, then finds the 4-connected
//! patches of grid points at least [`MIN_HEIGHT_M`] nearer than the plane and returns
//! the centroid of the largest. With a [`Hand`], patches wider than it opens come
//! second: a patch's width is that of the strip with its second moment across its
//! narrowest direction (`sqrt(12 var)`, exact for a rectangle, 13% short for a disc),
//! converted to metres at its mean depth. Frames with too few valid depths, or with
//! nothing standing on the table, give `None` (the caller keeps its default crop).

use crate::frame::DepthImage;

/// Grid step (pixels) at which the frame is sampled.
pub const STEP: usize = 4;
/// How far above the fitted table a point must be to count as an object (m).
pub const MIN_HEIGHT_M: f64 = 0.008;
/// Smallest object patch, in grid points (16 pixels each).
pub const MIN_POINTS: usize = 8;
/// Plane-fit rounds; each drops the points standing above the last fit.
const ROUNDS: usize = 4;

/// What the crop prefers objects narrow enough for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hand {
    /// The camera's focal length (pixels).
    pub fx: f64,
    /// The widest object the hand closes across with its clearance (m).
    pub max_width_m: f64,
}

/// The centroid `(row, col)` of the largest object on the table, in frame
/// pixels; with `hand`, of the largest that is no wider than it takes, if any is.
pub fn object_centre(depth: &DepthImage, hand: Option<&Hand>) -> Option<(i64, i64)> {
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
    let patches: Vec<Patch> = patches(&above, &grid, gw, gh)
        .into_iter()
        .filter(|p| p.points >= MIN_POINTS)
        .collect();
    let fits = |p: &&Patch| {
        hand.is_none_or(|h| {
            let depth = p.depth_sum / p.points as f64;
            p.width_grid() * STEP as f64 * depth / h.fx <= h.max_width_m
        })
    };
    let best = first_largest(patches.iter().filter(fits)).or(first_largest(patches.iter()))?;
    let (r, c) = best.centroid();
    let at = |v: f64| (v * STEP as f64 + (STEP / 2) as f64).round() as i64;
    Some((at(r), at(c)))
}

/// The first of the patches with the most points, in scan order.
fn first_largest<'p>(patches: impl Iterator<Item = &'p Patch>) -> Option<&'p Patch> {
    patches.fold(None, |best: Option<&Patch>, p| {
        if best.is_none_or(|b| p.points > b.points) {
            Some(p)
        } else {
            best
        }
    })
}

/// A 4-connected patch of grid points: their count and moments.
#[derive(Clone, Copy, Debug, Default)]
struct Patch {
    points: usize,
    /// Sums of row, col, row², col², row x col (grid units) and depth (m).
    sum: [f64; 5],
    depth_sum: f64,
}

impl Patch {
    fn add(&mut self, r: usize, c: usize, depth: f64) {
        let (r, c) = (r as f64, c as f64);
        self.points += 1;
        for (s, v) in self.sum.iter_mut().zip([r, c, r * r, c * c, r * c]) {
            *s += v;
        }
        self.depth_sum += depth;
    }

    fn centroid(&self) -> (f64, f64) {
        let n = self.points as f64;
        (self.sum[0] / n, self.sum[1] / n)
    }

    /// Width across the narrowest direction (grid units): `sqrt(12 var)` of the
    /// points' spread along it, plus one point.
    fn width_grid(&self) -> f64 {
        let n = self.points as f64;
        let (mr, mc) = self.centroid();
        let vr = self.sum[2] / n - mr * mr;
        let vc = self.sum[3] / n - mc * mc;
        let cov = self.sum[4] / n - mr * mc;
        let least = (vr + vc) / 2.0 - (((vr - vc) / 2.0).powi(2) + cov * cov).sqrt();
        (12.0 * least.max(0.0)).sqrt() + 1.0
    }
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

/// The 4-connected patches of `mask` (depths from `grid`).
fn patches(mask: &[bool], grid: &[f64], gw: usize, gh: usize) -> Vec<Patch> {
    let mut seen = vec![false; mask.len()];
    let mut stack = Vec::new();
    let mut out = Vec::new();
    for start in 0..mask.len() {
        if !mask[start] || seen[start] {
            continue;
        }
        let mut patch = Patch::default();
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (r, c) = (i / gw, i % gw);
            patch.add(r, c, grid[i]);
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
        out.push(patch);
    }
    out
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
        let (r, c) = object_centre(&depth, None).unwrap();
        assert!((r - 130).abs() <= 3 && (c - 440).abs() <= 3, "{r},{c}");
    }

    #[test]
    fn ignores_holes_and_picks_the_bigger_of_two() {
        let mut depth = scene(&[(50, 50, 30, 30, 0.03), (250, 300, 90, 120, 0.02)]);
        for p in depth.metres.iter_mut().step_by(7) {
            *p = f32::NAN;
        }
        let (r, c) = object_centre(&depth, None).unwrap();
        assert!((r - 295).abs() <= 3 && (c - 360).abs() <= 3, "{r},{c}");
    }

    #[test]
    fn with_a_hand_prefers_the_largest_object_it_closes_across() {
        // About 1 mm a pixel at 0.6 m with fx = 600: a 150 mm square and a
        // 40 mm x 120 mm bar.
        let depth = scene(&[(50, 50, 150, 150, 0.04), (300, 400, 40, 120, 0.04)]);
        let hand = Hand {
            fx: 600.0,
            max_width_m: 0.07,
        };
        let (r, c) = object_centre(&depth, Some(&hand)).unwrap();
        assert!((r - 320).abs() <= 3 && (c - 460).abs() <= 3, "{r},{c}");
        let (r, c) = object_centre(&depth, None).unwrap();
        assert!((r - 125).abs() <= 3 && (c - 125).abs() <= 3, "{r},{c}");
        // Nothing narrow enough: the largest.
        let tiny_hand = Hand {
            max_width_m: 0.02,
            ..hand
        };
        assert_eq!(
            object_centre(&depth, Some(&tiny_hand)),
            object_centre(&depth, None)
        );
    }

    #[test]
    fn nothing_on_the_table_or_nothing_valid_gives_none() {
        assert_eq!(object_centre(&scene(&[]), None), None);
        // Flatter than MIN_HEIGHT_M.
        assert_eq!(
            object_centre(&scene(&[(100, 100, 80, 80, 0.004)]), None),
            None
        );
        let mut holes = scene(&[(100, 100, 80, 80, 0.05)]);
        holes.metres.iter_mut().for_each(|d| *d = f32::NAN);
        assert_eq!(object_centre(&holes, None), None);
        let tiny = DepthImage {
            width: 5,
            height: 5,
            metres: vec![0.5; 25],
        };
        assert_eq!(object_centre(&tiny, None), None);
        let short = DepthImage {
            width: 64,
            height: 64,
            metres: vec![0.5; 10],
        };
        assert_eq!(object_centre(&short, None), None);
    }
}
