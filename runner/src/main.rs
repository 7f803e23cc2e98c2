//! `tfgrasp`: detect grasps in depth frames, run the simulated Panda wrist
//! camera, and benchmark the engine.
//!
//! Every failure is reported as one line `error: ...` on stderr with exit
//! code 2 (command-line usage errors also exit 2, with clap's usage text).
//! Success exits 0. When the reader closes stdout (`tfgrasp detect *.tiff |
//! head -1`) the command stops quietly with exit code 141, as if ended by
//! SIGPIPE (`tfgrasp_host::cli`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, ensure, Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use serde::Serialize;
use serde_json::json;
use tfgrasp_host::json::GraspJson;
use tfgrasp_host::{cli, outln};

use tfgrasp::camera::{Intrinsics, PixelGrasp};
use tfgrasp::draw::{self, ColourMap};
use tfgrasp::firmware;
use tfgrasp::focus;
use tfgrasp::frame::{self, DepthImage, FrameError, RgbImage};
use tfgrasp::pipeline::{
    self, crop_for, phase_name, DetectOptions, Detector, FrameResult, Timings, MAP_SIDE, MAX_GRASPS,
};
use tfgrasp::profile::ProfileParams;
use tfgrasp::sim::{self, SimConfig};
use tfgrasp_core::kernels::Kernels;
use tfgrasp_core::preprocess::Crop;
use tfgrasp_core::Precision;

/// File name of the shipped default model.
const DEFAULT_MODEL: &str = "tfgrasp_c24_d_table.int8.tfg";
/// Environment variable naming a directory that holds [`DEFAULT_MODEL`].
const WEIGHTS_ENV: &str = "TFGRASP_WEIGHTS";

#[derive(Parser)]
#[command(name = "tfgrasp", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Detect grasps in depth frames (f32 TIFF in metres, 16-bit PNG in
    /// millimetres, or Cornell point-cloud text).
    Detect(DetectArgs),
    /// Grasp in simulated scenes seen by a Panda wrist camera and score the grasps.
    Sim(SimArgs),
    /// Time the engine on a fixed synthetic 640x480 depth frame.
    Bench(BenchArgs),
    /// The host side of the microcontroller firmware (used by runner/firmware/qemu.sh).
    #[command(subcommand, hide = true)]
    Firmware(FirmwareCommand),
}

#[derive(Subcommand)]
enum FirmwareCommand {
    /// Write the flash image of a model and the image of a frame (prepared, or
    /// the depth frame itself with `--raw-depth`).
    Image(FirmwareImageArgs),
    /// Turn the firmware's semihosting output into one JSON line.
    Report(FirmwareReportArgs),
}

#[derive(Args)]
struct FirmwareImageArgs {
    #[command(flatten)]
    model: ModelArg,
    /// The depth frame (any format `detect` reads).
    #[arg(value_name = "FRAME")]
    frame: PathBuf,
    /// RGB frame, for RGB-D models.
    #[arg(long, value_name = "RGB", conflicts_with = "raw_depth")]
    rgb: Option<PathBuf>,
    /// Centre of the 224x224 window, as for `detect`.
    #[arg(long, value_name = "ROW,COL", value_parser = parse_crop, allow_hyphen_values = true)]
    crop: Option<(i64, i64)>,
    /// Write the depth frame itself (metres, with the crop's corner), so that the
    /// firmware crops, fills holes and normalises it on the device (depth models).
    #[arg(long)]
    raw_depth: bool,
    /// Where to write the blob image.
    #[arg(long, value_name = "FILE")]
    blob_out: PathBuf,
    /// Where to write the frame image.
    #[arg(long, value_name = "FILE")]
    frame_out: PathBuf,
    /// Write the int8 weights as the model stores them, not paired for the
    /// Cortex-M DSP kernel (the same grasps; to compare the two layouts).
    #[arg(long)]
    plain_weights: bool,
}

#[derive(Args)]
struct FirmwareReportArgs {
    /// The firmware's output.
    #[arg(value_name = "OUTPUT")]
    output: PathBuf,
    /// Board name to report.
    #[arg(long)]
    board: String,
    /// Grasps to report at most, as `detect --grasps`.
    #[arg(long, value_name = "N", default_value_t = 5)]
    grasps: usize,
}

#[derive(Args)]
struct ModelArg {
    /// Model blob (.tfg). Default: tfgrasp_c24_d_table.int8.tfg from the
    /// directory $TFGRASP_WEIGHTS, else from the workspace's weights/ directory.
    #[arg(long, value_name = "M.tfg")]
    model: Option<PathBuf>,
}

