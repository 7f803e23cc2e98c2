//! Activation calibration: run the f32 engine over sample inputs, observe every
//! activation point, and choose each point's int8 scale.
//!
//! The engine gives most int8 tensors per-token or per-row scales of their own
//! (see `tfgrasp_core::numerics`), and the network input a scale per channel
//! from the frame itself; calibrated per-tensor scales remain for the attention
//! outputs and the quality and width planes (the input's is recorded too).
//! Three methods choose them:
//! - [`Method::MinMax`]: the scale covers the largest magnitude seen. Nothing
//!   clips, but one outlier coarsens the whole tensor.
//! - [`Method::Percentile`]: the scale covers that percentile of magnitudes.
//! - [`Method::Mse`] (the tool's default): the clipping range that minimises
//!   the expected squared quantisation error over the observed magnitudes
//!   (clipped values cost their excess squared, the rest a rounding error of
//!   step^2 / 12), searched over the histogram's bin edges. It clips only
//!   where that pays off in error, not at a fixed rank.
//!
//! The quality and width planes (and the recorded input range) always use
//! min-max: clipping there would show up as a hard limit on the grasps.
//! Magnitudes are binned log-spaced (64 bins a decade from 1e-6), so the
//! statistics of any number of images take fixed memory.

use anyhow::{Context, Result};
use tfgrasp_core::points::{Observer, Point, POINT_COUNT};
use tfgrasp_core::{Engine, Model};

/// How a point's scale is chosen from what was observed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Method {
    /// Largest magnitude.
    MinMax,
    /// This percentile (0..100) of magnitudes.
    Percentile(f64),
    /// The clipping range with the least expected squared error.
    Mse,
}

impl std::str::FromStr for Method {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "minmax" => return Ok(Self::MinMax),
            "mse" => return Ok(Self::Mse),
            _ => {}
        }
        let p = s.strip_prefix("percentile:").context(
            "calibration method is `mse`, `minmax` or `percentile:P` (e.g. percentile:99.99)",
        )?;
        let p: f64 = p.parse().context("percentile must be a number")?;
        anyhow::ensure!(p > 0.0 && p <= 100.0, "percentile must be in (0, 100]");
        Ok(Self::Percentile(p))
    }
}

/// Histogram bins per decade of magnitude.
const BINS_PER_DECADE: usize = 64;
/// Smallest magnitude binned (smaller ones fall in bin 0).
const MIN_MAGNITUDE: f64 = 1e-6;
/// Decades covered above [`MIN_MAGNITUDE`].
const DECADES: usize = 12;
const BINS: usize = BINS_PER_DECADE * DECADES;

/// Collects per-point magnitude statistics through the engine's observer hook.
pub struct Calibrator {
    max_abs: Vec<f32>,
    histograms: Vec<Vec<u64>>,
}

impl Default for Calibrator {
    fn default() -> Self {
        Self {
            max_abs: vec![0.0; POINT_COUNT],
            histograms: vec![vec![0; BINS]; POINT_COUNT],
        }
    }
}

fn bin(magnitude: f32) -> usize {
    let m = f64::from(magnitude);
    if m <= MIN_MAGNITUDE {
        return 0;
    }
    let b = ((m / MIN_MAGNITUDE).log10() * BINS_PER_DECADE as f64) as usize;
    b.min(BINS - 1)
}

fn bin_upper(b: usize) -> f64 {
    MIN_MAGNITUDE * 10f64.powf((b + 1) as f64 / BINS_PER_DECADE as f64)
}

impl Observer for Calibrator {
    fn observe(&mut self, point: Point, _index: usize, values: &[f32]) {
        let i = point.index();
        let hist = &mut self.histograms[i];
        let mut max = self.max_abs[i];
        for v in values {
            let m = v.abs();
            max = max.max(m);
            hist[bin(m)] += 1;
        }
        self.max_abs[i] = max;
    }
}

/// Points that always get min-max scales.
fn never_clip(point: Point) -> bool {
    matches!(point, Point::Input | Point::Head(0) | Point::Head(3))
}

impl Calibrator {
    /// Runs `model` (f32 or fp16) on every input, observing all points.
    pub fn observe_inputs<'i>(
        &mut self,
        model: &Model<'_>,
        inputs: impl IntoIterator<Item = &'i [f32]>,
    ) -> Result<usize> {
        let mut arena = vec![0u8; model.plan().arena_bytes()];
        let mut engine = Engine::new(model, &mut arena).map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut n = 0;
        for input in inputs {
            engine
                .set_input_observed(input, self)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            engine
                .infer_observed(self)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            n += 1;
        }
        Ok(n)
    }

    /// One int8 scale per point (magnitude / 127), in point-index order.
    pub fn scales(&self, method: Method) -> Vec<f32> {
        Point::all()
            .map(|point| {
                let i = point.index();
                let range = match method {
                    _ if never_clip(point) => self.max_abs[i],
                    Method::Percentile(p) => self.percentile(i, p).min(self.max_abs[i]),
                    Method::Mse => self.least_squared_error(i),
                    Method::MinMax => self.max_abs[i],
                };
                if range > 0.0 {
                    range / 127.0
                } else {
                    1.0 / 127.0
                }
            })
            .collect()
    }

    fn percentile(&self, i: usize, p: f64) -> f32 {
        let hist = &self.histograms[i];
        let total: u64 = hist.iter().sum();
        if total == 0 {
            return 0.0;
        }
        let target = (total as f64 * p / 100.0).ceil() as u64;
        let mut seen = 0;
        for (b, count) in hist.iter().enumerate() {
            seen += count;
            if seen >= target {
                return bin_upper(b) as f32;
            }
        }
        self.max_abs[i]
    }

    /// The clipping range of point `i` with the least expected squared int8
    /// error, among the histogram's bin edges (down to 1/16 of the largest
    /// magnitude) and the largest magnitude itself.
    fn least_squared_error(&self, i: usize) -> f32 {
        let hist = &self.histograms[i];
        let max = f64::from(self.max_abs[i]);
        if max <= 0.0 {
            return 0.0;
        }
        // A bin's magnitudes stand at its geometric centre.
        let centre = |b: usize| {
            (MIN_MAGNITUDE * 10f64.powf((b as f64 + 0.5) / BINS_PER_DECADE as f64)).min(max)
        };
        let cost = |clip: f64| -> f64 {
            let rounding = (clip / 127.0).powi(2) / 12.0;
            hist.iter()
                .enumerate()
                .filter(|(_, n)| **n > 0)
                .map(|(b, n)| {
                    let v = centre(b);
                    *n as f64
                        * if v > clip {
                            (v - clip).powi(2)
                        } else {
                            rounding
                        }
                })
                .sum()
        };
        let mut best = (cost(max), max);
        for b in 0..BINS {
            let clip = bin_upper(b);
            if clip >= max {
                break;
            }
            if clip >= max / 16.0 {
                let c = cost(clip);
                if c < best.0 {
                    best = (c, clip);
                }
            }
        }
        best.1 as f32
    }

    /// Largest magnitude seen at each point.
    pub fn max_abs(&self) -> &[f32] {
        &self.max_abs
    }
}
