//! `tfgrasp-quantize`: convert TF-Grasp checkpoints to `.tfg` blobs, calibrate int8,
//! and measure grasp accuracy on Cornell and Jacquard.
//!
//! Exit codes: 0 success; 1 `check` found the accuracy gap past the tolerance; 2 any
//! error (bad arguments included), reported as one `error: ...` line on stderr; 141
//! when the reader closed stdout (`... | head -1`), quietly, as if ended by SIGPIPE
//! (`tfgrasp_host::cli`).

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{anyhow, bail, ensure, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use tfgrasp_core::postprocess::{AngleAverage, PostParams};
use tfgrasp_core::{DepthNorm, ExpandLayout, Model, Precision};
use tfgrasp_host::json::GraspJson;
use tfgrasp_host::{cli, outln};
use tfgrasp_quantize::calibrate::{Calibrator, Method};
use tfgrasp_quantize::checkpoint;
use tfgrasp_quantize::convert::build_blob;
use tfgrasp_quantize::dataset::{list_samples, load_sample, DatasetSpec, SampleRef};
use tfgrasp_quantize::eval::{self, EvalOptions, EvalReport, LoadedModel, ModelSource, Tolerance};
use tfgrasp_quantize::metric::IouMethod;

#[derive(Parser)]
#[command(name = "tfgrasp-quantize", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Convert a checkpoint (.pt or .safetensors) to a .tfg blob.
    Convert(ConvertArgs),
    /// Grasp accuracy of a checkpoint (run as f32) or a .tfg blob on a dataset.
    Eval(EvalArgs),
    /// Compare the accuracy of a checkpoint and a blob; exit 1 if the gap exceeds the tolerance.
    Check(CheckArgs),
    /// Write a safetensors checkpoint of random weights (tests, firmware bring-up).
    RandomCheckpoint(RandomCheckpointArgs),
}

#[derive(clap::Args)]
struct RandomCheckpointArgs {
    /// Seed of the weights: one seed is one model on every machine.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Channels of the embedding (24 or 48 for the shipped shapes).
    #[arg(long, default_value_t = 24)]
    embed: u16,
    /// Input channels: 1 depth, 3 RGB, 4 RGB-D.
    #[arg(long, default_value_t = 1)]
    in_chans: u8,
    /// Pixel-shuffle PatchExpand layout (`TFGrasp(shuffle=True)`): the same weights
    /// as without it, plus the `expand_pixel_shuffle` marker.
    #[arg(long)]
    shuffle: bool,
    /// Where to write the .safetensors file.
    #[arg(long, short)]
    output: PathBuf,
}

#[derive(Clone, Copy, ValueEnum)]
enum PrecisionArg {
    F32,
    F16,
    Int8,
}

impl From<PrecisionArg> for Precision {
    fn from(p: PrecisionArg) -> Self {
        match p {
            PrecisionArg::F32 => Precision::F32,
            PrecisionArg::F16 => Precision::F16,
            PrecisionArg::Int8 => Precision::Int8,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum IouArg {
    /// The reference's pixel-counting IoU (compare with published numbers).
    Rasterised,
    /// Exact polygon-intersection IoU.
    Exact,
}

#[derive(Clone, Copy, ValueEnum)]
enum AngleArg {
    /// The axial mean of the angle plane around the grasp (the engine's default).
    Axial,
    /// The reference's blur of the angle values (compare with published numbers).
    Linear,
}

impl From<AngleArg> for AngleAverage {
    fn from(m: AngleArg) -> Self {
        match m {
            AngleArg::Axial => AngleAverage::Axial,
            AngleArg::Linear => AngleAverage::Linear,
        }
    }
}

impl From<IouArg> for IouMethod {
    fn from(m: IouArg) -> Self {
        match m {
            IouArg::Rasterised => IouMethod::Rasterised,
            IouArg::Exact => IouMethod::Exact,
        }
    }
}

#[derive(clap::Args)]
struct ConvertArgs {
    /// PyTorch state dict (.pt) or safetensors file.
    checkpoint: PathBuf,
    /// Weight precision of the blob.
    #[arg(long, value_enum)]
    precision: PrecisionArg,
    /// Calibration data for int8: cornell:DIR or jacquard:DIR.
    #[arg(long, value_name = "DATASET")]
    calibrate: Option<DatasetSpec>,
    /// Calibrate on the first N samples of the dataset.
    #[arg(long, value_name = "N", default_value_t = 16)]
    calibration_images: usize,
    /// Activation-scale method: mse, minmax or percentile:P.
    #[arg(long, default_value = "mse")]
    method: Method,
    /// Where to write the blob.
    #[arg(long, short)]
    output: PathBuf,
}

#[derive(clap::Args)]
struct ScoreArgs {
    /// Dataset: cornell:DIR or jacquard:DIR.
    #[arg(long)]
    dataset: DatasetSpec,
    /// Score the best of the N strongest grasps (1 is the standard protocol).
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u16).range(1..=eval::MAX_GRASPS as i64))]
    grasps: u16,
    /// Rectangle overlap measure.
    #[arg(long, value_enum, default_value = "rasterised")]
    iou: IouArg,
    /// How the angle plane is averaged at a grasp centre.
    #[arg(long, value_enum, default_value = "axial")]
    angle_average: AngleArg,
    /// Worker threads (default: the machine's cores).
    #[arg(long, value_name = "N")]
    jobs: Option<usize>,
    /// Print exactly one JSON object on stdout instead of text.
    #[arg(long)]
    json: bool,
}