#[derive(Clone, Copy, ValueEnum)]
enum CameraArg {
    /// RealSense D435, depth aligned to the 640x480 colour stream (fx = fy = 615).
    D435,
    /// RealSense D435, native 640x480 depth stream (fx = fy = 385).
    D435Depth,
}

#[derive(Args)]
struct DetectArgs {
    #[command(flatten)]
    model: ModelArg,
    /// Depth frames.
    #[arg(required = true, value_name = "FRAME")]
    frames: Vec<PathBuf>,
    /// RGB frame (PNG or TIFF) for RGB-D models: one --rgb per depth frame,
    /// in the same order (`--rgb a.png --rgb b.png a.tiff b.tiff`).
    #[arg(long, value_name = "RGB", action = clap::ArgAction::Append)]
    rgb: Vec<PathBuf>,
    /// Centre of the 224x224 network window in frame pixels (clamped into
    /// the frame, as the reference's Cornell loader does), or `auto`: on the
    /// largest object standing on the table that the hand closes across, as
    /// `sim` aims it (the largest object without --camera or --intrinsics; the
    /// frame centre when nothing stands out). Default: centred.
    #[arg(long, value_name = "ROW,COL|auto", value_parser = parse_detect_crop,
          allow_hyphen_values = true)]
    crop: Option<CropArg>,
    /// Pinhole intrinsics in pixels: also report each grasp in the camera frame.
    #[arg(long, value_name = "FX,FY,CX,CY", value_parser = parse_intrinsics,
          conflicts_with = "camera", allow_hyphen_values = true)]
    intrinsics: Option<[f64; 4]>,
    /// Named camera intrinsics (for 640x480 frames): also report each grasp in
    /// the camera frame.
    #[arg(long, value_enum)]
    camera: Option<CameraArg>,
    /// One JSON object per frame (JSON lines) instead of text.
    #[arg(long)]
    json: bool,
    /// Write the frame (the RGB frame if given, else the colour-mapped depth)
    /// with the grasps drawn. With several frames, each goes to
    /// OUT_<frame stem>.png beside OUT.
    #[arg(long, value_name = "OUT.png")]
    draw: Option<PathBuf>,
    /// Write the network's output maps of each frame (224x224, the crop window)
    /// as DIR/<stem>_quality.png, _angle.png and _width.png.
    #[arg(long, value_name = "DIR")]
    maps: Option<PathBuf>,
    /// Grasps to report per frame at most.
    #[arg(long, value_name = "N", default_value_t = 5,
          value_parser = clap::value_parser!(u16).range(1..=MAX_GRASPS as i64))]
    grasps: u16,
    /// Report grasps as detected. By default, with --camera or --intrinsics,
    /// each grasp is fitted to the depth profile under its closing line
    /// (centred on the object it crosses and opened to clear it, as `sim`
    /// plans) and the fitted ones come first.
    #[arg(long)]
    no_profile_fit: bool,
}

#[derive(Args)]
struct SimArgs {
    #[command(flatten)]
    model: ModelArg,
    /// Scenes to simulate (with --scene: trials of that scene with different
    /// noise seeds).
    #[arg(long, value_name = "N", default_value_t = 1)]
    scenes: usize,
    /// Base seed: scene i uses seed S + i.
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// A scene file (JSON) instead of random scenes.
    #[arg(long, value_name = "FILE")]
    scene: Option<PathBuf>,
    /// Exact depth without the sensor noise model.
    #[arg(long)]
    no_noise: bool,
    /// Print the report as JSON: {scenes, successes, success_rate, per_scene}.
    #[arg(long)]
    json: bool,
    /// Write each frame with its executed grasp as DIR/sceneNNNN.png.
    #[arg(long, value_name = "DIR")]
    draw: Option<PathBuf>,
    /// Write the scenes as a Cornell-format dataset into DIR instead of
    /// running the network.
    #[arg(long, value_name = "DIR", conflicts_with = "draw")]
    export_dataset: Option<PathBuf>,
    /// Keep the crop at the frame centre instead of centring it on the largest
    /// object standing on the table that the hand can close across.
    #[arg(long)]
    fixed_crop: bool,
    /// Execute the network's grasp as detected, without fitting it to the
    /// depth profile under its closing line.
    #[arg(long)]
    no_profile_fit: bool,
    /// Centre the crop on the largest object even where it is wider than the
    /// hand opens (by default such objects come second).
    #[arg(long, conflicts_with = "fixed_crop")]
    any_object: bool,
}

