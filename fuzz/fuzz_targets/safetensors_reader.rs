//! Any bytes through the safetensors reader, then configuration inference and
//! validation: errors, never panics or unbounded allocation.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp_quantize::checkpoint;

fuzz_target!(|data: &[u8]| {
    if let Ok(ck) = checkpoint::safetensors::read(data) {
        if let Ok(cfg) = checkpoint::infer_config(&ck) {
            let _ = checkpoint::validate(&ck, &cfg);
        }
    }
});