impl ScoreArgs {
    fn options(&self) -> EvalOptions {
        EvalOptions {
            grasps: usize::from(self.grasps),
            iou: self.iou.into(),
            post: PostParams {
                angle_average: self.angle_average.into(),
                ..PostParams::default()
            },
            threads: self.jobs.unwrap_or_else(eval::default_threads).max(1),
        }
    }

    fn angle_name(&self) -> &'static str {
        match self.angle_average {
            AngleArg::Axial => "axial",
            AngleArg::Linear => "linear",
        }
    }

    fn iou_name(&self) -> &'static str {
        match self.iou {
            IouArg::Rasterised => "rasterised",
            IouArg::Exact => "exact",
        }
    }
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Checkpoint (.pt / .safetensors, run as f32) or .tfg blob.
    model: PathBuf,
    #[command(flatten)]
    score: ScoreArgs,
}

#[derive(clap::Args)]
struct CheckArgs {
    /// Reference checkpoint (run as f32).
    checkpoint: PathBuf,
    /// The .tfg blob to check against it.
    blob: PathBuf,
    /// Largest accepted accuracy gap, in percentage points [default: 1.25].
    #[arg(long, value_name = "PP", conflicts_with = "tolerance_images")]
    tolerance: Option<f64>,
    /// Largest accepted accuracy gap, in images: how many more images the checkpoint
    /// or the blob may get right than the other (for small sets, where one image is
    /// several percentage points).
    #[arg(long, value_name = "N")]
    tolerance_images: Option<usize>,
    #[command(flatten)]
    score: ScoreArgs,
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // --help and --version print and succeed.
        Err(e) if !e.use_stderr() => {
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        // Usage errors: clap's first line (`error: ...`), exit 2.
        Err(e) => {
            let text = e.render().to_string();
            let first = text.lines().next().unwrap_or("error: invalid arguments");
            eprintln!("{} (see --help)", first.trim_end());
            return ExitCode::from(cli::EXIT_ERROR);
        }
    };
    let result = match cli.command {
        Command::Convert(args) => convert(&args).map(|()| ExitCode::SUCCESS),
        Command::Eval(args) => eval_cmd(&args).map(|()| ExitCode::SUCCESS),
        Command::Check(args) => check(&args),
        Command::RandomCheckpoint(args) => random_checkpoint(&args).map(|()| ExitCode::SUCCESS),
    };
    cli::exit_code(result)
}

/// A progress bar on stderr, or `None` when stderr is not a terminal or output is JSON
/// (scripts and logs get no control sequences).
fn progress(len: usize, what: &str, json: bool) -> Option<ProgressBar> {
    if json || !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = ProgressBar::new(len as u64);
    let style =
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} images, {elapsed} (eta {eta})")
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar.set_message(what.to_owned());
    Some(bar)
}

fn precision_name(p: Precision) -> &'static str {
    match p {
        Precision::F32 => "f32",
        Precision::F16 => "f16",
        Precision::Int8 => "int8",
    }
}

