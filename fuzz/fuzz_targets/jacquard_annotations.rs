//! Jacquard `*_grasps.txt` annotations: any bytes parse or fail with an error that
//! names a line of the input, never panic; parsed grasps hold finite values and their
//! rectangles go through the metric without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp_fuzz::{assert_metric_handles, assert_names_a_line};
use tfgrasp_quantize::dataset::jacquard::{parse_annotations, rectangles};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    match parse_annotations(&text) {
        Ok(grasps) => {
            for g in &grasps {
                assert!([g.x, g.y, g.theta, g.w, g.h].iter().all(|v| v.is_finite()));
            }
            let rects = rectangles(&grasps);
            assert_eq!(rects.len(), grasps.len());
            assert_metric_handles(&rects);
        }
        Err(e) => assert_names_a_line(&e, &text),
    }
});
