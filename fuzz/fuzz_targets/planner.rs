//! The simulator's planner on arbitrary frames and detections: the crop's
//! object choice and the depth-profile fit take any depths (NaN, infinite,
//! negative, tiny), any focal length and any detection, and never panic; a
//! fitted grasp is finite, keeps its angle and quality, opens at least as far
//! as detected and stays in the frame; a crop centre lies in the frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp::camera::Intrinsics;
use tfgrasp::focus::{object_centre, Hand};
use tfgrasp::frame::DepthImage;
use tfgrasp::sim::profile::{fit_to_profile, ProfileParams};
use tfgrasp::sim::PixelGrasp;
use tfgrasp_fuzz::Bytes;

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let (width, height) = (usize::from(b.u8() % 64) + 1, usize::from(b.u8() % 64) + 1);
    let fx = f64::from(b.f32(4.0));
    let grasp = PixelGrasp {
        row: b.f32(0.5),
        col: b.f32(0.5),
        angle: b.f32(0.05),
        length: b.f32(0.5),
        quality: b.f32(0.01),
    };
    // Depths: a byte pool repeated over the frame, mostly 0.3-0.55 m.
    let pool: Vec<f32> = (0..32).map(|_| b.f32(0.001) + 0.3).collect();
    let metres = (0..width * height)
        .map(|i| pool[(i / 3) % pool.len()])
        .collect();
    let depth = DepthImage {
        width,
        height,
        metres,
    };
    let k = Intrinsics {
        fx,
        fy: fx,
        cx: width as f64 / 2.0,
        cy: height as f64 / 2.0,
        width,
        height,
    };
    if let Some(fit) = fit_to_profile(&grasp, &depth, &k, &ProfileParams::default()) {
        assert!(
            fit.row.is_finite() && fit.col.is_finite() && fit.length.is_finite(),
            "{fit:?}"
        );
        assert!(fit.length >= grasp.length, "{fit:?} {grasp:?}");
        assert_eq!(fit.angle.to_bits(), grasp.angle.to_bits());
        assert_eq!(fit.quality.to_bits(), grasp.quality.to_bits());
        assert!(
            fit.row > -1.0 && fit.row < height as f32 && fit.col > -1.0 && fit.col < width as f32,
            "{fit:?}"
        );
    }
    let hand = Hand {
        fx,
        max_width_m: ProfileParams::default().widest_object_m(),
    };
    for h in [None, Some(&hand)] {
        if let Some((r, c)) = object_centre(&depth, h) {
            assert!(
                (0..height as i64).contains(&r) && (0..width as i64).contains(&c),
                "{r},{c}"
            );
        }
    }
});
