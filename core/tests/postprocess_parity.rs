//! `detect_grasps` on the reference's head outputs against the reference's grasps.
//!
//! Needs the shared fixtures: `$TFGRASP_SHARED` or `<workspace>/../shared`. Fails (does
//! not skip) when they are missing.

use std::path::Path;

use tfgrasp_core::config::MAP_PIXELS;
use tfgrasp_core::maps::{GraspMaps, MapScales};
use tfgrasp_core::postprocess::{detect_grasps, pixel_angle, PostParams};
use tfgrasp_core::Grasp;
use tfgrasp_testdata::shared;

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&read(path)).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn head(st: &safetensors::SafeTensors<'_>, name: &str) -> Vec<f32> {
    let t = st
        .tensor(name)
        .unwrap_or_else(|e| panic!("tensor {name}: {e}"));
    assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name} dtype");
    assert_eq!(t.shape(), &[1, 1, 224, 224], "{name} shape");
    t.data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

fn detect<const N: usize>(dir: &Path, sample: &str) -> heapless::Vec<Grasp, N> {
    let bytes = read(&dir.join(format!("{sample}_activations.safetensors")));
    let st = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors");
    let mut q = head(&st, "pos");
    let (cos, sin) = (head(&st, "cos"), head(&st, "sin"));
    let angle: Vec<f32> = cos
        .iter()
        .zip(&sin)
        .map(|(&c, &s)| pixel_angle(c, s))
        .collect();
    let width = head(&st, "width");
    assert_eq!(q.len(), MAP_PIXELS);
    let mut maps = GraspMaps {
        quality: &mut q,
        angle: &angle,
        width: &width,
        scales: MapScales::UNIT,
    };
    let mut out = heapless::Vec::new();
    detect_grasps(&mut maps, &PostParams::REFERENCE, &mut out).expect("detect_grasps");
    out
}

#[derive(Default, Debug)]
struct Worst {
    angle: f32,
    length: f32,
    quality: f32,
    jaw: f32,
}

fn compare(what: &str, got: &[Grasp], want: &[serde_json::Value], worst: &mut Worst) {
    assert_eq!(got.len(), want.len(), "{what}: number of grasps");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let f = |k: &str| w[k].as_f64().unwrap_or_else(|| panic!("{what}: {k}")) as f32;
        assert_eq!(
            (g.row, g.col),
            (f("row"), f("col")),
            "{what}: grasp {i} centre"
        );
        let (ea, el, eq) = (
            (g.angle - f("angle")).abs(),
            (g.length - f("length")).abs(),
            (g.quality - f("quality")).abs(),
        );
        assert!(ea <= 1e-3, "{what}: grasp {i} angle error {ea}");
        assert!(el <= 0.1, "{what}: grasp {i} length error {el}");
        assert!(eq <= 1e-4, "{what}: grasp {i} quality error {eq}");
        if w.get("width").is_some() {
            let ej = (g.jaw - f("width")).abs();
            assert!(ej <= 0.05, "{what}: grasp {i} jaw error {ej}");
            worst.jaw = worst.jaw.max(ej);
        }
        worst.angle = worst.angle.max(ea);
        worst.length = worst.length.max(el);
        worst.quality = worst.quality.max(eq);
    }
}

#[test]
fn grasps_match_the_reference_top5() {
    let shared = shared();
    let mut worst = Worst::default();
    let mut samples_checked = 0;
    let mut grasps_checked = 0;
    for folder in [
        "random_c24_rgbd",
        "trained_c24_d_cornell01",
        "trained_c48_d_cornell01",
    ] {
        let dir = shared.join("reference").join(folder);
        let meta = json(&dir.join("meta.json"));
        for (sample, info) in meta["samples"].as_object().expect("samples") {
            let want = info["grasps_top5"].as_array().expect("grasps_top5");
            let got = detect::<5>(&dir, sample);
            compare(&format!("{folder}/{sample}"), &got, want, &mut worst);
            samples_checked += 1;
            grasps_checked += got.len();
        }
    }
    println!("{samples_checked} samples, {grasps_checked} grasps; worst errors: {worst:?}");
    assert_eq!(samples_checked, 8);
}

#[test]
fn grasps_match_the_reference_evaluation_top2() {
    let shared = shared();
    let mut worst = Worst::default();
    let mut checked = 0;
    for folder in ["trained_c24_d_cornell01", "trained_c48_d_cornell01"] {
        let dir = shared.join("reference").join(folder);
        let eval = json(&dir.join("cornell01_reference_eval.json"));
        for sample in ["pcd0100", "pcd0121", "pcd0150"] {
            let entry = eval["per_image"]
                .as_array()
                .expect("per_image")
                .iter()
                .find(|e| e["id"] == sample)
                .unwrap_or_else(|| panic!("{folder}: no {sample} in the evaluation"));
            let want = entry["grasps"].as_array().expect("grasps");
            let got = detect::<2>(&dir, sample);
            compare(&format!("{folder}/{sample} eval"), &got, want, &mut worst);
            checked += 1;
        }
    }
    println!("{checked} samples; worst errors: {worst:?}");
}
