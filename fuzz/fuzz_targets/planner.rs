//! The simulator's planner on arbitrary frames and detections: the crop's
//! object choice and the depth-profile fit take any depths (NaN, infinite,
//! negative, tiny), any focal length and any detection, and never panic; a
//! fitted grasp is finite, keeps its angle and quality, opens at least as far
//! as detected and stays in the frame; the plan of one detection of finite
//! quality is its fit or, failing that, itself; a crop centre lies in the
//! frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp::camera::{Intrinsics, PixelGrasp};
use tfgrasp::focus::{object_centre, Hand};
use tfgrasp::frame::DepthImage;
use tfgrasp::profile::{fit_all, fit_to_profile, plan, ProfileParams};
use tfgrasp_fuzz::Bytes;

/// The grasp's fields as bits (NaN compares equal to itself).
fn bits(g: &PixelGrasp) -> [u32; 5] {
    [g.row, g.col, g.angle, g.length, g.quality].map(f32::to_bits)
}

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
    let params = ProfileParams::default();
    let fit = fit_to_profile(&grasp, &depth, &k, &params);
    // One detection: fit_all reports the fit; the plan is the fit, else the
    // detection itself, if its quality is finite (else there is none).
    let planned = fit_all(&[grasp], &depth, &k, &params);
    assert_eq!(planned.len(), 1);
    assert_eq!(planned[0].fitted, fit.is_some());
    let expected = grasp.quality.is_finite().then(|| fit.unwrap_or(grasp));
    assert_eq!(
        plan(&[grasp], &depth, &k, &params).map(|g| bits(&g)),
        expected.map(|g| bits(&g))
    );
    if let Some(fit) = fit {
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
