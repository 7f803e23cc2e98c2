//! f32 TIFF depth frames: any bytes decode or fail with a typed error, never
//! panic; a decoded frame keeps the `DepthImage` contract and can be drawn.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp::frame::{DepthImage, MAX_PIXELS, MAX_SIDE, MIN_SIDE};

fuzz_target!(|data: &[u8]| {
    if let Ok(img) = DepthImage::from_tiff_bytes(data) {
        check(&img);
    }
});

fn check(img: &DepthImage) {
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
