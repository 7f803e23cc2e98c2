//! The glue between decoded frames and `tfgrasp-core`: one [`Detector`] runs
//! preprocessing, the network and post-processing on a frame and maps the
//! grasps back into the frame's pixels (and, with intrinsics, into the
//! camera's optical frame).
//!
//! `tfgrasp detect`, `tfgrasp sim` and `tfgrasp bench` all go through
//! [`Detector::detect`], so what the simulator scores and what the benchmark
//! times is exactly what `detect` prints.
//!
//! # Memory
//!
//! A [`tfgrasp_core::Model`] borrows the blob's bytes, and checking a blob
//! (a CRC over all of it, then every tensor header) costs milliseconds for
//! the 7 MB embed-48 model, so the model is built once and kept. The
//! [`Detector`] therefore borrows its blob: [`Detector::new`] takes the bytes
//! from the caller, and [`Detector::open`] reads a file and leaks the bytes
//! into a `&'static` slice, as it does the int8 weights it packs for the
//! kernels' product (the same size as the blob's weights) — one allocation
//! each per model per process, which a command-line run frees at exit anyway. The arena (the engine's working
//! memory, [`tfgrasp_core::plan::MemoryPlan::working_bytes`]) is allocated
//! once per detector and reused for every frame.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use tfgrasp_core::kernels::{Kernels, PanelGroup};
use tfgrasp_core::points::{Observer, Phase};
use tfgrasp_core::postprocess::PostParams;
use tfgrasp_core::preprocess::{Crop, DepthFrame, RgbFrame};
use tfgrasp_core::{BlobError, Engine, EngineError, Model, Plane, Precision};
use tfgrasp_host::blob::AlignedBlob;

use crate::camera::{CameraGrasp, Intrinsics, PixelGrasp};
use crate::frame::{DepthImage, FrameError, RgbImage};
use crate::profile::{fit_all, ProfileParams};

/// Side of the network input and output maps, and pixels of one map (the core's constants).
pub use tfgrasp_core::config::{IMAGE_SIZE as MAP_SIDE, MAP_PIXELS};
/// Most grasps one frame can return (the reference's peak spacing of 20 px
/// leaves room for at most 81 in a 224x224 map; 64 is plenty).
pub const MAX_GRASPS: usize = 64;

/// Why a frame could not be processed.
#[derive(Debug)]
pub enum DetectError {
    /// The model file could not be read.
    ModelFile {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The model blob is invalid.
    Model(BlobError),
    /// The engine rejected the frame (crop outside the frame, no valid depth
    /// in the crop, ...).
    Engine(EngineError),
    /// The colour frame does not fit the depth frame.
    Frame(FrameError),
    /// The inputs given do not match the model's input channels.
    Channels {
        /// The model's input channels.
        model: u8,
        /// Whether an RGB frame was given.
        rgb_given: bool,
    },
}

impl fmt::Display for DetectError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ModelFile { path, message } => {
                write!(f, "cannot read model {}: {message}", path.display())
            }
            Self::Model(e) => write!(f, "invalid model: {e}"),
            Self::Engine(e) => write!(f, "{e}"),
            Self::Frame(e) => write!(f, "{e}"),
            Self::Channels { model, rgb_given } => match (model, rgb_given) {
                (1, true) => f.write_str(
                    "the model takes depth only (1 input channel) but an RGB frame was given: \
                     drop --rgb or use an RGB-D model",
                ),
                (1, false) => f.write_str("the model takes depth only"),
                (m, false) => write!(
                    f,
                    "the model takes {m} input channels (depth and RGB) but no RGB frame was \
                     given: add --rgb"
                ),
                (m, true) => write!(f, "the model takes {m} input channels"),
            },
        }
    }
}

impl std::error::Error for DetectError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Frame(e) => Some(e),
            _ => None,
        }
    }
}

impl From<EngineError> for DetectError {
    fn from(e: EngineError) -> Self {
        Self::Engine(e)
    }
}