fn norm_name(n: DepthNorm) -> &'static str {
    match n {
        DepthNorm::Mean => "mean",
        DepthNorm::TableSurface => "table-surface",
    }
}

fn layout_name(l: ExpandLayout) -> &'static str {
    match l {
        ExpandLayout::Reference => "reference",
        ExpandLayout::PixelShuffle => "pixel-shuffle",
    }
}

/// Whole KiB, rounded to nearest.
fn kib(bytes: usize) -> usize {
    (bytes + 512) / 1024
}

fn convert(args: &ConvertArgs) -> Result<()> {
    let precision = Precision::from(args.precision);
    match (precision, &args.calibrate) {
        (Precision::Int8, None) => bail!(
            "--precision int8 needs calibration data: add --calibrate cornell:DIR or jacquard:DIR"
        ),
        (Precision::F32 | Precision::F16, Some(_)) => {
            bail!("--calibrate applies only to --precision int8")
        }
        _ => {}
    }
    let (ck, cfg) = checkpoint::load_validated(&args.checkpoint)
        .with_context(|| format!("cannot import checkpoint {}", args.checkpoint.display()))?;
    let scales = match &args.calibrate {
        Some(spec) => Some(calibrate(
            &ck,
            &cfg,
            spec,
            args.calibration_images,
            args.method,
        )?),
        None => None,
    };
    let blob = build_blob(&ck, &cfg, precision, scales.as_deref())
        .with_context(|| format!("cannot convert {}", args.checkpoint.display()))?;
    drop(ck);
    let model = Model::from_bytes(blob.as_bytes())
        .map_err(|e| anyhow!("internal error: the blob just built does not load: {e}"))?;
    let working = model.plan().working_bytes();
    write_atomically(&args.output, blob.as_bytes())?;
    outln!(
        "wrote {}: {:.1} MB {} blob, {} PatchExpand, {} depth input, working memory {working} bytes ({} KiB)",
        args.output.display(),
        blob.as_bytes().len() as f64 / 1e6,
        precision_name(precision),
        layout_name(cfg.expand_layout),
        norm_name(cfg.depth_norm),
        kib(working),
    )?;
    Ok(())
}

fn random_checkpoint(args: &RandomCheckpointArgs) -> Result<()> {
    let layout = if args.shuffle {
        ExpandLayout::PixelShuffle
    } else {
        ExpandLayout::Reference
    };
    let cfg = tfgrasp_core::ModelConfig::new(args.in_chans, args.embed).with_expand_layout(layout);
    cfg.validate()
        .map_err(|e| anyhow!("no such network: {e}"))?;
    let ck = checkpoint::random::random_checkpoint(&cfg, args.seed);
    let bytes = checkpoint::safetensors::write(&ck)?;
    write_atomically(&args.output, &bytes)?;
    outln!(
        "wrote {}: random weights, seed {}, embed {}, {} input channel(s), {} PatchExpand",
        args.output.display(),
        args.seed,
        args.embed,
        args.in_chans,
        layout_name(layout)
    )?;
    Ok(())
}

/// Activation scales from the f32 model run on the first `count` samples of `spec`.
fn calibrate(
    ck: &checkpoint::Checkpoint,
    cfg: &tfgrasp_core::ModelConfig,
    spec: &DatasetSpec,
    count: usize,
    method: Method,
) -> Result<Vec<f32>> {
    ensure!(count > 0, "--calibration-images must be at least 1");
    let samples = list_samples(spec).with_context(|| format!("calibration dataset {spec}"))?;
    let samples = &samples[..count.min(samples.len())];
    let f32_blob = build_blob(ck, cfg, Precision::F32, None).context("building the f32 model")?;
    let model = Model::from_bytes(f32_blob.as_bytes())
        .map_err(|e| anyhow!("internal error: the f32 blob does not load: {e}"))?;
    let bar = progress(samples.len(), "calibrating", false);
    let mut cal = Calibrator::default();
    for s in samples {
        let sample = load_sample(s, cfg.input_channels(), cfg.depth_norm)?;
        cal.observe_inputs(&model, [sample.input.as_slice()])
            .with_context(|| format!("calibrating on sample {}", s.id))?;
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let method_name = match method {
        Method::MinMax => "minmax".to_owned(),
        Method::Mse => "mse".to_owned(),
        Method::Percentile(p) => format!("percentile:{p}"),
    };
    outln!(
        "calibrated int8 activation scales on {} {spec} image(s) ({method_name})",
        samples.len()
    )?;
    Ok(cal.scales(method))
}

/// Writes `bytes` to a temporary file beside `path`, then renames it over `path`, so
/// an interrupted run never leaves a truncated blob. An existing non-regular file
/// (`/dev/stdout`, a pipe) is written in place instead.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let fail = |e: std::io::Error| anyhow!("cannot write {}: {e}", path.display());
    if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
        return std::fs::write(path, bytes).map_err(fail);
    }
    let name = path
        .file_name()
        .with_context(|| format!("output {} is not a file name", path.display()))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".{}.tmp", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        fail(e)
    })
}

