//! A documented RealSense-D435-like depth noise model.
//!
//! Applied to a noise-free [`Render`], in this order, per pixel:
//!
//! 1. **Grazing-angle dropout**: if the angle between the surface normal and
//!    the viewing ray exceeds [`NoiseModel::grazing_deg`] (75°), the pixel is a
//!    hole with probability [`NoiseModel::grazing_dropout_prob`] (0.9). Active
//!    stereo loses texture and matching on steep surfaces.
//! 2. **Edge dropout**: if any 4-neighbour's true depth differs by more than
//!    [`NoiseModel::edge_jump_m`] (1 cm), the pixel is a hole with probability
//!    [`NoiseModel::edge_dropout_prob`] (0.5): stereo matching fails at depth
//!    discontinuities ("flying pixels" are removed by the camera's filters).
//! 3. **Random dropout** with probability [`NoiseModel::random_dropout_prob`] (0.001).
//! 4. **Depth noise**: zero-mean Gaussian with
//!    `sigma(z) = sigma0 + sigma_z2 * z²`, `sigma0` = 0.5 mm, `sigma_z2` =
//!    0.0042 m⁻¹ (1.5 mm at 0.5 m). The z² term is Intel's stereo RMS-error
//!    formula `RMS = z² · subpixel / (f · B)` (Grunnet-Jepsen et al., "Tuning
//!    depth cameras for best performance", Intel white paper) with the D435's
//!    baseline B = 50 mm, depth focal length f ≈ 385 px at 640x480 and a
//!    subpixel accuracy of 0.08; `sigma0` is an assumed floor for
//!    calibration/temperature drift.
//! 5. **Quantisation** to [`NoiseModel::depth_unit_m`] (1 mm, the D435's
//!    default depth unit).
//!
//! Holes are NaN or 0 per [`NoiseModel::hole`]. The shadow band the D435
//! leaves beside foreground objects (occlusion between its two imagers) is
//! *not* modelled.

use serde::{Deserialize, Serialize};

use super::geom::Rng;
use super::render::Render;
use super::DepthImage;

/// How invalid pixels are reported.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HoleValue {
    /// NaN (what `tfgrasp` frames use for holes).
    Nan,
    /// 0, as the RealSense SDK reports invalid depth.
    Zero,
}

impl HoleValue {
    fn value(self) -> f32 {
        match self {
            HoleValue::Nan => f32::NAN,
            HoleValue::Zero => 0.0,
        }
    }
}

/// Parameters of the noise model; [`Default`] gives the values in the module docs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseModel {
    /// Depth-independent part of the noise standard deviation (m).
    pub sigma0: f64,
    /// Coefficient of z² in the noise standard deviation (1/m).
    pub sigma_z2: f64,
    /// Depth jump to a 4-neighbour that marks an edge pixel (m).
    pub edge_jump_m: f64,
    /// Probability that an edge pixel is dropped.
    pub edge_dropout_prob: f64,
    /// Incidence angle (degrees from the surface normal) above which pixels may drop.
    pub grazing_deg: f64,
    /// Probability that a pixel beyond the grazing angle is dropped.
    pub grazing_dropout_prob: f64,
    /// Probability that any pixel is dropped.
    pub random_dropout_prob: f64,
    /// Quantisation step (m); 0 disables quantisation.
    pub depth_unit_m: f64,
    /// What holes read as.
    pub hole: HoleValue,
}

impl Default for NoiseModel {
    fn default() -> Self {
        NoiseModel {
            sigma0: 0.0005,
            sigma_z2: 0.0042,
            edge_jump_m: 0.01,
            edge_dropout_prob: 0.5,
            grazing_deg: 75.0,
            grazing_dropout_prob: 0.9,
            random_dropout_prob: 0.001,
            depth_unit_m: 0.001,
            hole: HoleValue::Nan,
        }
    }
}

impl NoiseModel {
    /// Standard deviation of the depth noise at depth `z` (m).
    pub fn sigma(&self, z: f64) -> f64 {
        self.sigma0 + self.sigma_z2 * z * z
    }

