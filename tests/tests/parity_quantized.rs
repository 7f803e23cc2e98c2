//! fp16 and int8 engines against the reference fixtures and the f32 engine.

mod common;

use common::*;
use tfgrasp_core::config::IMAGE_SIZE;
use tfgrasp_core::postprocess::PostParams;
use tfgrasp_core::{Engine, Grasp, Model, Plane, Precision};
use tfgrasp_host::blob::AlignedBlob;
use tfgrasp_quantize::calibrate::{Calibrator, Method};

const HEADS: [&str; 4] = ["pos", "cos", "sin", "width"];
/// fp16: max-abs tolerance on the four heads.
const F16_HEAD_TOL: f32 = 2e-2;
/// int8: least cosine similarity of each head map with f32.
const INT8_MIN_COSINE: f64 = 0.99;
/// int8: top-1 grasp within this many pixels (Chebyshev) of f32 ...
const INT8_MAX_PIXELS: f32 = 3.0;
/// ... and this angle (radians, modulo pi).
const INT8_MAX_ANGLE: f32 = 0.1;
/// Or int8's top-1 is a peak that f32 rates within this fraction of its own
/// best: with two near-equal peaks either is f32's grasp too.
const INT8_TIED_PEAK: f32 = 0.01;

fn samples(folder: &str) -> Vec<String> {
    meta(folder)["samples"]
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect()
}

fn fixtures(folder: &str, sample: &str) -> std::collections::HashMap<String, Fixture> {
    read_tensors(&reference(folder).join(format!("{sample}_activations.safetensors")))
}

/// Runs `model` on `input`, detects grasps, and hands the engine and the
/// top-1 grasp to `then`.
fn detected<R>(
    model: &Model<'_>,
    input: &[f32],
    then: impl FnOnce(&Engine<'_, '_>, Option<Grasp>) -> R,
) -> R {
    let mut arena = vec![0u8; model.plan().arena_bytes()];
    let mut engine = Engine::new(model, &mut arena).unwrap();
    engine.set_input(input).unwrap();
    engine.infer().unwrap();
    let grasps = engine.detect::<1>(&PostParams::REFERENCE).unwrap();
    then(&engine, grasps.first().copied())
}

fn top1(model: &Model<'_>, input: &[f32]) -> Option<Grasp> {
    detected(model, input, |_, best| best)
}

/// `model`'s top-1 grasp on `input` and its blurred quality at the centre of `other`.
fn top1_and_quality_at(model: &Model<'_>, input: &[f32], other: &Grasp) -> (Option<Grasp>, f32) {
    let pixel = other.row as usize * IMAGE_SIZE + other.col as usize;
    detected(model, input, |engine, best| {
        (best, engine.map_value(Plane::Quality, pixel).unwrap())
    })
}

#[test]
fn fp16_heads_stay_within_tolerance() {
    for folder in [
        "random_c24_rgbd",
        "trained_c48_d_cornell01",
        "trained_c24_d_cornell01",
    ] {
        let f32_blob = blob(folder, Precision::F32, None);
        let f16_blob = blob(folder, Precision::F16, None);
        let f32_model = Model::from_bytes(f32_blob.as_bytes()).unwrap();
        let f16_model = Model::from_bytes(f16_blob.as_bytes()).unwrap();
        assert!(f16_blob.as_bytes().len() < f32_blob.as_bytes().len() * 6 / 10);
        for sample in samples(folder) {
            let fx = fixtures(folder, &sample);
            let (rec, _) = run_recorded(&f16_model, &fx);
            for head in HEADS {
                let err = max_abs(&rec.tensors[head], &fx[head].data);
                println!("fp16 {folder}/{sample} {head}: max abs err {err:.3e}");
                assert!(
                    err <= F16_HEAD_TOL,
                    "fp16 {folder}/{sample} {head}: {err:.3e}"
                );
            }
            let (a, b) = (
                top1(&f32_model, &fx["input"].data),
                top1(&f16_model, &fx["input"].data),
            );
            let (a, b) = (a.expect("f32 grasp"), b.expect("fp16 grasp"));
            assert_eq!(
                (a.row, a.col),
                (b.row, b.col),
                "fp16 {folder}/{sample}: top-1 pixel"
            );
        }
    }
}

/// Min-max scales from the f32 model run on `inputs`.
fn minmax_int8(folder: &str, inputs: &[Vec<f32>]) -> AlignedBlob {
    let f32_blob = blob(folder, Precision::F32, None);
    let model = Model::from_bytes(f32_blob.as_bytes()).unwrap();
    let mut cal = Calibrator::default();
    cal.observe_inputs(&model, inputs.iter().map(Vec::as_slice))
        .unwrap();
    blob(folder, Precision::Int8, Some(&cal.scales(Method::MinMax)))
}

