//! Every kernel set gives the portable kernels' bits end to end: on real
//! models and Cornell frames, the int8 (and fp16) grasps and output maps of
//! each kernel set this CPU runs equal those of the portable set exactly. This
//! is what lets a microcontroller (which runs the portable arithmetic) print
//! the host's grasps. Fails, not skips, when the shared data is missing.

use std::path::PathBuf;

use tfgrasp::frame::load_depth;
use tfgrasp::pipeline::{kernel_sets, DetectOptions, Detector, FrameResult};
use tfgrasp_core::kernels::PanelGroup;
use tfgrasp_core::{ModelConfig, Precision};
use tfgrasp_host::blob::AlignedBlob;
use tfgrasp_quantize::checkpoint::random::random_checkpoint;
use tfgrasp_quantize::convert::build_blob;
use tfgrasp_testdata::shared;

fn weights(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../weights")).join(name)
}

/// Grasps and maps as bits, so that -0.0 and NaN compare exactly too.
fn bits(r: &FrameResult) -> (Vec<[u32; 6]>, Vec<u32>) {
    let grasps = r
        .grasps
        .iter()
        .map(|g| [g.row, g.col, g.angle, g.length, g.jaw, g.quality].map(f32::to_bits))
        .collect();
    let maps = r.maps.as_ref().expect("maps");
    let planes = maps
        .quality
        .iter()
        .chain(&maps.angle)
        .chain(&maps.width)
        .map(|v| v.to_bits())
        .collect();
    (grasps, planes)
}

fn assert_kernel_sets_agree(blob: &[u8], label: &str) {
    let frames = ["pcd0100", "pcd0121", "pcd0150", "pcd0110"];
    let opts = DetectOptions {
        maps: true,
        max_grasps: 64,
        ..DetectOptions::default()
    };
    // The weights packed for the fastest set's product where it takes packed
    // panels; the other sets read them where they take panels (AVX2 and
    // VNNI share the layout), else the blob's rows.
    let mut store = vec![PanelGroup::ZERO; Detector::panel_groups(blob).expect("model")];
    let packs = kernel_sets().last().is_some_and(|k| k.packs_i8.is_some());
    assert_eq!(
        !store.is_empty(),
        packs && label.contains("int8"),
        "{label}: packed weights"
    );
    let mut detector = Detector::with_panels(blob, &mut store).expect("model");
    let sets = kernel_sets();
    println!(
        "{label}: kernel sets {:?}",
        sets.iter().map(|k| k.name).collect::<Vec<_>>()
    );
    for id in frames {
        let path = shared().join(format!("data/cornell/01/{id}d.tiff"));
        let depth = load_depth(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        detector.set_kernels(sets[0]);
        let reference = bits(&detector.detect(&depth, None, &opts).expect("detect"));
        assert!(
            !reference.0.is_empty() || label.contains("random"),
            "{label} {id}: no grasps"
        );
        for &k in &sets[1..] {
            detector.set_kernels(k);
            let got = bits(&detector.detect(&depth, None, &opts).expect("detect"));
            assert!(
                got.0 == reference.0,
                "{label} {id}: {} grasps differ from portable",
                k.name
            );
            assert!(
                got.1 == reference.1,
                "{label} {id}: {} maps differ from portable",
                k.name
            );
        }
    }
}

#[test]
fn shipped_embed24_models_are_bit_identical_across_kernel_sets() {
    for name in [
        "trained_c24_d_cornell01.int8.tfg",
        "trained_c24_d_cornell01.f16.tfg",
    ] {
        let blob = AlignedBlob::read(&weights(name)).expect("shipped model");
        assert_kernel_sets_agree(blob.as_bytes(), name);
    }
}

#[test]
fn random_int8_model_is_bit_identical_across_kernel_sets() {
    let cfg = ModelConfig::DEPTH_C24;
    let ck = random_checkpoint(&cfg, 3);
    // Unit activation scales: coarse but valid; the point is equal bits.
    let scales = vec![1.0f32; tfgrasp_core::points::POINT_COUNT];
    let blob = build_blob(&ck, &cfg, Precision::Int8, Some(&scales)).expect("blob");
    assert_kernel_sets_agree(blob.as_bytes(), "random int8");
}
