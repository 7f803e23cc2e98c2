//! Cornell `pcdXXXXcpos.txt` annotations: any bytes parse or fail with an error that
//! names a line of the input, never panic; parsed rectangles hold rounded, finite
//! coordinates and go through the metric without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp_quantize::dataset::cornell::{crop_centre, parse_annotations};
use tfgrasp_quantize::metric::{iou_exact, iou_rasterised, rect_angle};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    match parse_annotations(&text) {
        Ok(rects) => {
            for r in &rects {
                for p in r {
                    assert!(p.iter().all(|v| v.is_finite() && v.fract() == 0.0));
                }
                let _ = rect_angle(r);
            }
            let _ = crop_centre(&rects);
            // Rasterise only rectangles of network-frame size: the cost is their area.
            let small = |r: &[[f32; 2]; 4]| r.iter().flatten().all(|v| v.abs() <= 512.0);
            for pair in rects.windows(2).take(8) {
                let _ = iou_exact(&pair[0], &pair[1]);
                if small(&pair[0]) && small(&pair[1]) {
                    let iou = iou_rasterised(&pair[0], &pair[1]);
                    assert!((0.0..=1.0).contains(&iou));
                }
            }
        }
        Err(e) => {
            assert!(e.line >= 1 && e.line <= text.lines().count().max(1));
            assert!(e.to_string().starts_with(&format!("line {}:", e.line)));
        }
    }
});
