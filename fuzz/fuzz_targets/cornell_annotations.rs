//! Cornell `pcdXXXXcpos.txt` annotations: any bytes parse or fail with an error that
//! names a line of the input, never panic; parsed rectangles hold rounded, finite
//! coordinates and go through the metric without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp_fuzz::{assert_metric_handles, assert_names_a_line};
use tfgrasp_quantize::dataset::cornell::{crop_centre, parse_annotations};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    match parse_annotations(&text) {
        Ok(rects) => {
            for r in &rects {
                for p in r {
                    assert!(p.iter().all(|v| v.is_finite() && v.fract() == 0.0));
                }
            }
            let _ = crop_centre(&rects);
            assert_metric_handles(&rects);
        }
        Err(e) => assert_names_a_line(&e, &text),
    }
});
