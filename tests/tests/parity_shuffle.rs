//! The pixel-shuffle PatchExpand layout against the Python definition
//! (`TFGrasp(shuffle=True)` of `weights/train/model.py`), in every precision and
//! kernel set, and the layout flag against the reference layout.
//!
//! The fixture `tests/fixtures/shuffle_c24_seed14.safetensors` was written by
//! `weights/train/shuffle_fixture.py` (run it with the training venv to regenerate):
//! the four heads of the Python network at every 3rd row and column, the raw quality
//! maximum and the top-5 grasps, for the weights of
//! `tfgrasp-quantize random-checkpoint --shuffle --seed 14 --embed 24` on the
//! reference's depth crop of Cornell pcd0100. The weights are regenerated here from
//! the seed; no Python runs.

mod common;

use std::collections::HashMap;
use std::path::PathBuf;

use common::*;
use tfgrasp_core::kernels::Kernels;
use tfgrasp_core::postprocess::PostParams;
use tfgrasp_core::{Engine, ExpandLayout, Grasp, Model, ModelConfig, Precision};
use tfgrasp_host::blob::AlignedBlob;
use tfgrasp_quantize::calibrate::{Calibrator, Method};
use tfgrasp_quantize::checkpoint::random::random_checkpoint;
use tfgrasp_quantize::checkpoint::{self, Checkpoint};
use tfgrasp_quantize::convert::build_blob;

const SEED: u64 = 14;
const HEADS: [&str; 4] = ["pos", "cos", "sin", "width"];
/// Rows and columns of the fixture's heads: every `STRIDE`th.
const STRIDE: usize = 3;
const SIDE: usize = 224;
/// f32: max-abs tolerance on the heads (as `parity_f32`'s on every activation).
const F32_TOL: f32 = 1e-3;
/// fp16: max-abs tolerance on the heads (as `parity_quantized`).
const F16_TOL: f32 = 2e-2;
/// int8: least cosine similarity of each head with the Python network's (as `parity_quantized`).
const INT8_MIN_COSINE: f64 = 0.99;
/// int8: top-1 grasp within this many pixels (Chebyshev) of Python's ...
const INT8_MAX_PIXELS: f32 = 3.0;
/// ... and this angle (radians, modulo pi), as `parity_quantized` states for f32.
const INT8_MAX_ANGLE: f32 = 0.1;

fn shuffle_config() -> ModelConfig {
    ModelConfig::DEPTH_C24.with_expand_layout(ExpandLayout::PixelShuffle)
}

fn fixture() -> HashMap<String, Fixture> {
    let path = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/fixtures/shuffle_c24_seed14.safetensors"
    ));
    read_tensors(&path)
}

/// The reference's depth crop of Cornell pcd0100, as the fixture's script used it.
fn input() -> Vec<f32> {
    let path = reference("trained_c24_d_cornell01").join("pcd0100_activations.safetensors");
    read_tensors(&path).remove("input").expect("input").data
}

/// The seeded shuffle checkpoint, validated as an import would.
fn shuffle_checkpoint() -> Checkpoint {
    let cfg = shuffle_config();
    let ck = random_checkpoint(&cfg, SEED);
    assert_eq!(checkpoint::infer_config(&ck).unwrap(), cfg);
    checkpoint::validate(&ck, &cfg).unwrap();
    ck
}

/// Every 3rd row and column of a 224 x 224 map.
fn strided(map: &[f32]) -> Vec<f32> {
    (0..SIDE)
        .step_by(STRIDE)
        .flat_map(|r| (0..SIDE).step_by(STRIDE).map(move |c| map[r * SIDE + c]))
        .collect()
}

/// The four raw heads (full maps) and the top-5 grasps of `model` with kernels `k`.
fn run(model: &Model<'_>, k: Kernels, input: &[f32]) -> (HashMap<String, Vec<f32>>, Vec<Grasp>) {
    let sized: HashMap<String, Fixture> = HEADS
        .iter()
        .map(|h| {
            let f = Fixture {
                shape: vec![1, 1, SIDE, SIDE],
                data: vec![0.0; SIDE * SIDE],
            };
            (h.to_string(), f)
        })
        .collect();
    let mut rec = Recorder::like(&sized);
    let mut arena = vec![0u8; model.plan().arena_bytes()];
    let mut engine = Engine::new(model, &mut arena).expect("arena fits");
    engine.set_kernels(k);
    engine.set_input_observed(input, &mut rec).unwrap();
    engine.infer_observed(&mut rec).unwrap();
    let grasps = engine.detect::<5>(&PostParams::REFERENCE).unwrap().to_vec();
    (rec.tensors, grasps)
}

