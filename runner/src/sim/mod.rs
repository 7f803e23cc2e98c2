//! `tfgrasp sim`: a simulated Franka Panda with a RealSense-D435-like camera
//! on its hand, scoring grasps against the true scene.
//!
//! Per scene: build the scene ([`scene::random_scene`] with seed
//! `cfg.seed + index`, or the scene file), place the camera by forward
//! kinematics ([`panda::camera_pose`]), ray-cast a depth frame
//! ([`render::render`]), add sensor noise ([`noise::NoiseModel`]), hand the
//! frame to the detector closure (the same preprocessing, engine and
//! post-processing as `detect`), fit its best grasp to the depth profile
//! under its closing line ([`crate::profile`], as `detect` does with
//! intrinsics), lift it into the
//! base frame ([`grasp::grasp_from_pixels`]) and score it ([`score::score`]).
//!
//! Module map: [`geom`] vectors/transforms/RNG, [`solid`] primitive
//! intersections, [`scene`] scene description and files, [`panda`]
//! kinematics, [`render`] ray casting, [`noise`] sensor model, [`grasp`]
//! base-frame grasps, [`score`] evaluation, [`export`] images and
//! Cornell-format datasets.

pub mod export;
pub mod geom;
pub mod grasp;
pub mod noise;
pub mod panda;
pub mod render;
pub mod scene;
pub mod score;
pub mod solid;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::camera::PixelGrasp;
use crate::camera::{Intrinsics, IntrinsicsError};
use crate::profile::{self, ProfileParams};
pub use grasp::GraspPose;
use noise::NoiseModel;
use scene::{Scene, SceneError, SceneObject, SceneParams};
use score::{FailureReason, ScoreParams};

/// The depth frame type the detector receives: `crate::frame::DepthImage`
/// (row-major metres in `metres`, NaN for missing), the same type `detect`
/// decodes from files.
pub use crate::frame::DepthImage;

/// Simulation settings; [`Default`] is the ready pose, noise on, 1 random scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    /// Number of scenes (with a scene file: trials of that scene with
    /// different noise seeds).
    pub scenes: usize,
    /// Base seed: scene `i` uses seed `seed + i` (wrapping), so
    /// `--seed S+i --scenes 1` reproduces it.
    pub seed: u64,
    /// Panda joint configuration (rad) placing the camera.
    pub joints: [f64; 7],
    /// Whether to apply the sensor noise model (off: exact depth, holes only
    /// where nothing is hit).
    pub noise: bool,
    /// Sensor noise parameters.
    pub noise_model: NoiseModel,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Scene file to use instead of random scenes.
    pub scene_file: Option<PathBuf>,
    /// Directory to write each frame with its grasp drawn into.
    pub draw_dir: Option<PathBuf>,
    /// Scorer parameters.
    pub score: ScoreParams,
    /// Fitting detections to the depth profile under their closing lines
    /// before planning ([`profile::fit_to_profile`]): the executed grasp is
    /// the first detection, in order of quality, that fits, fitted (the best
    /// detection as given if none does). `None` executes the best detection
    /// as the network gave it.
    pub profile_fit: Option<ProfileParams>,
    /// Table top height for random scenes (m, base frame).
    pub table_z: f64,
    /// Random objects are placed over this central fraction of the image's
    /// footprint on the table.
    pub placement_fraction: f64,
    /// Random scenes hold 1 to this many objects.
    pub max_objects: usize,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            scenes: 1,
            seed: 0,
            joints: panda::ready_pose(),
            noise: true,
            noise_model: NoiseModel::default(),
            intrinsics: Intrinsics::D435_640X480,
            scene_file: None,
            draw_dir: None,
            score: ScoreParams::default(),
            profile_fit: Some(ProfileParams::default()),
            table_z: 0.0,
            placement_fraction: 0.3,
            max_objects: 3,
        }
    }
}

/// Largest number of scenes one run accepts.
pub const MAX_SCENES: usize = 1_000_000;
/// Largest simulated frame, in pixels (4096 x 4096).
pub const MAX_PIXELS: usize = 1 << 24;

