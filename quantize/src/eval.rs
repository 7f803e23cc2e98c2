//! Grasp accuracy of a model on a dataset: the logic behind `tfgrasp-quantize eval`
//! and `check`.
//!
//! A model is given as a file, recognised by content ([`load_model`]): a `.tfg` blob
//! (magic `TFG\0`) runs at its own precision, anything else is read as a checkpoint
//! (`.pt` or `.safetensors`) and run as f32. [`evaluate`] runs every sample through
//! one or more models, on several threads, and scores the best of each model's top-N
//! grasps against the ground truth with [`crate::metric::score_top_n`].
//!
//! ```no_run
//! use tfgrasp_quantize::dataset::{list_samples, DatasetSpec};
//! use tfgrasp_quantize::eval::{evaluate, load_model, EvalOptions};
//! let model = load_model("weights.pt".as_ref()).unwrap();
//! let spec: DatasetSpec = "cornell:/data/cornell".parse().unwrap();
//! let samples = list_samples(&spec).unwrap();
//! let reports = evaluate(&[&model], &samples, &EvalOptions::default(), &|| {}).unwrap();
//! println!("top-1 accuracy {:.2}%", reports[0].accuracy() * 100.0);
//! ```

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{anyhow, bail, ensure, Context, Result};
use tfgrasp_core::blob::MAGIC;
use tfgrasp_core::kernels::Kernels;
use tfgrasp_core::postprocess::PostParams;
use tfgrasp_core::{DepthNorm, Engine, Grasp, Model, ModelConfig, Precision};
use tfgrasp_host::blob::AlignedBlob;

use crate::checkpoint;
use crate::convert::build_blob;
use crate::dataset::{load_sample, Sample, SampleRef};
use crate::metric::{score_top_n, IouMethod};

/// Largest `--grasps` (top-N) supported.
pub const MAX_GRASPS: usize = 16;

/// Where a [`LoadedModel`] came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelSource {
    /// A float checkpoint, converted to an f32 blob in memory.
    Checkpoint,
    /// A `.tfg` blob, as written.
    Blob,
}

/// A model file in aligned memory, checked by `tfgrasp_core::Model::from_bytes`.
pub struct LoadedModel {
    /// The blob (built from the checkpoint for [`ModelSource::Checkpoint`]).
    pub blob: AlignedBlob,
    /// What the file was.
    pub source: ModelSource,
    /// Its architecture.
    pub config: ModelConfig,
    /// Its precision.
    pub precision: Precision,
}

impl LoadedModel {
    /// The core's view of the blob (cheap: no copy; the blob was checked on load).
    pub fn model(&self) -> Result<Model<'_>> {
        Model::from_bytes(self.blob.as_bytes()).map_err(|e| anyhow!("invalid model blob: {e}"))
    }
}

/// Whether `bytes` start like a `.tfg` blob.
pub fn is_blob(bytes: &[u8]) -> bool {
    bytes.starts_with(&MAGIC)
}

/// Reads a model file: a `.tfg` blob (by its magic) or a checkpoint, which is
/// validated and converted to an f32 blob.
pub fn load_model(path: &Path) -> Result<LoadedModel> {
    let bytes =
        std::fs::read(path).with_context(|| format!("cannot read model {}", path.display()))?;
    let (blob, source) = if is_blob(&bytes) {
        (AlignedBlob::from_bytes(&bytes), ModelSource::Blob)
    } else {
        drop(bytes);
        let (ck, cfg) = checkpoint::load_validated(path)
            .with_context(|| format!("cannot import checkpoint {}", path.display()))?;
        let blob = build_blob(&ck, &cfg, Precision::F32, None)
            .with_context(|| format!("cannot convert checkpoint {}", path.display()))?;
        (blob, ModelSource::Checkpoint)
    };
    let model = Model::from_bytes(blob.as_bytes())
        .map_err(|e| anyhow!("{}: invalid model blob: {e}", path.display()))?;
    let (config, precision) = (*model.config(), model.precision());
    Ok(LoadedModel {
        blob,
        source,
        config,
        precision,
    })
}