/// (row, col, angle, length, quality) of the fixture's grasps.
fn fixture_grasps(fx: &HashMap<String, Fixture>) -> Vec<[f32; 5]> {
    fx["grasps"]
        .data
        .chunks_exact(5)
        .map(|g| [g[0], g[1], g[2], g[3], g[4]])
        .collect()
}

fn f32_blob(ck: &Checkpoint) -> AlignedBlob {
    build_blob(ck, &shuffle_config(), Precision::F32, None).expect("f32 blob")
}

#[test]
fn f32_shuffle_heads_and_grasps_match_python() {
    let fx = fixture();
    let expected = fixture_grasps(&fx);
    assert_eq!(expected.len(), 5, "the fixture's scene has 5 grasps");
    let blob = f32_blob(&shuffle_checkpoint());
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    assert_eq!(model.config().expand_layout, ExpandLayout::PixelShuffle);
    let input = input();
    for k in Kernels::supported() {
        let (heads, grasps) = run(&model, k, &input);
        for head in HEADS {
            let err = max_abs(&strided(&heads[head]), &fx[head].data);
            println!("f32 {} {head}: max abs err {err:.3e}", k.name);
            assert!(err <= F32_TOL, "f32 {} {head}: {err:.3e}", k.name);
        }
        let pos = &heads["pos"];
        let argmax = (0..pos.len()).fold(0, |b, i| if pos[i] > pos[b] { i } else { b });
        assert_eq!(
            [(argmax / SIDE) as f32, (argmax % SIDE) as f32],
            fx["argmax"].data[..],
            "raw quality maximum"
        );
        assert_eq!(grasps.len(), expected.len());
        for (i, (g, e)) in grasps.iter().zip(&expected).enumerate() {
            assert_eq!((g.row, g.col), (e[0], e[1]), "{} grasp {i} pixel", k.name);
            assert!(
                (g.angle - e[2]).abs() <= 1e-3,
                "grasp {i} angle {} vs {}",
                g.angle,
                e[2]
            );
            assert!(
                (g.length - e[3]).abs() <= 0.1,
                "grasp {i} length {} vs {}",
                g.length,
                e[3]
            );
            assert!((g.quality - e[4]).abs() <= 1e-3, "grasp {i} quality");
            println!(
                "f32 {} grasp {i}: angle err {:.2e} rad, length err {:.2e} px, quality err {:.2e}",
                k.name,
                (g.angle - e[2]).abs(),
                (g.length - e[3]).abs(),
                (g.quality - e[4]).abs()
            );
        }
    }
}

#[test]
fn fp16_shuffle_heads_stay_within_tolerance() {
    let fx = fixture();
    let ck = shuffle_checkpoint();
    let blob = build_blob(&ck, &shuffle_config(), Precision::F16, None).unwrap();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    assert_eq!(model.config().expand_layout, ExpandLayout::PixelShuffle);
    let input = input();
    let top1 = fixture_grasps(&fx)[0];
    for k in Kernels::supported() {
        let (heads, grasps) = run(&model, k, &input);
        for head in HEADS {
            let err = max_abs(&strided(&heads[head]), &fx[head].data);
            println!("fp16 {} {head}: max abs err {err:.3e}", k.name);
            assert!(err <= F16_TOL, "fp16 {} {head}: {err:.3e}", k.name);
        }
        let g = grasps.first().expect("fp16 grasp");
        assert_eq!(
            (g.row, g.col),
            (top1[0], top1[1]),
            "fp16 {}: top-1 pixel",
            k.name
        );
    }
}

