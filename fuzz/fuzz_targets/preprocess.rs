//! Depth and RGB pre-processing: any frame size, crop, length and pixel values give
//! a typed error or a finite, normalised plane, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp_core::config::MAP_PIXELS;
use tfgrasp_core::preprocess::{
    prepare_depth, prepare_rgb, Crop, DepthFrame, PreprocessError, RgbFrame,
};
use tfgrasp_core::DepthNorm;
use tfgrasp_fuzz::Bytes;

/// Frames stay at most this many pixels a side so that an iteration stays fast.
const MAX_SIDE: usize = 480;

/// The remaining bytes, cycled to `n` elements of `k` bytes each.
fn cycled<T>(pool: &[u8], n: usize, k: usize, f: impl Fn(&[u8]) -> T) -> Vec<T> {
    let mut chunk = vec![0u8; k];
    (0..n)
        .map(|i| {
            for (j, c) in chunk.iter_mut().enumerate() {
                *c = if pool.is_empty() {
                    0
                } else {
                    pool[(i * k + j) % pool.len()]
                };
            }
            f(&chunk)
        })
        .collect()
}

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let mode = b.u8();
    // Sides around the interesting range (below, at and above 224).
    let width = 200 + b.u16() as usize % (MAX_SIDE - 199);
    let height = 200 + b.u16() as usize % (MAX_SIDE - 199);
    let len_delta = b.u8() as i8 as isize; // 0 is the honest length
    let crop = match mode >> 4 & 3 {
        0 => Crop::centred(width, height),
        1 => Crop::around(b.i64(), b.i64(), width, height),
        2 => Crop::around(b.u16() as i64, b.u16() as i64, width, height),
        // Arbitrary, possibly out-of-bounds windows.
        _ => Err(PreprocessError::NoValidDepth),
    };
    let crop = match crop {
        Ok(c) => {
            assert!(
                c.top + 224 <= height && c.left + 224 <= width,
                "crop rule left the frame"
            );
            c
        }
        Err(PreprocessError::NoValidDepth) => Crop {
            top: b.u16() as usize,
            left: b.u16() as usize,
        },
        Err(e) => {
            assert!(width < 224 || height < 224, "{e}");
            Crop { top: 0, left: 0 }
        }
    };
    let out_len = if mode & 0x40 != 0 {
        b.u16() as usize
    } else {
        0
    };
    let norm = if mode & 0x80 != 0 {
        DepthNorm::TableSurface
    } else {
        DepthNorm::Mean
    };
    let pool = b.0;

    match mode % 3 {
        0 | 1 => {
            let n =
                (width * height).saturating_add_signed(len_delta.min(0) * 97 + len_delta.max(0));
            let mut out = vec![0f32; if out_len != 0 { out_len } else { MAP_PIXELS }];
            let res = if mode % 3 == 0 {
                let v = cycled(pool, n, 4, |c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
                let frame = DepthFrame::Metres {
                    data: &v,
                    width,
                    height,
                };
                prepare_depth(&frame, crop, norm, &mut out)
            } else {
                let v = cycled(pool, n, 2, |c| u16::from_le_bytes([c[0], c[1]]));
                let frame = DepthFrame::Millimetres {
                    data: &v,
                    width,
                    height,
                };
                prepare_depth(&frame, crop, norm, &mut out)
            };
            match res {
                Ok(stats) => {
                    assert!(stats.filled < MAP_PIXELS);
                    assert!(stats.mean.is_finite());
                    assert!(
                        out.iter().all(|v| (-1.0..=1.0).contains(v)),
                        "unnormalised output"
                    );
                }
                Err(e) => {
                    let _ = e.to_string();
                    if let PreprocessError::OutputLength { expected, found } = e {
                        assert_eq!((expected, found), (MAP_PIXELS, out.len()));
                    }
                }
            }
        }
        _ => {
            let n = (3 * width * height).saturating_add_signed(len_delta);
            let v = cycled(pool, n, 1, |c| c[0]);
            let mut out = vec![
                0f32;
                if out_len != 0 {
                    out_len
                } else {
                    3 * MAP_PIXELS
                }
            ];
            let frame = RgbFrame {
                data: &v,
                width,
                height,
            };
            match prepare_rgb(&frame, crop, &mut out) {
                Ok(()) => assert!(out.iter().all(|v| v.is_finite() && v.abs() <= 1.0)),
                Err(e) => {
                    let _ = e.to_string();
                }
            }
        }
    }

    // Sizes that overflow or are tiny are errors, not panics.
    let tiny = [0f32; 4];
    let mut out = vec![0f32; MAP_PIXELS];
    let frame = DepthFrame::Metres {
        data: &tiny,
        width: usize::MAX >> (mode % 8),
        height: 1 << (mode % 64),
    };
    assert!(prepare_depth(&frame, crop, norm, &mut out).is_err());
});
