//! The table's surface under a 224x224 depth crop, for [`DepthNorm::TableSurface`].
//!
//! A tilted table plane seen through a pinhole camera has a depth that curves
//! across the image (a plane fit leaves most of a Cornell table's pixels more
//! than 5 mm off), so the surface is a quadratic in the normalised pixel
//! coordinates `r = row / 224`, `c = col / 224`:
//! `z = k0 + k1 r + k2 c + k3 r² + k4 c² + k5 r c`. It is fitted by least squares
//! to every [`SAMPLE_STEP`]-th pixel of every [`SAMPLE_STEP`]-th row, and refitted
//! [`ROUNDS`] - 1 times without the samples standing more than [`ABOVE_M`] above
//! (nearer the camera than) the last fit: the objects on the table. This is
//! `table_surface` of `weights/train/data.py`, whose networks are trained on
//! its output; both solve in f64 (numpy by SVD, this module by the normal
//! equations), so their surfaces agree to far below an f32 step of the input.
//!
//! [`DepthNorm::TableSurface`]: crate::config::DepthNorm::TableSurface

use crate::config::IMAGE_SIZE;

/// Spacing of the fit's samples in rows and columns, in pixels.
pub const SAMPLE_STEP: usize = 4;
/// Least-squares rounds of the fit.
pub const ROUNDS: usize = 4;
/// Samples nearer the camera than the last fit by more than this (metres) are
/// left out of the next round.
pub const ABOVE_M: f64 = 0.005;

const SIDE: usize = IMAGE_SIZE;
/// Samples per row and per column.
const SAMPLES_SIDE: usize = SIDE.div_ceil(SAMPLE_STEP);
const SAMPLES: usize = SAMPLES_SIDE * SAMPLES_SIDE;
/// Terms of the quadratic.
const TERMS: usize = 6;

/// The fitted surface: coefficients of `1, r, c, r², c², r c` (see the module
/// documentation), depth in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TableSurface {
    /// `k0..k5`.
    pub coefficients: [f64; TERMS],
}

impl TableSurface {
    /// Fits the surface to `plane`, a 224x224 row-major crop in metres whose
    /// values are all finite (holes filled). A round whose samples do not
    /// determine the six coefficients keeps the previous round's fit (the first
    /// round's fallback is the flat surface at the mean depth of the samples).
    pub fn fit(plane: &[f32; SIDE * SIDE]) -> Self {
        let sample = |i: usize| {
            let (r, c) = (
                i / SAMPLES_SIDE * SAMPLE_STEP,
                i % SAMPLES_SIDE * SAMPLE_STEP,
            );
            (basis(r, c), f64::from(plane[r * SIDE + c]))
        };
        let mut kept = [u32::MAX; SAMPLES.div_ceil(32)];
        let mut fit = Self {
            coefficients: [0.0; TERMS],
        };
        fit.coefficients[0] = (0..SAMPLES).map(|i| sample(i).1).sum::<f64>() / SAMPLES as f64;
        for _ in 0..ROUNDS {
            let mut normal = [[0.0f64; TERMS]; TERMS];
            let mut rhs = [0.0f64; TERMS];
            let mut count = 0;
            for i in (0..SAMPLES).filter(|&i| kept[i / 32] >> (i % 32) & 1 == 1) {
                let (b, z) = sample(i);
                for j in 0..TERMS {
                    rhs[j] += b[j] * z;
                    for k in 0..=j {
                        normal[j][k] += b[j] * b[k];
                    }
                }
                count += 1;
            }
            if count < TERMS {
                break;
            }
            for j in 0..TERMS {
                for k in j + 1..TERMS {
                    normal[j][k] = normal[k][j];
                }
            }
            match solve(normal, rhs) {
                Some(coefficients) => fit = Self { coefficients },
                None => break,
            }
            for i in 0..SAMPLES {
                let (b, z) = sample(i);
                let bit = 1u32 << (i % 32);
                if z - fit.at_basis(&b) > -ABOVE_M {
                    kept[i / 32] |= bit;
                } else {
                    kept[i / 32] &= !bit;
                }
            }
        }
        fit
    }

    /// The surface's depth (metres) at pixel `(row, col)` of the crop.
    #[inline]
    pub fn at(&self, row: usize, col: usize) -> f64 {
        self.at_basis(&basis(row, col))
    }

    fn at_basis(&self, b: &[f64; TERMS]) -> f64 {
        let k = &self.coefficients;
        k[0] * b[0] + k[1] * b[1] + k[2] * b[2] + k[3] * b[3] + k[4] * b[4] + k[5] * b[5]
    }
}

/// `1, r, c, r², c², r c` at pixel `(row, col)`, `r = row / 224`, `c = col / 224`.
fn basis(row: usize, col: usize) -> [f64; TERMS] {
    let (r, c) = (row as f64 / SIDE as f64, col as f64 / SIDE as f64);
    [1.0, r, c, r * r, c * c, r * c]
}

/// Solves `a x = b` by Gaussian elimination with partial pivoting; `None` when a
/// pivot is zero or negligible next to the matrix's largest entry (the samples
/// do not determine the coefficients).
fn solve(mut a: [[f64; TERMS]; TERMS], mut b: [f64; TERMS]) -> Option<[f64; TERMS]> {
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    for col in 0..TERMS {
        let pivot = (col..TERMS).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        let p = a[pivot][col].abs();
        if p.is_nan() || p <= scale * 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..TERMS {
            let f = a[row][col] / a[col][col];
            for k in col..TERMS {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0f64; TERMS];
    for row in (0..TERMS).rev() {
        let tail: f64 = (row + 1..TERMS).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - tail) / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A curved table at ~0.6 m with a 40 mm box standing on it.
    fn table_with_box(k: [f64; TERMS]) -> [f32; SIDE * SIDE] {
        let truth = TableSurface { coefficients: k };
        core::array::from_fn(|i| {
            let (r, c) = (i / SIDE, i % SIDE);
            let on_box = (80..140).contains(&r) && (60..150).contains(&c);
            (truth.at(r, c) - if on_box { 0.04 } else { 0.0 }) as f32
        })
    }

    #[test]
    fn recovers_a_curved_table_under_an_object() {
        let k = [0.62, 0.03, -0.02, 0.015, 0.01, -0.005];
        let fit = TableSurface::fit(&table_with_box(k));
        for (got, want) in fit.coefficients.iter().zip(k) {
            // The samples are f32: about 3e-8 m of rounding each.
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
    }

    #[test]
    fn flat_planes_fit_flat() {
        let flat = TableSurface::fit(&[0.5; SIDE * SIDE]);
        for (r, c) in [(0, 0), (223, 223), (100, 7)] {
            assert!((flat.at(r, c) - 0.5).abs() < 1e-9);
        }
    }

    #[test]
    fn singular_systems_are_refused() {
        assert_eq!(solve([[0.0; TERMS]; TERMS], [1.0; TERMS]), None);
        let mut a = [[0.0; TERMS]; TERMS];
        for (i, row) in a.iter_mut().enumerate() {
            row[i] = 2.0;
        }
        assert_eq!(solve(a, [2.0; TERMS]), Some([1.0; TERMS]));
        a[5][5] = 0.0;
        assert_eq!(solve(a, [2.0; TERMS]), None);
    }
}