#[derive(Args)]
struct BenchArgs {
    #[command(flatten)]
    model: ModelArg,
    /// Timed runs.
    #[arg(long, value_name = "N", default_value_t = 30,
          value_parser = clap::value_parser!(u32).range(1..=100_000))]
    runs: u32,
    /// Untimed warm-up runs before the timed ones.
    #[arg(long, value_name = "N", default_value_t = 5)]
    warmup: u32,
    /// Time only the selected kernel set (skip the comparison with the others).
    #[arg(long)]
    selected_only: bool,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Detect(args) => detect(args),
        Command::Sim(args) => simulate(args),
        Command::Bench(args) => bench(args),
        Command::Firmware(FirmwareCommand::Image(args)) => firmware_image(args),
        Command::Firmware(FirmwareCommand::Report(args)) => firmware_report(args),
    };
    cli::exit_code(result.map(|()| ExitCode::SUCCESS))
}

/// Reads a depth or RGB frame, naming the file in the error (the decoders'
/// errors other than "cannot read" do not).
fn load<T>(path: &Path, read: fn(&Path) -> Result<T, FrameError>) -> Result<T> {
    read(path).map_err(|e| match e {
        FrameError::Unreadable { .. } => anyhow::Error::new(e),
        other => anyhow::Error::new(other).context(path.display().to_string()),
    })
}

/// Where `detect` puts the network window.
#[derive(Clone, Copy, Debug, PartialEq)]
enum CropArg {
    /// Centred on this (row, col).
    At(i64, i64),
    /// On the object [`focus::object_centre`] picks.
    Auto,
}

fn parse_detect_crop(s: &str) -> Result<CropArg, String> {
    if s.trim() == "auto" {
        return Ok(CropArg::Auto);
    }
    parse_crop(s)
        .map(|(row, col)| CropArg::At(row, col))
        .map_err(|e| format!("{e} (or auto)"))
}

/// The hand the crop is aimed for (`sim`, `detect --crop auto`): the Franka
/// Hand's stroke less the planner's clearance each side, seen with focal
/// length `fx`.
fn hand(fx: f64) -> focus::Hand {
    focus::Hand {
        fx,
        max_width_m: ProfileParams::default().widest_object_m(),
    }
}

fn parse_crop(s: &str) -> Result<(i64, i64), String> {
    let parts = parse_numbers::<i64>(s, 2).map_err(|e| format!("expected ROW,COL: {e}"))?;
    Ok((parts[0], parts[1]))
}

fn parse_intrinsics(s: &str) -> Result<[f64; 4], String> {
    let v = parse_numbers::<f64>(s, 4).map_err(|e| format!("expected FX,FY,CX,CY: {e}"))?;
    Ok([v[0], v[1], v[2], v[3]])
}

fn parse_numbers<T: std::str::FromStr>(s: &str, n: usize) -> Result<Vec<T>, String>
where
    T::Err: std::fmt::Display,
{
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != n {
        return Err(format!("{} comma-separated value(s) given", parts.len()));
    }
    parts
        .iter()
        .map(|p| p.parse::<T>().map_err(|e| format!("{p:?}: {e}")))
        .collect()
}

/// The model path: `--model`, else [`DEFAULT_MODEL`] from `$TFGRASP_WEIGHTS`,
/// else from the workspace's `weights/` (baked in at compile time).
fn model_path(arg: &ModelArg) -> Result<PathBuf> {
    if let Some(path) = &arg.model {
        return Ok(path.clone());
    }
    let env_dir = std::env::var_os(WEIGHTS_ENV).map(PathBuf::from);
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let baked = manifest.parent().unwrap_or(manifest).join("weights");
    for dir in env_dir.iter().chain([&baked]) {
        let candidate = dir.join(DEFAULT_MODEL);
        if candidate.is_file() {
            return Ok(candidate);
        }
    }
    let env_text = match &env_dir {
        Some(dir) => format!("{}", dir.join(DEFAULT_MODEL).display()),
        None => format!("${WEIGHTS_ENV} (not set)"),
    };
    bail!(
        "no --model given and the default model is missing: looked for {env_text} and {}; \
         pass --model M.tfg or set {WEIGHTS_ENV} to the directory holding {DEFAULT_MODEL}",
        baked.join(DEFAULT_MODEL).display()
    )
}

fn open_detector(arg: &ModelArg) -> Result<Detector<'static>> {
    let path = model_path(arg)?;
    Ok(Detector::open(&path)?)
}

fn precision_name(p: Precision) -> &'static str {
    match p {
        Precision::F32 => "f32",
        Precision::F16 => "fp16",
        Precision::Int8 => "int8",
    }
}

// ---------------------------------------------------------------- detect --

