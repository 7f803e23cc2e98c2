//! Pins the dataset loaders and the metric to the reference's own evaluation: the
//! reference's top-1/top-2 grasps, scored against our ground truth with our metric, must
//! give the reference's verdicts and IoUs; our Cornell input tensors must equal the
//! reference's.
//!
//! Needs the shared fixtures: `TFGRASP_SHARED` or `<repo>/../shared`. Fails (does not
//! skip) when they are missing.

use std::collections::HashMap;
use std::path::Path;

use serde::Deserialize;
use tfgrasp_core::{DepthNorm, Grasp};
use tfgrasp_quantize::dataset::resize::{resize, resize_f32, source_coordinate, Storage};
use tfgrasp_quantize::dataset::{list_samples, load_ground_truth, load_sample, DatasetSpec};
use tfgrasp_quantize::metric::{score, score_top_n, IouMethod, Rect};
use tfgrasp_testdata::shared;

#[derive(Deserialize)]
struct RefGrasp {
    row: f64,
    col: f64,
    angle: f64,
    length: f64,
    quality: f64,
}

#[derive(Deserialize)]
struct RefImage {
    id: String,
    top1_correct: bool,
    top2_correct: bool,
    top1_iou: f64,
    grasps: Vec<RefGrasp>,
}

#[derive(Deserialize)]
struct RefEval {
    images: usize,
    per_image: Vec<RefImage>,
}

fn read_eval(path: &Path) -> RefEval {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

fn grasp(g: &RefGrasp) -> Grasp {
    // The reference's values are float32 network outputs printed as doubles (serde_json
    // may read them 1 ulp of f64 off; rounding to f32 recovers the float32).
    assert!(((g.angle as f32) as f64 - g.angle).abs() <= 1e-6 * g.angle.abs().max(1.0));
    let length = g.length as f32;
    Grasp {
        row: g.row as f32,
        col: g.col as f32,
        angle: g.angle as f32,
        length,
        jaw: length / 2.0,
        quality: g.quality as f32,
    }
}

fn ground_truths(spec: &DatasetSpec) -> HashMap<String, Vec<Rect>> {
    list_samples(spec)
        .unwrap()
        .iter()
        .map(|s| (s.id.clone(), load_ground_truth(s).unwrap().0))
        .collect()
}

/// Scores the reference's own detections; returns (top-1 verdicts, IoUs, top-2 verdicts)
/// that agree, and the images.
fn check_eval(eval_path: &Path, gts: &HashMap<String, Vec<Rect>>) -> (usize, usize, usize, usize) {
    let eval = read_eval(eval_path);
    assert_eq!(eval.per_image.len(), eval.images);
    assert_eq!(
        eval.images,
        gts.len(),
        "{}: image count",
        eval_path.display()
    );
    let (mut v1, mut iou, mut v2) = (0, 0, 0);
    for img in &eval.per_image {
        let gt = gts
            .get(&img.id)
            .unwrap_or_else(|| panic!("{}: no sample {}", eval_path.display(), img.id));
        let gs: Vec<Grasp> = img.grasps.iter().map(grasp).collect();
        let s1 = score(&gs[0], gt, IouMethod::Rasterised);
        let s2 = score_top_n(&gs, gt, 2, IouMethod::Rasterised);
        let ok1 = s1.correct == img.top1_correct;
        let ok_iou = (s1.best_iou as f64 - img.top1_iou).abs() < 1e-6;
        let ok2 = s2.correct == img.top2_correct;
        if !(ok1 && ok_iou && ok2) {
            eprintln!(
                "{} {}: top1 {} (ref {}), iou {:.9} (ref {:.9}), top2 {} (ref {})",
                eval_path.display(),
                img.id,
                s1.correct,
                img.top1_correct,
                s1.best_iou,
                img.top1_iou,
                s2.correct,
                img.top2_correct
            );
        }
        v1 += ok1 as usize;
        iou += ok_iou as usize;
        v2 += ok2 as usize;
    }
    println!(
        "{}: top-1 verdicts {v1}/{n}, top-1 IoUs {iou}/{n}, top-2 verdicts {v2}/{n}",
        eval_path.display(),
        n = eval.images
    );
    (v1, iou, v2, eval.images)
}

#[test]
fn reference_verdicts_and_ious_reproduce() {
    let shared = shared();
    let cornell = ground_truths(&DatasetSpec::Cornell(shared.join("data/cornell")));
    let jacquard = ground_truths(&DatasetSpec::Jacquard(shared.join("data/jacquard")));
    assert_eq!(cornell.len(), 80);
    assert_eq!(jacquard.len(), 23);
    let mut all_ok = true;
    for model in ["trained_c48_d_cornell01", "trained_c24_d_cornell01"] {
        for (file, gts) in [
            ("cornell01_reference_eval.json", &cornell),
            ("jacquard_reference_eval.json", &jacquard),
        ] {
            let (v1, iou, v2, n) =
                check_eval(&shared.join("reference").join(model).join(file), gts);
            all_ok &= v1 == n && iou == n && v2 == n;
        }
    }
    assert!(
        all_ok,
        "some reference verdicts or IoUs differ (listed above)"
    );
}

fn reference_input(path: &Path) -> (Vec<usize>, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()));
    let t = st
        .tensor("input")
        .unwrap_or_else(|e| panic!("{}: no `input` tensor: {e}", path.display()));
    assert_eq!(t.dtype(), safetensors::Dtype::F32);
    let data = t
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    (t.shape().to_vec(), data)
}