/// Simulation failures.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A setting is out of range.
    #[error("invalid simulation settings: {0}")]
    Config(String),
    /// The joint configuration is outside the Panda's limits.
    #[error(transparent)]
    Joints(#[from] panda::JointLimitError),
    /// The intrinsics are invalid.
    #[error(transparent)]
    Intrinsics(#[from] IntrinsicsError),
    /// The scene file could not be used.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// Writing an output file failed.
    #[error("cannot write {path}: {message}")]
    Output {
        /// File or directory.
        path: String,
        /// Cause.
        message: String,
    },
    /// The detector failed on a frame.
    #[error("detector failed on scene {scene}: {source:#}")]
    Detect {
        /// Scene index.
        scene: usize,
        /// Cause.
        source: anyhow::Error,
    },
}

/// One scene's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneResult {
    /// Scene index in the run.
    pub index: usize,
    /// Seed of the scene layout (random scenes) and of the sensor noise.
    pub seed: u64,
    /// The true objects.
    pub objects: Vec<SceneObject>,
    /// How many grasps the detector returned.
    pub detections: usize,
    /// The highest-quality detection, full-frame pixels.
    pub detection: Option<PixelGrasp>,
    /// What was executed: the first detection by quality that fits the depth
    /// profile under its closing line, fitted ([`SimConfig::profile_fit`]);
    /// the best detection itself if none fits or without the fit.
    pub executed: Option<PixelGrasp>,
    /// The executed grasp in the base frame.
    pub grasp: Option<GraspPose>,
    /// Whether the grasp succeeded.
    pub success: bool,
    /// Why not.
    pub reason: Option<FailureReason>,
    /// Index of the object grasped (or attempted).
    pub target: Option<usize>,
    /// Distance between the contacts on the target (m).
    pub contact_width_m: Option<f64>,
}

/// A run's summary; serialises as `{scenes, successes, success_rate, per_scene}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimReport {
    /// Scenes simulated.
    pub scenes: usize,
    /// Successful grasps.
    pub successes: usize,
    /// `successes / scenes` (0 for no scenes).
    pub success_rate: f64,
    /// Per-scene results.
    pub per_scene: Vec<SceneResult>,
}

/// One simulated frame and what produced it.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Seed used for the layout and the noise.
    pub seed: u64,
    /// The true scene.
    pub scene: Scene,
    /// Base → camera optical frame.
    pub camera: geom::Mat4,
    /// The noise-free render.
    pub render: render::Render,
    /// The depth frame the detector sees.
    pub depth: DepthImage,
}

/// Prepared state shared by all frames of a run.
pub struct Simulator {
    cfg: SimConfig,
    camera: geom::Mat4,
    file_scene: Option<Scene>,
    params: SceneParams,
}

impl Simulator {
    /// Validates the settings, runs forward kinematics and loads the scene file.
    pub fn new(cfg: &SimConfig) -> Result<Simulator, SimError> {
        if cfg.scenes > MAX_SCENES {
            return Err(SimError::Config(format!("at most {MAX_SCENES} scenes")));
        }
        if !(cfg.placement_fraction.is_finite()
            && cfg.placement_fraction > 0.0
            && cfg.placement_fraction <= 1.0)
        {
            return Err(SimError::Config(
                "placement_fraction must be in (0, 1]".into(),
            ));
        }
        if !(cfg.table_z.is_finite() && cfg.table_z.abs() <= 2.0) {
            return Err(SimError::Config(
                "table_z must be finite and within 2 m".into(),
            ));
        }
        if cfg.max_objects == 0 || cfg.max_objects > scene::MAX_OBJECTS {
            return Err(SimError::Config(format!(
                "max_objects must be 1..={}",
                scene::MAX_OBJECTS
            )));
        }
        cfg.intrinsics.validate()?;
        if cfg.intrinsics.width * cfg.intrinsics.height > MAX_PIXELS {
            return Err(SimError::Config(format!(
                "at most {MAX_PIXELS} pixels per simulated frame"
            )));
        }
        panda::check_joint_limits(&cfg.joints)?;
        let camera = panda::camera_pose(&cfg.joints);
        let file_scene = cfg.scene_file.as_deref().map(Scene::load).transpose()?;
        let table_z = file_scene.as_ref().map_or(cfg.table_z, |s| s.table_z);
        if camera.origin()[2] <= table_z {
            return Err(SimError::Config("the camera is below the table".into()));
        }
        let mut params =
            SceneParams::under_camera(&camera, &cfg.intrinsics, table_z, cfg.placement_fraction);
        params.max_objects = cfg.max_objects;
        Ok(Simulator {
            cfg: cfg.clone(),
            camera,
            file_scene,
            params,
        })
    }

    /// Base → camera optical frame.
    pub fn camera(&self) -> geom::Mat4 {
        self.camera
    }