/// The name of the kernels [`evaluate`] uses on this CPU (the engine picks them).
pub fn kernel_name() -> &'static str {
    Kernels::detect().name
}

/// How to score.
#[derive(Clone, Copy, Debug)]
pub struct EvalOptions {
    /// Best of this many strongest grasps (1 = the standard protocol).
    pub grasps: usize,
    /// How rectangles overlap is measured.
    pub iou: IouMethod,
    /// Post-processing (`PostParams::default()`: the reference's, with the axial angle average).
    pub post: PostParams,
    /// Worker threads (at least 1).
    pub threads: usize,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            grasps: 1,
            iou: IouMethod::Rasterised,
            post: PostParams::default(),
            threads: default_threads(),
        }
    }
}

/// The machine's parallelism.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// One image's verdict.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageResult {
    /// Sample id (file stem).
    pub id: String,
    /// Some of the top-N grasps is correct.
    pub correct: bool,
    /// Best IoU among the top-N grasps (0 when nothing was detected).
    pub iou: f32,
    /// The strongest grasp, in the 224x224 frame; `None` when nothing was detected.
    pub top1: Option<Grasp>,
}

/// A model's results on a dataset, per image in sample order.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalReport {
    /// Top-N scored.
    pub grasps_considered: usize,
    /// One entry per sample.
    pub per_image: Vec<ImageResult>,
}

impl EvalReport {
    /// Images scored.
    pub fn images(&self) -> usize {
        self.per_image.len()
    }

    /// Images judged correct.
    pub fn correct(&self) -> usize {
        self.per_image.iter().filter(|r| r.correct).count()
    }

    /// Fraction correct (0 for no images).
    pub fn accuracy(&self) -> f64 {
        if self.per_image.is_empty() {
            0.0
        } else {
            self.correct() as f64 / self.images() as f64
        }
    }
}

/// Runs `samples` through every model of `models` and scores each. `on_done` is
/// called once per finished sample, from the worker threads (for progress bars).
///
/// Each of `opts.threads` workers has its own engines over the shared models and
/// takes the next sample as it finishes one; the results come back in sample order.
/// The first error (in sample order among those seen) stops the run.
pub fn evaluate(
    models: &[&LoadedModel],
    samples: &[SampleRef],
    opts: &EvalOptions,
    on_done: &(dyn Fn() + Sync),
) -> Result<Vec<EvalReport>> {
    ensure!(!models.is_empty(), "no model to evaluate");
    ensure!(
        (1..=MAX_GRASPS).contains(&opts.grasps),
        "the number of grasps considered must be 1 to {MAX_GRASPS}, not {}",
        opts.grasps
    );
    let views: Vec<Model<'_>> = models.iter().map(|m| m.model()).collect::<Result<_>>()?;
    let threads = opts.threads.clamp(1, samples.len().max(1));
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<(usize, Result<Vec<ImageResult>>)>> =
        Mutex::new(Vec::with_capacity(samples.len()));

    let worker = || -> Result<()> {
        let mut arenas: Vec<Vec<u8>> = views
            .iter()
            .map(|m| vec![0u8; m.plan().arena_bytes()])
            .collect();
        let mut engines = Vec::with_capacity(views.len());
        for (model, arena) in views.iter().zip(arenas.iter_mut()) {
            engines.push(Engine::new(model, arena).map_err(|e| anyhow!("{e}"))?);
        }
        while !failed.load(Ordering::Relaxed) {
            let i = next.fetch_add(1, Ordering::Relaxed);
            let Some(sample) = samples.get(i) else { break };
            let r = run_sample(&mut engines, sample, opts);
            if r.is_err() {
                failed.store(true, Ordering::Relaxed);
            }
            results
                .lock()
                .map_err(|_| anyhow!("a worker thread panicked"))?
                .push((i, r));
            on_done();
        }
        Ok(())
    };

    std::thread::scope(|s| -> Result<()> {
        let handles: Vec<_> = (0..threads).map(|_| s.spawn(worker)).collect();
        for h in handles {
            h.join()
                .map_err(|_| anyhow!("internal error: an evaluation thread panicked"))??;
        }
        Ok(())
    })?;

    let mut results = results
        .into_inner()
        .map_err(|_| anyhow!("a worker thread panicked"))?;
    results.sort_by_key(|(i, _)| *i);
    let mut reports: Vec<EvalReport> = models
        .iter()
        .map(|_| EvalReport {
            grasps_considered: opts.grasps,
            per_image: Vec::with_capacity(samples.len()),
        })
        .collect();
    for (_, r) in results {
        for (report, image) in reports.iter_mut().zip(r?) {
            report.per_image.push(image);
        }
    }
    if reports[0].per_image.len() != samples.len() {
        bail!(
            "internal error: {} of {} samples evaluated",
            reports[0].per_image.len(),
            samples.len()
        );
    }
    Ok(reports)
}