fn assert_input_matches(folder: &str, id: &str, in_chans: usize) {
    let shared = shared();
    let samples = list_samples(&DatasetSpec::Cornell(shared.join("data/cornell"))).unwrap();
    let s = samples.iter().find(|s| s.id == id).expect(id);
    let sample = load_sample(s, in_chans, DepthNorm::Mean).unwrap();
    let path = shared
        .join("reference")
        .join(folder)
        .join(format!("{id}_activations.safetensors"));
    let (shape, want) = reference_input(&path);
    assert_eq!(shape, [1, in_chans, 224, 224], "{}", path.display());
    assert_eq!(sample.input.len(), want.len());
    let worst = sample
        .input
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    println!("{folder}/{id}: {in_chans}-channel input max |diff| {worst:e}");
    assert!(worst <= 1e-5, "{folder}/{id}: input differs by {worst}");
}

#[test]
fn cornell_depth_input_matches_reference() {
    for id in ["pcd0100", "pcd0121", "pcd0150"] {
        assert_input_matches("trained_c48_d_cornell01", id, 1);
    }
}

#[test]
fn cornell_rgbd_input_matches_reference() {
    for id in ["pcd0100", "pcd0137"] {
        assert_input_matches("random_c24_rgbd", id, 4);
    }
}

#[test]
fn cornell_crop_matches_reference_meta() {
    let shared = shared();
    let meta_path = shared.join("reference/trained_c48_d_cornell01/meta.json");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    let samples = list_samples(&DatasetSpec::Cornell(shared.join("data/cornell"))).unwrap();
    for (id, m) in meta["samples"].as_object().unwrap() {
        let s = samples.iter().find(|s| &s.id == id).unwrap();
        let (_, crop) = load_ground_truth(s).unwrap();
        let want = (
            m["crop"]["top"].as_u64().unwrap() as usize,
            m["crop"]["left"].as_u64().unwrap() as usize,
        );
        assert_eq!(crop, Some(want), "{id}");
    }
}

#[test]
fn missing_rgb_is_an_error_naming_the_file() {
    let shared = shared();
    let samples = list_samples(&DatasetSpec::Cornell(shared.join("data/cornell"))).unwrap();
    let s = samples.iter().find(|s| s.id == "pcd0101").unwrap();
    let e = format!("{:#}", load_sample(s, 4, DepthNorm::Mean).unwrap_err());
    assert!(e.contains("pcd0101r.png"), "{e}");
    let samples = list_samples(&DatasetSpec::Jacquard(shared.join("data/jacquard"))).unwrap();
    let e = format!(
        "{:#}",
        load_sample(&samples[0], 3, DepthNorm::Mean).unwrap_err()
    );
    assert!(e.contains("_RGB.png"), "{e}");
    assert!(format!(
        "{:#}",
        list_samples(&DatasetSpec::Cornell(shared.join("nowhere"))).unwrap_err()
    )
    .contains("nowhere"));
}

#[test]
fn jacquard_depth_input_is_resized_normalised_depth() {
    let shared = shared();
    let samples = list_samples(&DatasetSpec::Jacquard(shared.join("data/jacquard"))).unwrap();
    assert_eq!(samples.len(), 23);
    let sample = load_sample(&samples[0], 1, DepthNorm::Mean).unwrap();
    assert_eq!(sample.input.len(), 224 * 224);
    assert!(sample.crop.is_none());
    assert!(sample.input.iter().all(|v| v.is_finite() && v.abs() <= 1.0));
    assert!(!sample.ground_truth.is_empty());
    // Ground truth lies within the 224 frame (Jacquard grasps are on the object).
    for r in &sample.ground_truth {
        for p in r {
            assert!(
                p[0] > -50.0 && p[0] < 274.0 && p[1] > -50.0 && p[1] < 274.0,
                "{p:?}"
            );
        }
    }
}

