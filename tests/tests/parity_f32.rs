//! f32 engine against the authors' implementation: every intermediate tensor
//! and the post-processed grasps of every fixture sample.

mod common;

use common::*;
use tfgrasp_core::postprocess::PostParams;
use tfgrasp_core::{Engine, Model, Precision};

/// Max-abs tolerance on every activation.
const ACTIVATION_TOL: f32 = 1e-3;

fn check_folder(folder: &str) {
    let blob = blob(folder, Precision::F32, None);
    let model = Model::from_bytes(blob.as_bytes()).expect("blob loads");
    let meta = meta(folder);
    let samples = meta["samples"].as_object().expect("samples");
    for (sample, info) in samples {
        let fixtures =
            read_tensors(&reference(folder).join(format!("{sample}_activations.safetensors")));
        let (rec, _) = run_recorded(&model, &fixtures);
        let mut worst = (0.0f32, String::new());
        for name in forward_order() {
            let Some(expected) = fixtures.get(&name) else {
                continue;
            };
            let err = max_abs(&rec.tensors[&name], &expected.data);
            println!("{folder}/{sample} {name:>18}: max abs err {err:.3e}");
            assert!(
                err <= ACTIVATION_TOL,
                "{folder}/{sample}: first divergence at `{name}`: max abs error {err:.3e} > {ACTIVATION_TOL:e}"
            );
            if err > worst.0 {
                worst = (err, name.clone());
            }
        }
        println!(
            "{folder}/{sample}: worst activation error {:.3e} at {}",
            worst.0, worst.1
        );

        let mut arena = vec![0u8; model.plan().arena_bytes()];
        let mut engine = Engine::new(&model, &mut arena).unwrap();
        engine.set_input(&fixtures["input"].data).unwrap();
        engine.infer().unwrap();
        let grasps = engine.detect::<5>(&PostParams::REFERENCE).unwrap();
        let expected = info["grasps_top5"].as_array().expect("grasps_top5");
        assert_eq!(
            grasps.len(),
            expected.len(),
            "{folder}/{sample}: number of grasps"
        );
        for (i, (g, e)) in grasps.iter().zip(expected).enumerate() {
            let f = |k: &str| e[k].as_f64().unwrap() as f32;
            assert_eq!(
                (g.row, g.col),
                (f("row"), f("col")),
                "{folder}/{sample} grasp {i} pixel"
            );
            assert!(
                (g.angle - f("angle")).abs() <= 1e-3,
                "{folder}/{sample} grasp {i} angle {} vs {}",
                g.angle,
                f("angle")
            );
            assert!(
                (g.length - f("length")).abs() <= 0.1,
                "{folder}/{sample} grasp {i} length {} vs {}",
                g.length,
                f("length")
            );
            println!(
                "{folder}/{sample} grasp {i}: angle err {:.2e} rad, length err {:.2e} px",
                (g.angle - f("angle")).abs(),
                (g.length - f("length")).abs()
            );
        }
    }
}

#[test]
fn random_c24_rgbd_matches_reference() {
    check_folder("random_c24_rgbd");
}

#[test]
fn trained_c48_depth_matches_reference() {
    check_folder("trained_c48_d_cornell01");
}

#[test]
fn trained_c24_depth_matches_reference() {
    check_folder("trained_c24_d_cornell01");
}
