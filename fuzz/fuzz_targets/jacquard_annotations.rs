//! Jacquard `*_grasps.txt` annotations: any bytes parse or fail with an error that
//! names a line of the input, never panic; parsed grasps hold finite values and their
//! rectangles go through the metric without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp_quantize::dataset::jacquard::{parse_annotations, rectangles};
use tfgrasp_quantize::metric::{iou_exact, iou_rasterised, rect_angle};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    match parse_annotations(&text) {
        Ok(grasps) => {
            for g in &grasps {
                assert!([g.x, g.y, g.theta, g.w, g.h].iter().all(|v| v.is_finite()));
            }
            let rects = rectangles(&grasps);
            assert_eq!(rects.len(), grasps.len());
            let small = |r: &[[f32; 2]; 4]| r.iter().flatten().all(|v| v.abs() <= 512.0);
            for r in &rects {
                let _ = rect_angle(r);
            }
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