// --- resize behaviour on synthetic images --------------------------------------------

#[test]
fn resize_keeps_a_constant_image_constant() {
    let img = vec![0.3125f32; 1024 * 1024];
    let out = resize_f32(&img, 1024, 1024, 224, 224);
    assert_eq!(out.len(), 224 * 224);
    assert!(out.iter().all(|&v| (v - 0.3125).abs() < 1e-6));
}

#[test]
fn resize_maps_a_ramp_to_the_ramp_at_mapped_coordinates() {
    // A linear ramp is unchanged by a (normalised, symmetric) Gaussian away from the
    // edges and exact under bilinear interpolation, so output pixel (r, c) must equal
    // the ramp at the source coordinates (o + 0.5) * 1024 / 224 - 0.5.
    let (n, m) = (1024usize, 224usize);
    let ramp = |r: f64, c: f64| 0.001 * r - 0.0005 * c + 0.25;
    let img: Vec<f32> = (0..n * n)
        .map(|i| ramp((i / n) as f64, (i % n) as f64) as f32)
        .collect();
    let out = resize_f32(&img, n, n, m, m);
    let mut worst = 0.0f64;
    for r in 3..m - 3 {
        for c in 3..m - 3 {
            let want = ramp(source_coordinate(r, n, m), source_coordinate(c, n, m));
            worst = worst.max((out[r * m + c] as f64 - want).abs());
        }
    }
    assert!(worst < 2e-6, "ramp off by {worst}");
    // At the edges the mirror extension bends the ramp towards the edge value.
    let edge = out[0] as f64;
    assert!(edge > ramp(source_coordinate(0, n, m), source_coordinate(0, n, m)));
}

#[test]
fn resize_of_a_point_spreads_like_a_gaussian() {
    // A single bright pixel at a sample position: the output is the sampled Gaussian.
    let (n, m) = (64usize, 14usize);
    let mut img = vec![0.0f64; n * n];
    img[32 * n + 32] = 1.0;
    let out = resize(&img, n, n, 1, m, m, Storage::F64);
    let total: f64 = out.iter().sum();
    assert!(total > 0.0);
    // Symmetric about the point: the row through it equals the column through it.
    let peak = out
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.partial_cmp(b.1).unwrap())
        .unwrap()
        .0;
    let (pr, pc) = (peak / m, peak % m);
    for k in 0..m {
        assert!((out[pr * m + k] - out[k * m + pc]).abs() < 1e-15);
    }
}

#[test]
fn resize_matches_scikit_image_on_a_synthetic_image() {
    // Expected values computed once with scikit-image 0.26 / scipy 1.17:
    //   r, c = np.mgrid[0:48, 0:64]
    //   img = (np.sin(r*0.37)*np.cos(c*0.23) + 0.01*((r*7 + c*13) % 11)).astype(np.float32)
    //   resize(img, (11, 14), preserve_range=True).astype(np.float32)
    // (non-integer factors 48/11 and 64/14, different per axis, mirror edges in play).
    let (h, w) = (48usize, 64usize);
    let img: Vec<f32> = (0..h * w)
        .map(|i| {
            let (r, c) = ((i / w) as f64, (i % w) as f64);
            let m = ((i / w) * 7 + (i % w) * 13) % 11;
            ((r * 0.37).sin() * (c * 0.23).cos() + 0.01 * m as f64) as f32
        })
        .collect();
    let out = resize_f32(&img, h, w, 11, 14);
    let want = [
        ((0, 0), 0.528168261051178),
        ((0, 13), 0.11690833419561386),
        ((5, 7), 0.09066174179315567),
        ((10, 0), -0.5545978546142578),
        ((10, 13), -0.03284583240747452),
        ((3, 2), 0.4909149408340454),
    ];
    for ((r, c), v) in want {
        let got = out[r * 14 + c] as f64;
        assert!(
            (got - v).abs() < 2e-7,
            "({r}, {c}): {got} vs scikit-image {v}"
        );
    }
    let sum: f64 = out.iter().map(|&v| v as f64).sum();
    assert!((sum - 8.171685020730365).abs() < 1e-5, "sum {sum}");
}