/// The intrinsics for a `width x height` frame, if any were asked for.
fn frame_intrinsics(args: &DetectArgs, width: usize, height: usize) -> Result<Option<Intrinsics>> {
    let k = match (args.intrinsics, args.camera) {
        (Some([fx, fy, cx, cy]), _) => Intrinsics {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
        },
        (None, Some(camera)) => {
            let k = match camera {
                CameraArg::D435 => Intrinsics::D435_640X480,
                CameraArg::D435Depth => Intrinsics::D435_DEPTH_640X480,
            };
            ensure!(
                (k.width, k.height) == (width, height),
                "--camera intrinsics are for {}x{} frames but the frame is {width}x{height}: \
                 give --intrinsics FX,FY,CX,CY instead",
                k.width,
                k.height
            );
            k
        }
        (None, None) => return Ok(None),
    };
    k.validate()?;
    Ok(Some(k))
}

/// The file stem of a frame, for output names.
fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "frame".into())
}

/// Where `--draw` writes frame `path` when `count` frames are processed.
fn draw_path(out: &Path, frame: &Path, count: usize) -> PathBuf {
    if count == 1 {
        return out.to_path_buf();
    }
    let ext = out
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "png".into());
    let name = format!("{}_{}.{ext}", stem(out), stem(frame));
    out.with_file_name(name)
}