    /// Where random objects are placed.
    pub fn scene_params(&self) -> &SceneParams {
        &self.params
    }

    /// Builds and renders frame `index`.
    pub fn frame(&self, index: usize) -> Frame {
        let seed = self.cfg.seed.wrapping_add(index as u64);
        let scene = match &self.file_scene {
            Some(s) => s.clone(),
            None => scene::random_scene(seed, &self.params),
        };
        let render = render::render(&scene, &self.camera, &self.cfg.intrinsics);
        let depth = if self.cfg.noise {
            self.cfg.noise_model.apply(&render, seed)
        } else {
            DepthImage {
                width: render.width,
                height: render.height,
                metres: render.depth.clone(),
            }
        };
        Frame {
            seed,
            scene,
            camera: self.camera,
            render,
            depth,
        }
    }

    /// Plans (see [`SimConfig::profile_fit`]), lifts and scores one of
    /// `detections` on `frame`.
    pub fn evaluate(&self, index: usize, frame: &Frame, detections: &[PixelGrasp]) -> SceneResult {
        let best = profile::by_quality(detections).first().copied();
        let mut result = SceneResult {
            index,
            seed: frame.seed,
            objects: frame.scene.objects.clone(),
            detections: detections.len(),
            detection: best,
            executed: None,
            grasp: None,
            success: false,
            reason: Some(FailureReason::NoDetection),
            target: None,
            contact_width_m: None,
        };
        let Some(best) = best else { return result };
        let executed = (self.cfg.profile_fit.as_ref())
            .and_then(|p| profile::plan(detections, &frame.depth, &self.cfg.intrinsics, p))
            .unwrap_or(best);
        result.executed = Some(executed);
        let Some(pose) =
            grasp::grasp_from_pixels(&executed, &frame.depth, &self.cfg.intrinsics, &frame.camera)
        else {
            result.reason = Some(FailureReason::NoDepth);
            return result;
        };
        let outcome = score::score(&frame.scene, &pose, &self.cfg.score);
        result.grasp = Some(pose);
        result.success = outcome.success;
        result.reason = outcome.reason;
        result.target = outcome.target;
        result.contact_width_m = outcome.contact_width_m();
        result
    }
}

/// Runs `cfg.scenes` simulated grasps, calling `detect` once per frame.
///
/// `detect` receives the full `intrinsics.width x intrinsics.height` depth
/// frame and returns grasps in the same frame's pixels; the one with the
/// highest quality is executed. With `cfg.draw_dir` set, each frame is also
/// written as `sceneNNNN.png` with the executed grasp drawn (see
/// [`export::draw_frame`]).
pub fn run<F>(cfg: &SimConfig, mut detect: F) -> Result<SimReport, SimError>
where
    F: FnMut(&DepthImage) -> anyhow::Result<Vec<PixelGrasp>>,
{
    let sim = Simulator::new(cfg)?;
    if let Some(dir) = &cfg.draw_dir {
        export::create_dir(dir)?;
    }
    let mut per_scene = Vec::with_capacity(cfg.scenes);
    for index in 0..cfg.scenes {
        let frame = sim.frame(index);
        let detections = detect(&frame.depth).map_err(|source| SimError::Detect {
            scene: index,
            source,
        })?;
        let result = sim.evaluate(index, &frame, &detections);
        if let Some(dir) = &cfg.draw_dir {
            let path = dir.join(format!("scene{index:04}.png"));
            export::draw_frame(
                &frame.depth,
                result.executed.as_ref(),
                result.success,
                &path,
            )?;
        }
        per_scene.push(result);
    }
    let successes = per_scene.iter().filter(|r| r.success).count();
    Ok(SimReport {
        scenes: per_scene.len(),
        successes,
        success_rate: if per_scene.is_empty() {
            0.0
        } else {
            successes as f64 / per_scene.len() as f64
        },
        per_scene,
    })
}

/// Small hand-made frames for the planner's tests.
#[cfg(test)]
pub(crate) mod fixtures {
    use super::DepthImage;
    use crate::camera::Intrinsics;

    /// 100 x 100 pixels, focal length 100 pixels, centred.
    pub const SMALL: Intrinsics = Intrinsics {
        fx: 100.0,
        fy: 100.0,
        cx: 50.0,
        cy: 50.0,
        width: 100,
        height: 100,
    };