impl From<FrameError> for DetectError {
    fn from(e: FrameError) -> Self {
        Self::Frame(e)
    }
}

/// The fastest matrix kernels this CPU supports ([`Kernels::detect`]: the
/// AVX-512 VNNI set, else the AVX2/FMA/F16C set on x86-64 as CPUID reports
/// them, else the portable ones).
pub fn best_kernels() -> Kernels {
    Kernels::detect()
}

/// Every kernel set this CPU runs, slowest first: the portable ones, then on
/// x86-64 the AVX2 set and the AVX-512 VNNI set as supported. The last is
/// [`best_kernels`].
pub fn kernel_sets() -> Vec<Kernels> {
    Kernels::supported().into_iter().collect()
}

/// What to do with one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectOptions {
    /// Centre `(row, col)` of the 224x224 window (the reference Cornell rule,
    /// clamped into the frame); `None` centres it in the frame.
    pub crop_centre: Option<(i64, i64)>,
    /// Grasps to return at most (capped at [`MAX_GRASPS`]).
    pub max_grasps: usize,
    /// Camera intrinsics: with them every grasp is also lifted into the
    /// camera's optical frame.
    pub intrinsics: Option<Intrinsics>,
    /// Whether to copy out the three output maps.
    pub maps: bool,
    /// With `intrinsics`: fit each grasp to the depth profile under its
    /// closing line and list the fitted ones first ([`fit_all`]), so
    /// that the first grasp is the one the simulator's planner executes
    /// ([`crate::profile::plan`]).
    pub profile_fit: Option<ProfileParams>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            crop_centre: None,
            max_grasps: 5,
            intrinsics: None,
            maps: false,
            profile_fit: None,
        }
    }
}

/// A grasp in the original frame's pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameGrasp {
    /// Centre row (pixels, down).
    pub row: f32,
    /// Centre column (pixels, right).
    pub col: f32,
    /// Closing-line angle (rad, in (-pi/2, pi/2]; see [`crate::camera`]).
    pub angle: f32,
    /// Opening along the closing line (pixels).
    pub length: f32,
    /// Jaw size across the closing line (pixels; the reference's length / 2).
    pub jaw: f32,
    /// Blurred network quality at the centre.
    pub quality: f32,
    /// The grasp in the optical frame, with intrinsics and a valid depth near
    /// the centre.
    pub camera: Option<CameraGrasp>,
    /// The depth used for `camera` (m).
    pub depth_m: Option<f64>,
    /// Whether the profile fit moved and opened the grasp as detected
    /// ([`DetectOptions::profile_fit`]).
    pub fitted: bool,
}

impl FrameGrasp {
    /// The grasp as `tfgrasp_core::Grasp` (for drawing), in frame pixels.
    pub fn to_core(&self) -> tfgrasp_core::Grasp {
        tfgrasp_core::Grasp {
            row: self.row,
            col: self.col,
            angle: self.angle,
            length: self.length,
            jaw: self.jaw,
            quality: self.quality,
        }
    }

    /// The grasp as the planner takes it ([`fit_all`]).
    pub fn to_pixel(&self) -> PixelGrasp {
        PixelGrasp {
            row: self.row,
            col: self.col,
            angle: self.angle,
            length: self.length,
            quality: self.quality,
        }
    }
}

/// The decoded output maps of one frame, 224x224 row-major each, in the crop
/// window: raw quality, angle in radians, opening in pixels (before the
/// post-processing blur).
#[derive(Clone, Debug, PartialEq)]
pub struct OutputMaps {
    /// Grasp quality.
    pub quality: Vec<f32>,
    /// Grasp angle (rad).
    pub angle: Vec<f32>,
    /// Gripper opening (pixels).
    pub width: Vec<f32>,
}