    /// A noisy depth frame from a clean render; the same `seed` gives the same frame.
    pub fn apply(&self, r: &Render, seed: u64) -> DepthImage {
        let mut rng = Rng::new(seed, 0x4015E);
        let (w, h) = (r.width, r.height);
        let cos_graze = self.grazing_deg.to_radians().cos() as f32;
        let hole = self.hole.value();
        let mut data = vec![hole; w * h];
        for row in 0..h {
            for col in 0..w {
                let i = row * w + col;
                let z = r.depth[i];
                // Draw every random number unconditionally so one pixel's fate
                // does not shift the stream for the rest of the image.
                let (u_graze, u_edge, u_rand, g) =
                    (rng.uniform(), rng.uniform(), rng.uniform(), rng.gaussian());
                if !z.is_finite() {
                    continue;
                }
                if r.cos_incidence[i] < cos_graze && u_graze < self.grazing_dropout_prob {
                    continue;
                }
                if self.is_edge(r, col, row) && u_edge < self.edge_dropout_prob {
                    continue;
                }
                if u_rand < self.random_dropout_prob {
                    continue;
                }
                let z = z as f64;
                let mut noisy = z + g * self.sigma(z);
                if self.depth_unit_m > 0.0 {
                    noisy = (noisy / self.depth_unit_m).round() * self.depth_unit_m;
                }
                if noisy > 0.0 {
                    data[i] = noisy as f32;
                }
            }
        }
        DepthImage {
            width: w,
            height: h,
            metres: data,
        }
    }

    fn is_edge(&self, r: &Render, col: usize, row: usize) -> bool {
        let z = r.depth[row * r.width + col];
        let jump = |c: usize, rr: usize| {
            let n = r.depth[rr * r.width + c];
            !n.is_finite() || ((n - z).abs() as f64) > self.edge_jump_m
        };
        (col > 0 && jump(col - 1, row))
            || (col + 1 < r.width && jump(col + 1, row))
            || (row > 0 && jump(col, row - 1))
            || (row + 1 < r.height && jump(col, row + 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(w: usize, h: usize, z: f32) -> Render {
        Render {
            width: w,
            height: h,
            depth: vec![z; w * h],
            surface: vec![1; w * h],
            normal: vec![[0.0, 0.0, -1.0]; w * h],
            cos_incidence: vec![1.0; w * h],
        }
    }

    #[test]
    fn noise_level_matches_the_model() {
        let m = NoiseModel {
            depth_unit_m: 0.0,
            random_dropout_prob: 0.0,
            ..Default::default()
        };
        let img = m.apply(&flat(200, 200, 0.5), 3);
        let v: Vec<f64> = img.metres.iter().map(|&d| d as f64 - 0.5).collect();
        let sd = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        assert!((sd - m.sigma(0.5)).abs() < 0.1 * m.sigma(0.5), "sd {sd}");
        assert_eq!(img.metres, m.apply(&flat(200, 200, 0.5), 3).metres);
    }

    #[test]
    fn edges_and_grazing_pixels_drop() {
        let mut r = flat(100, 100, 0.5);
        for row in 0..100 {
            for col in 50..100 {
                r.depth[row * 100 + col] = 0.4;
            }
            r.cos_incidence[row * 100 + 10] = 0.1;
        }
        let img = NoiseModel::default().apply(&r, 9);
        let holes = |col: usize| {
            (0..100)
                .filter(|&row| img.metres[row * 100 + col].is_nan())
                .count()
        };
        assert!(
            (30..=70).contains(&holes(49)),
            "edge column holes {}",
            holes(49)
        );
        assert!(holes(10) >= 80, "grazing column holes {}", holes(10));
        assert!(holes(30) <= 3);
        let zero = NoiseModel {
            hole: HoleValue::Zero,
            ..Default::default()
        }
        .apply(&r, 9);
        assert!(zero.metres.iter().all(|d| d.is_finite()));
    }
}
