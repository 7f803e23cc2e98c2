//! Shared helpers of the integration tests: fixture paths and readers.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;

use tfgrasp_core::points::{Observer, Point};
use tfgrasp_core::{DepthNorm, Engine, Model, ModelConfig, Precision};
use tfgrasp_host::blob::AlignedBlob;
use tfgrasp_quantize::checkpoint;
use tfgrasp_quantize::convert::build_blob;
use tfgrasp_quantize::dataset::{list_samples, load_sample, DatasetSpec};
use tfgrasp_testdata::shared;

/// A fixture folder under `reference/`.
pub fn reference(folder: &str) -> PathBuf {
    shared().join("reference").join(folder)
}

/// A tensor read from a safetensors file.
pub struct Fixture {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Every f32 tensor of a safetensors file.
pub fn read_tensors(path: &std::path::Path) -> HashMap<String, Fixture> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("fixture parses");
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            let data = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (
                name,
                Fixture {
                    shape: view.shape().to_vec(),
                    data,
                },
            )
        })
        .collect()
}

/// The reference's metadata of a fixture folder.
pub fn meta(folder: &str) -> serde_json::Value {
    let path = reference(folder).join("meta.json");
    serde_json::from_str(&std::fs::read_to_string(&path).expect("meta.json"))
        .expect("meta.json parses")
}

/// The checkpoint of a fixture folder (safetensors when present, else the .pt).
pub fn checkpoint(folder: &str) -> (checkpoint::Checkpoint, ModelConfig) {
    let dir = reference(folder);
    let path = if dir.join("weights.safetensors").exists() {
        dir.join("weights.safetensors")
    } else {
        dir.join("weights.pt")
    };
    checkpoint::load_validated(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The blob of a fixture folder's weights at `precision`.
pub fn blob(folder: &str, precision: Precision, scales: Option<&[f32]>) -> AlignedBlob {
    let (ck, cfg) = checkpoint(folder);
    build_blob(&ck, &cfg, precision, scales).expect("blob builds")
}

/// Records the activations that have a reference name, in the reference's layout.
#[derive(Default)]
pub struct Recorder {
    pub tensors: HashMap<String, Vec<f32>>,
    pub widths: HashMap<String, usize>,
}

impl Recorder {
    /// A recorder that sizes each tensor like the fixture's.
    pub fn like(fixtures: &HashMap<String, Fixture>) -> Self {
        let mut r = Self::default();
        for (name, f) in fixtures {
            r.tensors.insert(name.clone(), vec![f32::NAN; f.data.len()]);
            let width = if f.shape.len() == 3 { f.shape[2] } else { 1 };
            r.widths.insert(name.clone(), width);
        }
        r
    }
}

impl Observer for Recorder {
    fn observe(&mut self, point: Point, index: usize, values: &[f32]) {
        let Some(name) = point.reference_name() else {
            return;
        };
        let name = name.to_string();
        let width = match point {
            Point::Input | Point::Head(_) => 1,
            _ => self.widths.get(&name).copied().unwrap_or(values.len()),
        };
        if let Some(t) = self.tensors.get_mut(&name) {
            t[index * width..index * width + values.len()].copy_from_slice(values);
        }
    }
}

/// Every reference-named point, in forward order.
pub fn forward_order() -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    let mut order = vec!["input".to_string(), "patch_embed".to_string()];
    for s in 0..4 {
        order.push(format!("enc{s}.block0"));
        order.push(format!("enc{s}.block1"));
        if s < 3 {
            order.push(format!("enc{s}.downsample"));
        }
    }
    order.push("bottleneck_norm".into());
    order.push("dec0.expand".into());
    for i in 1..4 {
        order.push(format!("dec{i}.concat_linear"));
        order.push(format!("dec{i}.block0"));
        order.push(format!("dec{i}.block1"));
        if i < 3 {
            order.push(format!("dec{i}.expand"));
        }
    }
    order.push("norm_up".into());
    for h in ["pos", "cos", "sin", "width"] {
        order.push(h.into());
    }
    names.extend(order);
    names
}

/// Largest absolute difference.
pub fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Cosine similarity of two maps, accumulated in f64.
pub fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let (mut ab, mut aa, mut bb) = (0.0f64, 0.0f64, 0.0f64);
    for (x, y) in a.iter().zip(b) {
        ab += f64::from(*x) * f64::from(*y);
        aa += f64::from(*x) * f64::from(*x);
        bb += f64::from(*y) * f64::from(*y);
    }
    ab / (aa.sqrt() * bb.sqrt())
}

/// Difference of two grasp angles modulo pi (a grasp is symmetric), in `[0, pi/2]`.
pub fn angle_diff(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(std::f32::consts::PI);
    d.min(std::f32::consts::PI - d)
}

/// Runs `model` on a fixture input with a recorder attached.
pub fn run_recorded(model: &Model<'_>, fixtures: &HashMap<String, Fixture>) -> (Recorder, Vec<u8>) {
    let mut arena = vec![0u8; model.plan().arena_bytes()];
    let mut rec = Recorder::like(fixtures);
    {
        let mut engine = Engine::new(model, &mut arena).expect("arena fits");
        engine
            .set_input_observed(&fixtures["input"].data, &mut rec)
            .expect("input accepted");
        engine.infer_observed(&mut rec).expect("inference runs");
    }
    (rec, arena)
}

/// Network inputs of the first `count` Cornell samples whose ids are not in
/// `exclude` (calibration data).
pub fn cornell_calibration_inputs(count: usize, exclude: &[String]) -> Vec<Vec<f32>> {
    let spec: DatasetSpec = format!("cornell:{}", shared().join("data/cornell").display())
        .parse()
        .unwrap();
    list_samples(&spec)
        .unwrap()
        .iter()
        .filter(|s| !exclude.contains(&s.id))
        .take(count)
        .map(|s| load_sample(s, 1, DepthNorm::Mean).unwrap().input)
        .collect()
}