/// Loads one sample (once per distinct input-channel count and depth normalisation) and
/// scores it with every engine.
fn run_sample(
    engines: &mut [Engine<'_, '_>],
    sample: &SampleRef,
    opts: &EvalOptions,
) -> Result<Vec<ImageResult>> {
    let mut loaded: Vec<((usize, DepthNorm), Sample)> = Vec::new();
    let mut out = Vec::with_capacity(engines.len());
    for engine in engines.iter_mut() {
        let config = engine.model().config();
        let input = (config.input_channels(), config.depth_norm);
        let idx = match loaded.iter().position(|(k, _)| *k == input) {
            Some(idx) => idx,
            None => {
                loaded.push((input, load_sample(sample, input.0, input.1)?));
                loaded.len() - 1
            }
        };
        let s = &loaded[idx].1;
        let grasps = infer_grasps(engine, &s.input, opts)
            .with_context(|| format!("running sample {}", sample.id))?;
        let score = score_top_n(&grasps, &s.ground_truth, opts.grasps, opts.iou);
        out.push(ImageResult {
            id: s.id.clone(),
            correct: score.correct,
            iou: score.best_iou,
            top1: grasps.first().copied(),
        });
    }
    Ok(out)
}

/// The `opts.grasps` strongest grasps of `input`.
fn infer_grasps(
    engine: &mut Engine<'_, '_>,
    input: &[f32],
    opts: &EvalOptions,
) -> Result<Vec<Grasp>> {
    engine.set_input(input).map_err(|e| anyhow!("{e}"))?;
    engine.infer().map_err(|e| anyhow!("{e}"))?;
    // Each grasp found costs one scan of the quality plane: ask for no more than needed.
    let grasps: Vec<Grasp> = match opts.grasps {
        1 => engine.detect::<1>(&opts.post).map(|v| v.to_vec()),
        2 => engine.detect::<2>(&opts.post).map(|v| v.to_vec()),
        _ => engine.detect::<MAX_GRASPS>(&opts.post).map(|v| v.to_vec()),
    }
    .map_err(|e| anyhow!("{e}"))?;
    Ok(grasps.into_iter().take(opts.grasps).collect())
}

/// An image on which two reports' verdicts differ.
#[derive(Clone, Debug, PartialEq)]
pub struct Disagreement {
    /// Sample id.
    pub id: String,
    /// Verdict of the first report.
    pub first_correct: bool,
    /// Verdict of the second report.
    pub second_correct: bool,
}

/// Images whose verdicts differ between two reports of the same samples.
pub fn disagreements(a: &EvalReport, b: &EvalReport) -> Vec<Disagreement> {
    a.per_image
        .iter()
        .zip(&b.per_image)
        .filter(|(x, y)| x.correct != y.correct)
        .map(|(x, y)| Disagreement {
            id: x.id.clone(),
            first_correct: x.correct,
            second_correct: y.correct,
        })
        .collect()
}