    /// A [`SMALL`] frame of a table at 0.5 m with a 5 cm block (depth 0.45) over
    /// columns `cols` of every row; missing (NaN) where `hole(row, col)`.
    pub fn block(cols: std::ops::Range<usize>, hole: impl Fn(usize, usize) -> bool) -> DepthImage {
        let mut metres = vec![0.5f32; 100 * 100];
        for row in 0..100 {
            for col in cols.clone() {
                metres[row * 100 + col] = if hole(row, col) { f32::NAN } else { 0.45 };
            }
        }
        DepthImage {
            width: 100,
            height: 100,
            metres,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An oracle detector: the first ground-truth rectangle of the frame.
    #[test]
    fn run_with_an_oracle_detector_mostly_succeeds() {
        let cfg = SimConfig {
            scenes: 6,
            seed: 11,
            ..Default::default()
        };
        let sim = Simulator::new(&cfg).unwrap();
        let mut index = 0;
        let report = run(&cfg, |_depth| {
            let frame = sim.frame(index);
            index += 1;
            let gts = export::ground_truth_grasps(&frame, &cfg.intrinsics, &cfg.score);
            Ok(gts.into_iter().take(1).collect())
        })
        .unwrap();
        assert_eq!(report.scenes, 6);
        assert_eq!(report.per_scene.len(), 6);
        let with_gt = report.per_scene.iter().filter(|r| r.detections > 0).count();
        assert!(report.successes * 10 >= with_gt * 6, "{report:#?}");
        let json = serde_json::to_value(&report).unwrap();
        for key in ["scenes", "successes", "success_rate", "per_scene"] {
            assert!(json.get(key).is_some());
        }
    }

    /// The planner skips a better-scored detection on the bare table and
    /// centres an off-centre one on its object; without the fit the table
    /// grasp is executed.
    #[test]
    fn the_profile_fit_skips_table_grasps_and_centres_off_centre_ones() {
        let fitted = SimConfig {
            seed: 11,
            ..Default::default()
        };
        let sim = Simulator::new(&fitted).unwrap();
        let frame = sim.frame(0);
        let gt = export::ground_truth_grasps(&frame, &fitted.intrinsics, &fitted.score)[0];
        assert!(sim.evaluate(0, &frame, &[gt]).success, "{gt:?}");
        let shift = 0.4 * gt.length;
        let off_centre = PixelGrasp {
            col: gt.col + shift * gt.angle.cos(),
            row: gt.row - shift * gt.angle.sin(),
            length: 0.5 * gt.length,
            quality: 0.9,
            ..gt
        };
        let on_table = PixelGrasp {
            row: 20.0,
            col: 20.0,
            quality: 1.0,
            ..gt
        };
        let r = sim.evaluate(0, &frame, &[on_table, off_centre]);
        assert!(r.success, "{r:#?}");
        assert_eq!(r.detection, Some(on_table));
        let executed = r.executed.unwrap();
        assert!(
            (executed.col - gt.col).abs() < 0.25 * gt.length,
            "{executed:?} {gt:?}"
        );
        assert!(executed.length > off_centre.length);
        let as_given = Simulator::new(&SimConfig {
            profile_fit: None,
            ..fitted
        })
        .unwrap();
        let r = as_given.evaluate(0, &frame, &[on_table, off_centre]);
        assert!(!r.success);
        assert_eq!(r.executed, Some(on_table));
        let r = as_given.evaluate(0, &frame, &[off_centre]);
        assert!(!r.success, "{r:#?}");
    }

    #[test]
    fn no_detection_and_detector_errors() {
        let cfg = SimConfig {
            scenes: 2,
            ..Default::default()
        };
        let r = run(&cfg, |_| Ok(vec![])).unwrap();
        assert_eq!(r.successes, 0);
        assert_eq!(r.per_scene[0].reason, Some(FailureReason::NoDetection));
        let e = run(&cfg, |_| anyhow::bail!("engine exploded")).unwrap_err();
        assert!(e.to_string().contains("engine exploded"));
        let bad = SimConfig {
            joints: [0.0; 7],
            ..Default::default()
        };
        assert!(matches!(
            run(&bad, |_| Ok(vec![])),
            Err(SimError::Joints(_))
        ));
        let missing = SimConfig {
            scene_file: Some("/nonexistent/scene.json".into()),
            ..Default::default()
        };
        assert!(matches!(
            run(&missing, |_| Ok(vec![])),
            Err(SimError::Scene(_))
        ));
    }
}