/// Where one frame's time went.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Timings {
    /// Crop, hole fill and normalisation.
    pub prepare: Duration,
    /// The forward pass, by phase, in order.
    pub stages: Vec<(Phase, Duration)>,
    /// The whole forward pass.
    pub infer: Duration,
    /// Post-processing (blur and peak search).
    pub detect: Duration,
}

impl Timings {
    /// Prepare, infer and detect together.
    pub fn total(&self) -> Duration {
        self.prepare + self.infer + self.detect
    }
}

/// A snake-case name for a forward-pass phase (`patch_embed`, `encoder0`,
/// ..., `bottleneck`, `decoder0`, ..., `heads`).
pub fn phase_name(phase: Phase) -> String {
    match phase {
        Phase::PatchEmbed => "patch_embed".into(),
        Phase::Encoder(i) => format!("encoder{i}"),
        Phase::Bottleneck => "bottleneck".into(),
        Phase::Decoder(i) => format!("decoder{i}"),
        Phase::Heads => "heads".into(),
    }
}

/// One frame's result.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameResult {
    /// The 224x224 window the network saw.
    pub crop: Crop,
    /// Grasps in frame pixels, strongest first.
    pub grasps: Vec<FrameGrasp>,
    /// The output maps, if asked for.
    pub maps: Option<OutputMaps>,
    /// Depth holes filled in the crop.
    pub holes_filled: usize,
    /// Where the time went.
    pub timings: Timings,
}

/// Records the time at each phase boundary of a forward pass.
struct StageTimer {
    last: Instant,
    stages: Vec<(Phase, Duration)>,
}

impl Observer for StageTimer {
    fn observes_values(&self) -> bool {
        false
    }

    fn stage_done(&mut self, phase: Phase) {
        let now = Instant::now();
        self.stages.push((phase, now - self.last));
        self.last = now;
    }
}

/// A loaded model with its working memory.
pub struct Detector<'b> {
    model: Model<'b>,
    arena: Vec<u8>,
    kernels: Kernels,
}