fn source_name(m: &LoadedModel) -> &'static str {
    match m.source {
        ModelSource::Checkpoint => "checkpoint",
        ModelSource::Blob => "blob",
    }
}

fn describe(path: &Path, m: &LoadedModel) -> String {
    format!(
        "{} ({}, {}, embed {}, {} input channel(s), {} PatchExpand, {} depth input)",
        path.display(),
        source_name(m),
        precision_name(m.precision),
        m.config.embed_dim,
        m.config.input_channels(),
        layout_name(m.config.expand_layout),
        norm_name(m.config.depth_norm)
    )
}

fn run_eval(
    models: &[&LoadedModel],
    args: &ScoreArgs,
) -> Result<(Vec<SampleRef>, Vec<EvalReport>)> {
    let samples =
        list_samples(&args.dataset).with_context(|| format!("dataset {}", args.dataset))?;
    let bar = progress(samples.len(), "evaluating", args.json);
    let tick = || {
        if let Some(b) = &bar {
            b.inc(1);
        }
    };
    let reports = eval::evaluate(models, &samples, &args.options(), &tick)?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok((samples, reports))
}

#[derive(Serialize)]
struct JsonImage<'a> {
    id: &'a str,
    correct: bool,
    iou: f32,
    grasp: Option<GraspJson>,
}

#[derive(Serialize)]
struct JsonEval<'a> {
    model: String,
    source: &'static str,
    precision: &'static str,
    dataset: String,
    iou_method: &'static str,
    angle_average: &'static str,
    images: usize,
    correct: usize,
    accuracy: f64,
    grasps_considered: usize,
    per_image: Vec<JsonImage<'a>>,
}

fn json_eval<'a>(
    path: &Path,
    m: &LoadedModel,
    r: &'a EvalReport,
    args: &ScoreArgs,
) -> JsonEval<'a> {
    JsonEval {
        model: path.display().to_string(),
        source: source_name(m),
        precision: precision_name(m.precision),
        dataset: args.dataset.to_string(),
        iou_method: args.iou_name(),
        angle_average: args.angle_name(),
        images: r.images(),
        correct: r.correct(),
        accuracy: r.accuracy(),
        grasps_considered: r.grasps_considered,
        per_image: r
            .per_image
            .iter()
            .map(|i| JsonImage {
                id: &i.id,
                correct: i.correct,
                iou: i.iou,
                grasp: i.top1.as_ref().map(GraspJson::from),
            })
            .collect(),
    }
}

fn accuracy_line(r: &EvalReport, iou: &str) -> String {
    format!(
        "top-{} accuracy {:.2}% ({}/{} images; {iou} IoU > 0.25, angle within 30 deg)",
        r.grasps_considered,
        r.accuracy() * 100.0,
        r.correct(),
        r.images()
    )
}

fn print_json(value: &impl Serialize) -> Result<()> {
    let s = serde_json::to_string_pretty(value).context("encoding JSON")?;
    outln!("{s}")?;
    Ok(())
}

fn eval_cmd(args: &EvalArgs) -> Result<()> {
    let model = eval::load_model(&args.model)?;
    let (_, reports) = run_eval(&[&model], &args.score)?;
    let r = &reports[0];
    if args.score.json {
        return print_json(&json_eval(&args.model, &model, r, &args.score));
    }
    outln!("model: {}", describe(&args.model, &model))?;
    outln!("dataset: {} ({} images)", args.score.dataset, r.images())?;
    outln!("{}", accuracy_line(r, args.score.iou_name()))?;
    Ok(())
}