/// `|accuracy(a) - accuracy(b)|` in percentage points.
pub fn accuracy_gap_pp(a: &EvalReport, b: &EvalReport) -> f64 {
    (a.accuracy() - b.accuracy()).abs() * 100.0
}

/// `|correct(a) - correct(b)|`: how many more images one report gets right.
pub fn accuracy_gap_images(a: &EvalReport, b: &EvalReport) -> usize {
    a.correct().abs_diff(b.correct())
}

/// The largest accepted accuracy gap between two reports of the same samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tolerance {
    /// In percentage points of accuracy.
    Points(f64),
    /// In images: the difference in correctly graspable images (on a small set, where
    /// one image is several percentage points).
    Images(usize),
}

impl Tolerance {
    /// Whether the gap between `a` and `b` is within the tolerance. A gap of exactly
    /// one image in 80 is 1.25 pp in exact arithmetic but 1.2500000000000011 in binary,
    /// so a rounding slack of 1e-9 pp is allowed.
    pub fn accepts(&self, a: &EvalReport, b: &EvalReport) -> bool {
        match *self {
            Self::Points(pp) => accuracy_gap_pp(a, b) <= pp + 1e-9,
            Self::Images(n) => accuracy_gap_images(a, b) <= n,
        }
    }
}

impl std::fmt::Display for Tolerance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Points(pp) => write!(f, "{pp:.2} pp"),
            Self::Images(n) => write!(f, "{n} image(s)"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(verdicts: &[bool]) -> EvalReport {
        EvalReport {
            grasps_considered: 1,
            per_image: verdicts
                .iter()
                .enumerate()
                .map(|(i, &c)| ImageResult {
                    id: format!("s{i}"),
                    correct: c,
                    iou: 0.0,
                    top1: None,
                })
                .collect(),
        }
    }

    #[test]
    fn one_image_in_eighty_is_within_125_pp() {
        let mut a = vec![false; 80];
        a[..40].fill(true);
        let mut b = a.clone();
        b[0] = false;
        let (ra, rb) = (report(&a), report(&b));
        assert!(Tolerance::Points(1.25).accepts(&ra, &rb));
        b[1] = false;
        let rb = report(&b);
        assert!(!Tolerance::Points(1.25).accepts(&ra, &rb));
        assert_eq!(accuracy_gap_images(&ra, &rb), 2);
        let d = disagreements(&ra, &rb);
        assert_eq!(d.len(), 2);
        assert_eq!(d[0].id, "s0");
        assert!(d[0].first_correct && !d[0].second_correct);
    }

    #[test]
    fn image_tolerance_counts_the_net_gap() {
        // 23 images: one image is 4.35 pp, past any tolerance of a few points.
        let mut a = vec![false; 23];
        a[..9].fill(true);
        let mut b = a.clone();
        b[0] = false;
        let (ra, rb) = (report(&a), report(&b));
        assert!(!Tolerance::Points(1.25).accepts(&ra, &rb));
        assert!(Tolerance::Images(1).accepts(&ra, &rb));
        assert!(!Tolerance::Images(0).accepts(&ra, &rb));
        // One image lost and another gained: no net gap.
        b[9] = true;
        let rb = report(&b);
        assert_eq!(disagreements(&ra, &rb).len(), 2);
        assert!(Tolerance::Images(0).accepts(&ra, &rb));
        assert_eq!(Tolerance::Images(1).to_string(), "1 image(s)");
        assert_eq!(Tolerance::Points(1.25).to_string(), "1.25 pp");
    }

    #[test]
    fn empty_report_has_zero_accuracy() {
        assert_eq!(report(&[]).accuracy(), 0.0);
    }

    #[test]
    fn blob_sniffing() {
        assert!(is_blob(b"TFG\0rest"));
        assert!(!is_blob(b"PK\x03\x04"));
        assert!(!is_blob(b"TF"));
    }
}
