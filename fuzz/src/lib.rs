//! What fuzz targets share: reading an input as parameters ([`Bytes`]), the
//! contract of a decoded depth frame, and what the grasp metric and annotation
//! errors promise for any parsed input.

mod bytes;

pub use bytes::Bytes;

use tfgrasp::frame::{DepthImage, MAX_PIXELS, MAX_SIDE, MIN_SIDE};
use tfgrasp_quantize::dataset::AnnotationError;

/// Panics unless `img` keeps the `DepthImage` contract (bounded size, one value per
/// pixel, each NaN or a positive finite depth, at least one valid pixel) and, when
/// small enough to be quick, can be drawn.
pub fn assert_depth_contract(img: &DepthImage) {
    assert!((MIN_SIDE..=MAX_SIDE).contains(&img.width));
    assert!((MIN_SIDE..=MAX_SIDE).contains(&img.height));
    assert!(img.width * img.height <= MAX_PIXELS);
    assert_eq!(img.metres.len(), img.width * img.height);
    assert!(img
        .metres
        .iter()
        .all(|d| d.is_nan() || (d.is_finite() && *d > 0.0)));
    assert!(img.valid_pixels() > 0);
    if img.metres.len() <= 1 << 17 {
        let rgb = tfgrasp::draw::colourise_depth(img, None);
        assert_eq!(rgb.data.len(), img.metres.len() * 3);
    }
}

/// Panics unless the metric handles parsed rectangles: an angle for each, and for up
/// to 8 neighbouring pairs an exact IoU and, for rectangles of network-frame size (the
/// cost is their area), a rasterised IoU in [0, 1].
pub fn assert_metric_handles(rects: &[[[f32; 2]; 4]]) {
    use tfgrasp_quantize::metric::{iou_exact, iou_rasterised, rect_angle};
    for r in rects {
        let _ = rect_angle(r);
    }
    let small = |r: &[[f32; 2]; 4]| r.iter().flatten().all(|v| v.abs() <= 512.0);
    for pair in rects.windows(2).take(8) {
        let _ = iou_exact(&pair[0], &pair[1]);
        if small(&pair[0]) && small(&pair[1]) {
            let iou = iou_rasterised(&pair[0], &pair[1]);
            assert!((0.0..=1.0).contains(&iou));
        }
    }
}

/// Panics unless an annotation parse error names a line of `text` and starts its
/// message with it (`line N: ...`).
pub fn assert_names_a_line(e: &AnnotationError, text: &str) {
    assert!(e.line >= 1 && e.line <= text.lines().count().max(1));
    assert!(e.to_string().starts_with(&format!("line {}:", e.line)));
}