#[derive(Serialize)]
struct JsonDisagreement<'a> {
    id: &'a str,
    checkpoint_correct: bool,
    blob_correct: bool,
}

#[derive(Serialize)]
struct JsonCheck<'a> {
    checkpoint: JsonEval<'a>,
    blob: JsonEval<'a>,
    accuracy_gap_pp: f64,
    accuracy_gap_images: usize,
    /// Exactly one of the two tolerances is present: the one used.
    #[serde(skip_serializing_if = "Option::is_none")]
    tolerance_pp: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    tolerance_images: Option<usize>,
    within_tolerance: bool,
    disagreements: Vec<JsonDisagreement<'a>>,
}

/// Default of `check --tolerance`: one image in 80 (Cornell 01).
const DEFAULT_TOLERANCE_PP: f64 = 1.25;

fn check(args: &CheckArgs) -> Result<ExitCode> {
    let tolerance = match (args.tolerance, args.tolerance_images) {
        (_, Some(n)) => Tolerance::Images(n),
        (pp, None) => Tolerance::Points(pp.unwrap_or(DEFAULT_TOLERANCE_PP)),
    };
    if let Tolerance::Points(pp) = tolerance {
        ensure!(
            pp.is_finite() && pp >= 0.0,
            "--tolerance must be a non-negative number of percentage points"
        );
    }
    let reference = eval::load_model(&args.checkpoint)?;
    let candidate = eval::load_model(&args.blob)?;
    let (_, reports) = run_eval(&[&reference, &candidate], &args.score)?;
    let (a, b) = (&reports[0], &reports[1]);
    let gap = eval::accuracy_gap_pp(a, b);
    let gap_images = eval::accuracy_gap_images(a, b);
    let ok = tolerance.accepts(a, b);
    let diff = eval::disagreements(a, b);
    if args.score.json {
        print_json(&JsonCheck {
            checkpoint: json_eval(&args.checkpoint, &reference, a, &args.score),
            blob: json_eval(&args.blob, &candidate, b, &args.score),
            accuracy_gap_pp: gap,
            accuracy_gap_images: gap_images,
            tolerance_pp: match tolerance {
                Tolerance::Points(pp) => Some(pp),
                Tolerance::Images(_) => None,
            },
            tolerance_images: match tolerance {
                Tolerance::Points(_) => None,
                Tolerance::Images(n) => Some(n),
            },
            within_tolerance: ok,
            disagreements: diff
                .iter()
                .map(|d| JsonDisagreement {
                    id: &d.id,
                    checkpoint_correct: d.first_correct,
                    blob_correct: d.second_correct,
                })
                .collect(),
        })?;
    } else {
        let iou = args.score.iou_name();
        outln!("dataset: {} ({} images)", args.score.dataset, a.images())?;
        outln!(
            "checkpoint {}: {}",
            describe(&args.checkpoint, &reference),
            accuracy_line(a, iou)
        )?;
        outln!(
            "blob {}: {}",
            describe(&args.blob, &candidate),
            accuracy_line(b, iou)
        )?;
        let verdict = |c: bool| if c { "correct" } else { "wrong" };
        if diff.is_empty() {
            outln!("verdicts agree on every image")?;
        } else {
            outln!("verdicts differ on {} image(s):", diff.len())?;
            for d in &diff {
                outln!(
                    "  {}: checkpoint {}, blob {}",
                    d.id,
                    verdict(d.first_correct),
                    verdict(d.second_correct)
                )?;
            }
        }
        let flag = match tolerance {
            Tolerance::Points(_) if args.tolerance.is_none() => "default --tolerance",
            Tolerance::Points(_) => "--tolerance",
            Tolerance::Images(_) => "--tolerance-images",
        };
        outln!(
            "accuracy gap {gap:.2} pp ({gap_images} image(s)), tolerance {tolerance} \
             ({flag}): {}",
            if ok {
                "within tolerance"
            } else {
                "PAST TOLERANCE"
            }
        )?;
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