fn check_int8(folder: &str, calibration: &[Vec<f32>], check_grasps: bool) {
    let int8_blob = minmax_int8(folder, calibration);
    let int8 = Model::from_bytes(int8_blob.as_bytes()).unwrap();
    let f32_blob = blob(folder, Precision::F32, None);
    let f32_model = Model::from_bytes(f32_blob.as_bytes()).unwrap();
    println!(
        "int8 {folder}: blob {} bytes, working memory {} bytes",
        int8_blob.as_bytes().len(),
        int8.plan().working_bytes()
    );
    for sample in samples(folder) {
        let fx = fixtures(folder, &sample);
        let (rec, _) = run_recorded(&int8, &fx);
        for head in HEADS {
            let c = cosine(&rec.tensors[head], &fx[head].data);
            println!("int8 {folder}/{sample} {head}: cosine {c:.5}");
            assert!(
                c >= INT8_MIN_COSINE,
                "int8 {folder}/{sample} {head}: cosine {c:.5}"
            );
        }
        if check_grasps {
            let b = top1(&int8, &fx["input"].data).expect("int8 grasp");
            let (a, q) = top1_and_quality_at(&f32_model, &fx["input"].data, &b);
            let a = a.expect("f32 grasp");
            let px = (a.row - b.row).abs().max((a.col - b.col).abs());
            let da = angle_diff(a.angle, b.angle);
            println!("int8 {folder}/{sample}: top-1 off by {px} px, {da:.4} rad");
            println!(
                "  f32 quality {:.5} at its top-1, {q:.5} at int8's",
                a.quality
            );
            let same_grasp = px <= INT8_MAX_PIXELS && da <= INT8_MAX_ANGLE;
            let tied_peak = q >= a.quality * (1.0 - INT8_TIED_PEAK);
            assert!(
                same_grasp || tied_peak,
                "int8 {folder}/{sample}: {px} px, {da} rad, f32 quality there {q} of {}",
                a.quality
            );
        }
    }
}

#[test]
fn int8_trained_c48_tracks_f32() {
    let inputs = cornell_calibration_inputs(8, &samples("trained_c48_d_cornell01"));
    check_int8("trained_c48_d_cornell01", &inputs, true);
}

#[test]
fn int8_trained_c24_tracks_f32() {
    let inputs = cornell_calibration_inputs(8, &samples("trained_c24_d_cornell01"));
    check_int8("trained_c24_d_cornell01", &inputs, true);
}

#[test]
fn int8_random_rgbd_tracks_f32() {
    // Only the fixture's two samples have RGB images here, so they are also the
    // calibration set.
    let folder = "random_c24_rgbd";
    let inputs: Vec<Vec<f32>> = samples(folder)
        .iter()
        .map(|s| fixtures(folder, s)["input"].data.clone())
        .collect();
    check_int8(folder, &inputs, false);
}

/// int8: least cosine similarity of the patch embedding with f32 at any input range.
const INT8_PATCH_EMBED_MIN_COSINE: f64 = 0.9999;

/// A frame outside the calibration images' range (ten times shallower, three
/// and ten times deeper) tracks f32 in int8 as well as one inside it: the engine
/// stores the input at the frame's own range, so a deep frame does not clip and
/// a shallow one keeps its relief (its patch-embedding error shrinks with it).
#[test]
fn int8_input_follows_the_frames_range() {
    let folder = "trained_c24_d_cornell01";
    let int8_blob = minmax_int8(folder, &cornell_calibration_inputs(8, &samples(folder)));
    let int8 = Model::from_bytes(int8_blob.as_bytes()).unwrap();
    let f32_blob = blob(folder, Precision::F32, None);
    let f32_model = Model::from_bytes(f32_blob.as_bytes()).unwrap();
    let sample = &samples(folder)[0];
    let mut embed_err = Vec::new();
    for factor in [1.0f32, 0.1, 3.0, 10.0] {
        let mut fx = fixtures(folder, sample);
        for v in &mut fx.get_mut("input").unwrap().data {
            *v *= factor;
        }
        let (reference, _) = run_recorded(&f32_model, &fx);
        let (quantized, _) = run_recorded(&int8, &fx);
        let (a, b) = (
            &quantized.tensors["patch_embed"],
            &reference.tensors["patch_embed"],
        );
        let (c, e) = (cosine(a, b), max_abs(a, b));
        println!(
            "int8 {folder}/{sample} input x{factor} patch_embed: cosine {c:.6}, max abs {e:.4}"
        );
        assert!(
            c >= INT8_PATCH_EMBED_MIN_COSINE,
            "input x{factor} patch_embed: cosine {c:.6}"
        );
        embed_err.push(e);
        for head in HEADS {
            let c = cosine(&quantized.tensors[head], &reference.tensors[head]);
            assert!(
                c >= INT8_MIN_COSINE,
                "input x{factor} {head}: cosine {c:.5}"
            );
        }
    }
    assert!(
        embed_err[1] <= 0.5 * embed_err[0],
        "a ten times shallower frame: patch-embedding error {:.4} against {:.4}",
        embed_err[1],
        embed_err[0]
    );
}
