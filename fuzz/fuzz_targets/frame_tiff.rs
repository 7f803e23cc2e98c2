//! f32 TIFF depth frames: any bytes decode or fail with a typed error, never
//! panic; a decoded frame keeps the `DepthImage` contract and can be drawn.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp::frame::DepthImage;
use tfgrasp_fuzz::assert_depth_contract;

fuzz_target!(|data: &[u8]| {
    if let Ok(img) = DepthImage::from_tiff_bytes(data) {
        assert_depth_contract(&img);
    }
});