impl Detector<'static> {
    /// Reads a `.tfg` blob and builds a detector using [`best_kernels`], with
    /// the int8 weights packed for them where their product takes packed
    /// panels ([`Detector::with_panels`]).
    ///
    /// The blob's bytes and the packed weights are leaked (see the module
    /// docs): call this once per model per process.
    pub fn open(path: &Path) -> Result<Self, DetectError> {
        let blob = AlignedBlob::read(path).map_err(|e| DetectError::ModelFile {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let blob: &'static AlignedBlob = Box::leak(Box::new(blob));
        let store = vec![PanelGroup::ZERO; Self::panel_groups(blob.as_bytes())?].leak();
        Self::with_panels(blob.as_bytes(), store)
    }
}

impl<'b> Detector<'b> {
    /// A detector for the blob `bytes` (16-byte aligned, e.g.
    /// [`AlignedBlob::as_bytes`]) using [`best_kernels`] on the blob's rows as
    /// they are.
    pub fn new(bytes: &'b [u8]) -> Result<Self, DetectError> {
        let model = Model::from_bytes(bytes).map_err(DetectError::Model)?;
        let arena = vec![0u8; model.plan().arena_bytes()];
        Ok(Self {
            model,
            arena,
            kernels: best_kernels(),
        })
    }

    /// [`PanelGroup`]s the weights of the blob `bytes` take packed for
    /// [`best_kernels`] (0 where their int8 product reads the rows as stored).
    pub fn panel_groups(bytes: &[u8]) -> Result<usize, DetectError> {
        let model = Model::from_bytes(bytes).map_err(DetectError::Model)?;
        Ok(model.packed_groups(&best_kernels()))
    }

    /// As [`Detector::new`], with the int8 weights packed once into `store`
    /// ([`Detector::panel_groups`] long) for [`best_kernels`]' product, so
    /// that no product packs them again. Other kernel sets
    /// ([`Detector::set_kernels`]) read the panels where their product takes
    /// them (the x86 AVX2 and AVX-512 VNNI sets share one layout), else the
    /// blob's rows; every set gives the same bits.
    pub fn with_panels(bytes: &'b [u8], store: &'b mut [PanelGroup]) -> Result<Self, DetectError> {
        let mut detector = Self::new(bytes)?;
        detector
            .model
            .pack_weights(&detector.kernels, store)
            .map_err(DetectError::Engine)?;
        Ok(detector)
    }

    /// The model.
    pub fn model(&self) -> &Model<'b> {
        &self.model
    }

    /// Input channels of the model (1 depth, 3 RGB, 4 RGB-D).
    pub fn in_chans(&self) -> u8 {
        self.model.config().in_chans
    }

    /// Bytes of working memory the engine uses per frame.
    pub fn working_bytes(&self) -> usize {
        self.model.plan().working_bytes()
    }

    /// The matrix kernels in use.
    pub fn kernels(&self) -> Kernels {
        self.kernels
    }

    /// Uses `kernels` from the next frame on.
    pub fn set_kernels(&mut self, kernels: Kernels) {
        self.kernels = kernels;
    }

    /// The model's precision.
    pub fn precision(&self) -> Precision {
        self.model.precision()
    }

    /// Runs the whole pipeline on one frame.
    pub fn detect(
        &mut self,
        depth: &DepthImage,
        rgb: Option<&RgbImage>,
        opts: &DetectOptions,
    ) -> Result<FrameResult, DetectError> {
        let chans = self.in_chans();
        let wants_rgb = chans != 1;
        if wants_rgb != rgb.is_some() {
            return Err(DetectError::Channels {
                model: chans,
                rgb_given: rgb.is_some(),
            });
        }
        if let Some(rgb) = rgb {
            rgb.check_matches(depth)?;
        }
        let (w, h) = (depth.width, depth.height);
        let crop = crop_for(depth, opts)?;

        let mut engine = Engine::new(&self.model, &mut self.arena)?;
        engine.set_kernels(self.kernels);
        let mut timings = Timings::default();

        let start = Instant::now();
        let mut holes_filled = 0;
        if chans != 3 {
            let frame = DepthFrame::Metres {
                data: &depth.metres,
                width: w,
                height: h,
            };
            holes_filled = engine.prepare_depth(&frame, crop)?.filled;
        }
        if let Some(rgb) = rgb {
            let frame = RgbFrame {
                data: &rgb.data,
                width: rgb.width,
                height: rgb.height,
            };
            engine.prepare_rgb(&frame, crop)?;
        }
        timings.prepare = start.elapsed();

        let start = Instant::now();
        let mut timer = StageTimer {
            last: start,
            stages: Vec::with_capacity(12),
        };
        engine.infer_observed(&mut timer)?;
        timings.infer = start.elapsed();
        timings.stages = timer.stages;

        let maps = if opts.maps {
            let read = |plane| -> Result<Vec<f32>, EngineError> {
                (0..MAP_PIXELS)
                    .map(|p| engine.map_value(plane, p))
                    .collect()
            };
            Some(OutputMaps {
                quality: read(Plane::Quality)?,
                angle: read(Plane::Angle)?,
                width: read(Plane::Width)?,
            })
        } else {
            None
        };

        let start = Instant::now();
        let found = engine.detect::<MAX_GRASPS>(&PostParams::default())?;
        timings.detect = start.elapsed();

        let (top, left) = (crop.top as f32, crop.left as f32);
        let frame_grasp = |row: f32, col: f32, length: f32, g: &tfgrasp_core::Grasp, fitted| {
            let lifted = opts
                .intrinsics
                .and_then(|k| lift(&k, depth, row, col, g.angle, length));
            FrameGrasp {
                row,
                col,
                angle: g.angle,
                length,
                jaw: g.jaw,
                quality: g.quality,
                camera: lifted.map(|(c, _)| c),
                depth_m: lifted.map(|(_, d)| d),
                fitted,
            }
        };
        let detected: Vec<FrameGrasp> = found
            .iter()
            .map(|g| frame_grasp(g.row + top, g.col + left, g.length, g, false))
            .collect();
        let mut grasps = match (opts.intrinsics, opts.profile_fit) {
            (Some(k), Some(p)) => {
                let pixels: Vec<PixelGrasp> = detected.iter().map(FrameGrasp::to_pixel).collect();
                fit_all(&pixels, depth, &k, &p)
                    .into_iter()
                    .map(|d| {
                        let (f, g) = (d.grasp, &found[d.detection]);
                        if d.fitted {
                            frame_grasp(f.row, f.col, f.length, g, true)
                        } else {
                            detected[d.detection]
                        }
                    })
                    .collect()
            }
            _ => detected,
        };
        grasps.truncate(opts.max_grasps.min(MAX_GRASPS));
        Ok(FrameResult {
            crop,
            grasps,
            maps,
            holes_filled,
            timings,
        })
    }
}