fn detect(args: &DetectArgs) -> Result<()> {
    ensure!(
        args.rgb.is_empty() || args.rgb.len() == args.frames.len(),
        "{} RGB frame(s) for {} depth frame(s): give one --rgb per frame",
        args.rgb.len(),
        args.frames.len()
    );
    let mut detector = open_detector(&args.model)?;
    let chans = detector.in_chans();
    if chans == 1 && !args.rgb.is_empty() {
        bail!(
            "the model takes depth only (1 input channel) but --rgb was given: drop --rgb or \
             use an RGB-D model"
        );
    }
    if chans != 1 && args.rgb.is_empty() {
        bail!("the model takes {chans} input channels (depth and RGB): add --rgb RGB...");
    }
    if let Some(dir) = &args.maps {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    for (i, path) in args.frames.iter().enumerate() {
        let here = || path.display().to_string();
        let depth = load(path, frame::load_depth)?;
        let rgb = match args.rgb.get(i) {
            Some(rgb_path) => Some(load(rgb_path, frame::load_rgb)?),
            None => None,
        };
        let intrinsics = frame_intrinsics(args, depth.width, depth.height).with_context(here)?;
        let crop_centre = match args.crop {
            Some(CropArg::At(row, col)) => Some((row, col)),
            Some(CropArg::Auto) => {
                focus::object_centre(&depth, intrinsics.map(|k| hand(k.fx)).as_ref())
            }
            None => None,
        };
        let opts = DetectOptions {
            crop_centre,
            max_grasps: usize::from(args.grasps),
            intrinsics,
            maps: args.maps.is_some(),
            profile_fit: (!args.no_profile_fit).then(ProfileParams::default),
        };
        let result = detector
            .detect(&depth, rgb.as_ref(), &opts)
            .with_context(here)?;
        if args.json {
            outln!("{}", frame_json(path, &depth, &result, &opts))?;
        } else {
            print_frame_text(path, &depth, &result, &opts)?;
        }
        if let Some(out) = &args.draw {
            let out = draw_path(out, path, args.frames.len());
            draw_frame(&depth, rgb.as_ref(), &result, &out)?;
        }
        if let (Some(dir), Some(maps)) = (&args.maps, &result.maps) {
            let s = stem(path);
            let planes = [
                ("quality", &maps.quality, ColourMap::QUALITY),
                ("angle", &maps.angle, ColourMap::ANGLE),
                ("width", &maps.width, ColourMap::viridis_fit(&maps.width)),
            ];
            for (name, values, colours) in planes {
                let img = draw::map_png(values, MAP_SIDE, MAP_SIDE, colours);
                draw::save_png(&img, &dir.join(format!("{s}_{name}.png")))?;
            }
        }
    }
    Ok(())
}

// -------------------------------------------------------------- firmware --

fn firmware_image(args: &FirmwareImageArgs) -> Result<()> {
    let path = model_path(&args.model)?;
    let blob = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let detector = Detector::open(&path)?;
    let depth = load(&args.frame, frame::load_depth)?;
    let rgb = match &args.rgb {
        Some(p) => Some(load(p, frame::load_rgb)?),
        None => None,
    };
    let opts = DetectOptions {
        crop_centre: args.crop,
        ..DetectOptions::default()
    };
    let config = detector.model().config();
    let frame = if args.raw_depth {
        if config.in_chans != 1 {
            bail!(
                "--raw-depth takes a depth model; this one has {} input channels",
                config.in_chans
            );
        }
        let crop = crop_for(&depth, &opts).with_context(|| args.frame.display().to_string())?;
        firmware::depth_frame_image(crop, &depth)
    } else {
        let (crop, input) = firmware::prepared_input(config, &depth, rgb.as_ref(), &opts)
            .with_context(|| args.frame.display().to_string())?;
        firmware::frame_image(crop, &input)
    };
    let write = |out: &Path, bytes: Vec<u8>| {
        std::fs::write(out, bytes).with_context(|| format!("cannot write {}", out.display()))
    };
    let image = if args.plain_weights {
        firmware::blob_image(&blob)
    } else {
        let paired = firmware::paired_blob(&blob).with_context(|| path.display().to_string())?;
        firmware::blob_image(paired.as_bytes())
    };
    write(&args.blob_out, image)?;
    write(&args.frame_out, frame)
}

fn firmware_report(args: &FirmwareReportArgs) -> Result<()> {
    let text = std::fs::read_to_string(&args.output)
        .with_context(|| format!("cannot read {}", args.output.display()))?;
    let report = firmware::parse_report(&text).map_err(anyhow::Error::msg)?;
    let grasps: Vec<JsonGrasp> = report
        .grasps
        .iter()
        .take(args.grasps)
        .map(|g| JsonGrasp::new(g, None))
        .collect();
    let mem = |k: &str| report.memory.get(k).copied().unwrap_or(0);
    let phases: serde_json::Map<String, serde_json::Value> = report
        .phases
        .iter()
        .map(|(name, ticks)| (name.clone(), report.instructions(*ticks).into()))
        .collect();
    let value = json!({
        "board": args.board,
        "kernels": report.kernels,
        "grasps": grasps,
        "instructions": report.frame_instructions(),
        "arena_bytes": mem("arena"),
        "stack_bytes": mem("stack"),
        "flash_bytes": mem("image") + mem("blob"),
        "ram_bytes": mem("ram"),
        "image_flash_bytes": mem("image"),
        "blob_bytes": mem("blob"),
        "frame_bytes": mem("frame"),
        "instructions_by_phase": phases,
    });
    outln!("{value}")?;
    Ok(())
}

#[derive(Serialize)]
struct JsonCamera {
    x: f64,
    y: f64,
    z: f64,
    yaw: f64,
    opening: f64,
}

#[derive(Serialize)]
struct JsonGrasp {
    #[serde(flatten)]
    grasp: GraspJson,
    /// Present when intrinsics are known; null when no valid depth is near the centre.
    #[serde(skip_serializing_if = "Option::is_none")]
    camera: Option<Option<JsonCamera>>,
    /// Present when the profile fit ran: whether it moved and opened this grasp.
    #[serde(skip_serializing_if = "Option::is_none")]
    fitted: Option<bool>,
}

impl JsonGrasp {
    /// The fields `detect --json` prints, in frame pixels; `camera` as for
    /// [`JsonGrasp::camera`]. The firmware report uses the same, so its grasps
    /// compare with the host's as text.
    fn new(g: &tfgrasp_core::Grasp, camera: Option<Option<JsonCamera>>) -> Self {
        Self {
            grasp: g.into(),
            camera,
            fitted: None,
        }
    }
}

fn frame_json(
    path: &Path,
    depth: &DepthImage,
    result: &FrameResult,
    opts: &DetectOptions,
) -> serde_json::Value {
    let grasps: Vec<JsonGrasp> = result
        .grasps
        .iter()
        .map(|g| {
            let camera = opts.intrinsics.map(|_| {
                g.camera.map(|c| JsonCamera {
                    x: c.position_m[0],
                    y: c.position_m[1],
                    z: c.position_m[2],
                    yaw: c.yaw_rad,
                    opening: c.opening_m,
                })
            });
            JsonGrasp {
                fitted: fits(opts).then_some(g.fitted),
                ..JsonGrasp::new(&g.to_core(), camera)
            }
        })
        .collect();
    json!({
        "frame": path.display().to_string(),
        "width": depth.width,
        "height": depth.height,
        "crop": {"top": result.crop.top, "left": result.crop.left, "size": MAP_SIDE},
        "holes_filled": result.holes_filled,
        "grasps": grasps,
    })
}

/// Whether `detect` fits grasps to the depth profile with `opts`.
fn fits(opts: &DetectOptions) -> bool {
    opts.intrinsics.is_some() && opts.profile_fit.is_some()
}

fn print_frame_text(
    path: &Path,
    depth: &DepthImage,
    result: &FrameResult,
    opts: &DetectOptions,
) -> Result<()> {
    let Crop { top, left } = result.crop;
    outln!(
        "{}: {}x{}, crop top {top} left {left}, {} grasp(s), {:.1} ms",
        path.display(),
        depth.width,
        depth.height,
        result.grasps.len(),
        ms(result.timings.total())
    )?;
    for (i, g) in result.grasps.iter().enumerate() {
        let mut line = format!(
            "  #{}  row {:5.1}  col {:5.1}  angle {:6.1} deg  opening {:5.1} px  quality {:.3}",
            i + 1,
            g.row,
            g.col,
            g.angle.to_degrees(),
            g.length,
            g.quality
        );
        if fits(opts) {
            line.push_str(if g.fitted {
                "  fitted"
            } else {
                "  as detected"
            });
        }
        if opts.intrinsics.is_some() {
            match &g.camera {
                Some(c) => line.push_str(&format!(
                    "  |  camera x {:+.3} y {:+.3} z {:.3} m  yaw {:6.1} deg  opening {:.3} m",
                    c.position_m[0],
                    c.position_m[1],
                    c.position_m[2],
                    c.yaw_rad.to_degrees(),
                    c.opening_m
                )),
                None => line.push_str("  |  camera: no valid depth near the centre"),
            }
        }
        outln!("{line}")?;
    }
    Ok(())
}

/// Draws the frame (RGB if given, else depth coloured over the range inside the
/// network window), the window's outline in grey, and the grasps.
fn draw_frame(
    depth: &DepthImage,
    rgb: Option<&RgbImage>,
    result: &FrameResult,
    out: &Path,
) -> Result<()> {
    let mut img = match rgb {
        Some(rgb) => rgb.clone(),
        None => draw::colourise_depth(depth, Some(result.crop)),
    };
    outline(&mut img, result.crop, [128, 128, 128]);
    let grasps: Vec<_> = result.grasps.iter().map(|g| g.to_core()).collect();
    draw::draw_grasps(&mut img, &grasps);
    draw::save_png(&img, out)?;
    Ok(())
}

/// A 1-pixel rectangle around the crop window.
fn outline(img: &mut RgbImage, crop: Crop, colour: [u8; 3]) {
    let (w, h) = (img.width, img.height);
    let mut put = |row: usize, col: usize| {
        if row < h && col < w {
            let i = (row * w + col) * 3;
            if let Some(px) = img.data.get_mut(i..i + 3) {
                px.copy_from_slice(&colour);
            }
        }
    };
    let (top, left) = (crop.top, crop.left);
    let (bottom, right) = (top + MAP_SIDE - 1, left + MAP_SIDE - 1);
    for col in left..=right {
        put(top, col);
        put(bottom, col);
    }
    for row in top..=bottom {
        put(row, left);
        put(row, right);
    }
}

// ------------------------------------------------------------------- sim --

fn simulate(args: &SimArgs) -> Result<()> {
    // Checked here first so that a bad scene file's error names the file.
    if let Some(path) = &args.scene {
        sim::scene::Scene::load(path).with_context(|| path.display().to_string())?;
    }
    let cfg = SimConfig {
        scenes: args.scenes,
        seed: args.seed,
        noise: !args.no_noise,
        scene_file: args.scene.clone(),
        draw_dir: args.draw.clone(),
        profile_fit: (!args.no_profile_fit).then(ProfileParams::default),
        ..SimConfig::default()
    };
    if let Some(dir) = &args.export_dataset {
        let summary = sim::export::export_dataset(&cfg, dir)?;
        if args.json {
            outln!("{}", serde_json::to_string(&summary)?)?;
        } else {
            outln!(
                "wrote {} sample(s) with {} rectangle(s) to {} ({} scene(s) skipped: no valid \
                 ground-truth grasp)",
                summary.samples,
                summary.rectangles,
                dir.display(),
                summary.skipped
            )?;
        }
        return Ok(());
    }
    let mut detector = open_detector(&args.model)?;
    ensure!(
        detector.in_chans() == 1,
        "the simulator renders depth only but the model takes {} input channels",
        detector.in_chans()
    );
    let opts = DetectOptions {
        max_grasps: MAX_GRASPS,
        ..DetectOptions::default()
    };
    let hand = hand(cfg.intrinsics.fx);
    let report = sim::run(&cfg, |depth| {
        let opts = DetectOptions {
            crop_centre: if args.fixed_crop {
                None
            } else {
                focus::object_centre(depth, (!args.any_object).then_some(&hand))
            },
            ..opts
        };
        let result = detector.detect(depth, None, &opts)?;
        Ok(result
            .grasps
            .iter()
            .map(|g| PixelGrasp {
                row: g.row,
                col: g.col,
                angle: g.angle,
                length: g.length,
                quality: g.quality,
            })
            .collect())
    })?;
    if args.json {
        outln!("{}", serde_json::to_string(&report)?)?;
        return Ok(());
    }
    outln!(
        "{} scene(s) from seed {}{}: {} success(es), success rate {:.1} %",
        report.scenes,
        args.seed,
        if args.no_noise { ", no noise" } else { "" },
        report.successes,
        100.0 * report.success_rate
    )?;
    let mut reasons: Vec<(String, usize)> = Vec::new();
    for r in report.per_scene.iter().filter(|r| !r.success) {
        let name = r
            .reason
            .and_then(|reason| serde_json::to_value(reason).ok())
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_else(|| "unknown".into());
        match reasons.iter_mut().find(|(n, _)| *n == name) {
            Some((_, count)) => *count += 1,
            None => reasons.push((name, 1)),
        }
    }
    reasons.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    if !reasons.is_empty() {
        outln!("failures by reason:")?;
        for (name, count) in reasons {
            outln!("  {name:<24} {count}")?;
        }
    }
    Ok(())
}

// ----------------------------------------------------------------- bench --

/// A fixed synthetic 640x480 depth frame (metres): a slightly tilted table at
/// about 0.6 m with a box, a cylinder and a ball on it, a strip of holes.
fn synthetic_frame() -> DepthImage {
    let (width, height) = (640usize, 480usize);
    let mut metres = Vec::with_capacity(width * height);
    for row in 0..height {
        for col in 0..width {
            let (r, c) = (row as f32, col as f32);
            let mut d = 0.60 + 0.0001 * (r - 240.0) + 0.00003 * (c - 320.0);
            // A box 120 x 60 px, 6 cm tall, rotated by about 20 degrees.
            let (dr, dc) = (r - 230.0, c - 300.0);
            let (u, v) = (0.94 * dc + 0.34 * dr, -0.34 * dc + 0.94 * dr);
            if u.abs() < 60.0 && v.abs() < 30.0 {
                d -= 0.06;
            }
            // A lying cylinder along the columns, 30 px across.
            let dr = r - 300.0;
            if (250.0..400.0).contains(&c) && dr.abs() < 15.0 {
                d -= 0.04 * (1.0 - (dr / 15.0).powi(2)).sqrt();
            }
            // A ball of radius 25 px.
            let (br, bc) = (r - 200.0, c - 420.0);
            let q = 1.0 - (br * br + bc * bc) / 625.0;
            if q > 0.0 {
                d -= 0.05 * q.sqrt();
            }
            // Holes along the box's edge, as a stereo camera leaves them.
            if (u.abs() - 60.0).abs() < 2.0 && v.abs() < 30.0 && (row + col) % 3 == 0 {
                d = f32::NAN;
            }
            metres.push(d);
        }
    }
    DepthImage {
        width,
        height,
        metres,
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Median (mean of the two middle values for an even count) of `v` in ms.
fn median_ms(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => v[n / 2],
        _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// Nearest-rank 99th percentile of `v` in ms.
fn p99_ms(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n => v[((0.99 * n as f64).ceil() as usize).clamp(1, n) - 1],
    }
}

/// Runs `warmup` untimed and `runs` timed frames, returning the timed ones.
fn time_runs(
    detector: &mut Detector<'_>,
    depth: &DepthImage,
    warmup: u32,
    runs: u32,
) -> Result<Vec<Timings>> {
    let opts = DetectOptions::default();
    for _ in 0..warmup {
        detector.detect(depth, None, &opts)?;
    }
    (0..runs)
        .map(|_| Ok(detector.detect(depth, None, &opts)?.timings))
        .collect()
}

fn bench(args: &BenchArgs) -> Result<()> {
    let path = model_path(&args.model)?;
    let mut detector = Detector::open(&path)?;
    ensure!(
        detector.in_chans() == 1,
        "bench runs depth-only models; this one takes {} input channels",
        detector.in_chans()
    );
    let depth = synthetic_frame();
    let selected = detector.kernels();
    let timings = time_runs(&mut detector, &depth, args.warmup, args.runs)?;
    let runs_ms: Vec<f64> = timings.iter().map(|t| ms(t.total())).collect();
    let mut totals = runs_ms.clone();
    let median = median_ms(&mut totals);
    let p99 = p99_ms(&mut totals);

    let mut stages: Vec<(String, f64)> = Vec::new();
    let mut stage = |name: String, mut values: Vec<f64>| {
        stages.push((name, median_ms(&mut values)));
    };
    stage(
        "prepare".into(),
        timings.iter().map(|t| ms(t.prepare)).collect(),
    );
    if let Some(first) = timings.first() {
        for (k, (phase, _)) in first.stages.iter().enumerate() {
            let values = timings
                .iter()
                .filter_map(|t| t.stages.get(k).map(|s| ms(s.1)))
                .collect();
            stage(phase_name(*phase), values);
        }
    }
    stage(
        "detect".into(),
        timings.iter().map(|t| ms(t.detect)).collect(),
    );

    // Every other kernel set in the same process, for the speed-ups.
    let mut sets: Vec<(&'static str, f64)> = Vec::new();
    for kernels in pipeline::kernel_sets() {
        if kernels.name == selected.name {
            sets.push((kernels.name, median));
            continue;
        }
        if args.selected_only {
            continue;
        }
        detector.set_kernels(kernels);
        let runs = time_runs(&mut detector, &depth, args.warmup.min(2), args.runs)?;
        sets.push((
            kernels.name,
            median_ms(&mut runs.iter().map(|t| ms(t.total())).collect::<Vec<_>>()),
        ));
    }
    detector.set_kernels(selected);
    // Absent with --selected-only unless the selected set is the portable one.
    let portable_ms = sets
        .iter()
        .find(|(name, _)| *name == Kernels::PORTABLE.name)
        .map(|s| s.1);
    let speedup = portable_ms.map(|p| p / median);
    let cfg = *detector.model().config();
    let working = detector.working_bytes();
    let precision = precision_name(detector.precision());

    if args.json {
        let value = json!({
            "model": path.display().to_string(),
            "precision": precision,
            "embed_dim": cfg.embed_dim,
            "frame": {"width": depth.width, "height": depth.height},
            "runs": args.runs,
            "warmup": args.warmup,
            "median_ms": median,
            "p99_ms": p99,
            "runs_ms": runs_ms,
            "working_memory_bytes": working,
            "stages": stages
                .iter()
                .map(|(name, m)| json!({"name": name, "median_ms": m}))
                .collect::<Vec<_>>(),
            "kernels": {
                "selected": selected.name,
                "selected_median_ms": median,
                "portable_median_ms": portable_ms,
                "speedup_vs_portable": speedup,
                "sets": sets
                    .iter()
                    .map(|(name, m)| json!({"name": name, "median_ms": m}))
                    .collect::<Vec<_>>(),
            },
        });
        outln!("{value}")?;
        return Ok(());
    }
    outln!(
        "{} ({precision}, embed {}), kernels {}, {} run(s) after {} warm-up, synthetic {}x{} \
         depth frame",
        path.display(),
        cfg.embed_dim,
        selected.name,
        args.runs,
        args.warmup,
        depth.width,
        depth.height
    )?;
    outln!("latency per frame (prepare + infer + detect): median {median:.2} ms, p99 {p99:.2} ms")?;
    outln!(
        "working memory: {working} bytes ({:.1} KiB)",
        working as f64 / 1024.0
    )?;
    outln!("stages (median ms):")?;
    for (name, m) in &stages {
        outln!("  {name:<12} {m:8.3}")?;
    }
    if args.selected_only {
        outln!("kernels: {} only (--selected-only)", selected.name)?;
    } else if sets.len() == 1 {
        outln!("kernels: portable only (no SIMD set detected on this CPU)")?;
    } else {
        outln!("kernels (median ms, speed-up over portable):")?;
        for (name, m) in &sets {
            let mark = if *name == selected.name {
                " (selected)"
            } else {
                ""
            };
            let portable = portable_ms.unwrap_or(*m);
            outln!("  {name:<16} {m:8.2}  {:5.2}x{mark}", portable / m)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_pairs_and_quads() {
        assert_eq!(parse_crop("302,285"), Ok((302, 285)));
        assert_eq!(parse_crop(" -3 , 4"), Ok((-3, 4)));
        assert!(parse_crop("1").is_err());
        assert!(parse_crop("a,b").is_err());
        assert_eq!(
            parse_intrinsics("615,615,320,240"),
            Ok([615.0, 615.0, 320.0, 240.0])
        );
        assert!(parse_intrinsics("1,2,3").is_err());
    }

    #[test]
    fn draw_paths_append_the_frame_stem_for_several_frames() {
        let out = Path::new("/tmp/out.png");
        assert_eq!(draw_path(out, Path::new("a/pcd0100d.tiff"), 1), out);
        assert_eq!(
            draw_path(out, Path::new("a/pcd0100d.tiff"), 2),
            Path::new("/tmp/out_pcd0100d.png")
        );
    }

    #[test]
    fn percentiles() {
        let mut v = vec![3.0, 1.0, 2.0, 10.0];
        assert_eq!(median_ms(&mut v), 2.5);
        assert_eq!(p99_ms(&mut v), 10.0);
        let mut one = vec![4.0];
        assert_eq!(p99_ms(&mut one), 4.0);
    }

    #[test]
    fn synthetic_frame_is_valid() {
        let f = synthetic_frame();
        assert_eq!(f.metres.len(), 640 * 480);
        assert!(f.valid_pixels() > 640 * 470);
    }
}