#[test]
fn int8_shuffle_heads_track_python() {
    let fx = fixture();
    let ck = shuffle_checkpoint();
    let cfg = shuffle_config();
    let reference = f32_blob(&ck);
    let mut cal = Calibrator::default();
    let f32_model = Model::from_bytes(reference.as_bytes()).unwrap();
    let inputs = cornell_calibration_inputs(8, &["pcd0100".to_string()]);
    cal.observe_inputs(&f32_model, inputs.iter().map(Vec::as_slice))
        .unwrap();
    let blob = build_blob(
        &ck,
        &cfg,
        Precision::Int8,
        Some(&cal.scales(Method::MinMax)),
    )
    .unwrap();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    assert_eq!(model.config().expand_layout, ExpandLayout::PixelShuffle);
    assert_eq!(
        model.plan().working_bytes(),
        Model::from_bytes(
            build_blob(
                &random_checkpoint(&ModelConfig::DEPTH_C24, SEED),
                &ModelConfig::DEPTH_C24,
                Precision::Int8,
                Some(&cal.scales(Method::MinMax)),
            )
            .unwrap()
            .as_bytes()
        )
        .unwrap()
        .plan()
        .working_bytes(),
        "the layout does not change the working memory"
    );
    let input = input();
    let top1 = fixture_grasps(&fx)[0];
    let mut maps: Vec<Vec<u32>> = Vec::new();
    for k in Kernels::supported() {
        let (heads, grasps) = run(&model, k, &input);
        for head in HEADS {
            let c = cosine(&strided(&heads[head]), &fx[head].data);
            println!("int8 {} {head}: cosine {c:.5}", k.name);
            assert!(
                c >= INT8_MIN_COSINE,
                "int8 {} {head}: cosine {c:.5}",
                k.name
            );
        }
        let g = grasps.first().expect("int8 grasp");
        let px = (g.row - top1[0]).abs().max((g.col - top1[1]).abs());
        let da = angle_diff(g.angle, top1[2]);
        println!(
            "int8 {}: top-1 ({}, {}), Python ({}, {}): {px} px, {da:.4} rad",
            k.name, g.row, g.col, top1[0], top1[1]
        );
        assert!(
            px <= INT8_MAX_PIXELS && da <= INT8_MAX_ANGLE,
            "int8 {}: top-1 {px} px, {da} rad from Python's",
            k.name
        );
        maps.push(
            HEADS
                .iter()
                .flat_map(|h| heads[*h].iter().map(|v| v.to_bits()))
                .collect(),
        );
    }
    // Every kernel set gives the portable set's bits.
    assert!(
        maps.windows(2).all(|w| w[0] == w[1]),
        "kernel sets disagree"
    );
}

#[test]
fn reference_and_shuffle_layouts_of_the_same_weights_differ() {
    let fx = fixture();
    let shuffle = shuffle_checkpoint();
    let mut plain = shuffle.clone();
    assert!(plain.tensors.remove(checkpoint::SHUFFLE_KEY).is_some());
    assert_eq!(plain, random_checkpoint(&ModelConfig::DEPTH_C24, SEED));
    let cfg = checkpoint::infer_config(&plain).unwrap();
    assert_eq!(cfg.expand_layout, ExpandLayout::Reference);
    let a = build_blob(&plain, &cfg, Precision::F32, None).unwrap();
    let b = f32_blob(&shuffle);
    let (ma, mb) = (
        Model::from_bytes(a.as_bytes()).unwrap(),
        Model::from_bytes(b.as_bytes()).unwrap(),
    );
    let input = input();
    let (ha, _) = run(&ma, Kernels::detect(), &input);
    let (hb, _) = run(&mb, Kernels::detect(), &input);
    for head in HEADS {
        let between = max_abs(&ha[head], &hb[head]);
        let vs_python = max_abs(&strided(&ha[head]), &fx[head].data);
        println!(
            "{head}: reference vs shuffle layout {between:.3}, reference vs Python {vs_python:.3}"
        );
        assert!(
            between > 0.5 && vs_python > 0.5,
            "{head}: the layout flag is not honoured"
        );
    }
}

/// The shipped blobs are of format version 1, written before the layout was recorded;
/// they still load, as the reference layout, and detect grasps.
#[test]
fn shipped_version_1_blobs_load_as_the_reference_layout() {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../weights"));
    let input = input();
    for name in [
        "trained_c24_d_cornell01.int8.tfg",
        "trained_c24_d_cornell01.f16.tfg",
    ] {
        let blob = AlignedBlob::read(&dir.join(name)).expect("shipped model");
        let bytes = blob.as_bytes();
        assert_eq!(u16::from_le_bytes([bytes[4], bytes[5]]), 1, "{name}");
        let model = Model::from_bytes(bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(model.config().expand_layout, ExpandLayout::Reference);
        let (_, grasps) = run(&model, Kernels::detect(), &input);
        assert!(!grasps.is_empty(), "{name}: no grasps");
    }
}