/// The 224x224 window `detect` runs the network on: around
/// `opts.crop_centre` (clamped into the frame), else centred.
pub fn crop_for(depth: &DepthImage, opts: &DetectOptions) -> Result<Crop, DetectError> {
    let (w, h) = (depth.width, depth.height);
    match opts.crop_centre {
        Some((row, col)) => Crop::around(row, col, w, h),
        None => Crop::centred(w, h),
    }
    .map_err(|e| DetectError::Engine(EngineError::Preprocess(e)))
}

/// The depth at the grasp centre: the centre pixel if it is valid, else the
/// median of the valid depths around it ([`DepthImage::robust_depth`]: a 5x5 window,
/// widened to 11x11 and 21x21 over larger holes).
pub fn centre_depth(depth: &DepthImage, row: f32, col: f32) -> Option<f64> {
    if !(row.is_finite() && col.is_finite()) {
        return None;
    }
    let (r, c) = (row.round(), col.round());
    if r >= 0.0 && c >= 0.0 {
        if let Some(d) = depth.get(r as usize, c as usize) {
            if d.is_finite() && d > 0.0 {
                return Some(f64::from(d));
            }
        }
    }
    depth.robust_depth(f64::from(col), f64::from(row))
}

/// Lifts a frame-pixel grasp into the optical frame at its centre depth.
fn lift(
    k: &Intrinsics,
    depth: &DepthImage,
    row: f32,
    col: f32,
    angle: f32,
    length: f32,
) -> Option<(CameraGrasp, f64)> {
    let d = centre_depth(depth, row, col)?;
    let g = k.grasp_in_camera(
        f64::from(row),
        f64::from(col),
        f64::from(angle),
        f64::from(length),
        d,
    );
    Some((g, d))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centre_depth_prefers_the_pixel_then_the_neighbourhood() {
        let mut metres = vec![0.5f32; 224 * 224];
        metres[100 * 224 + 100] = 0.7;
        let depth = DepthImage {
            width: 224,
            height: 224,
            metres,
        };
        assert_eq!(centre_depth(&depth, 100.0, 100.0), Some(0.7f32 as f64));
        let mut holed = depth.clone();
        for r in 98..=102 {
            for c in 98..=102 {
                holed.metres[r * 224 + c] = f32::NAN;
            }
        }
        holed.metres[99 * 224 + 99] = 0.6;
        assert_eq!(centre_depth(&holed, 100.0, 100.0), Some(0.6f32 as f64));
        assert_eq!(centre_depth(&holed, f32::NAN, 3.0), None);
    }

    #[test]
    fn kernel_sets_run_from_portable_to_best() {
        let sets = kernel_sets();
        assert_eq!(sets[0].name, Kernels::PORTABLE.name);
        assert_eq!(sets.last().unwrap().name, best_kernels().name);
    }

    #[test]
    fn phase_names() {
        assert_eq!(phase_name(Phase::Encoder(2)), "encoder2");
        assert_eq!(phase_name(Phase::Heads), "heads");
    }
}
