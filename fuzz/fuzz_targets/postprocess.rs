//! Grasp detection: any plane contents, lengths, element types and parameters give a
//! typed error or well-formed grasps, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tfgrasp_core::config::MAP_PIXELS;
use tfgrasp_core::maps::{GraspMaps, MapElem, MapScales};
use tfgrasp_core::postprocess::{detect_grasps, AngleAverage, PostParams};
use tfgrasp_core::Grasp;
use tfgrasp_fuzz::Bytes;

fn plane<T: MapElem>(pool: &[u8], len: usize, salt: usize, scale: f32, quant: u8) -> Vec<T> {
    (0..len)
        .map(|i| {
            let b = if pool.is_empty() {
                0
            } else {
                pool[(i / 7 + salt) % pool.len()]
            };
            // Coarse levels make plateaus; a quantisation of 1 keeps every byte value.
            let v = (b / quant.max(1)) as f32 * quant.max(1) as f32 / 255.0;
            T::encode(v, scale)
        })
        .collect()
}

fn run<Q: MapElem, A: MapElem, W: MapElem>(
    pool: &[u8],
    lens: [usize; 3],
    scales: MapScales,
    params: &PostParams,
    quant: u8,
) {
    let mut q: Vec<Q> = plane(pool, lens[0], 0, scales.quality, quant);
    let a: Vec<A> = plane(pool, lens[1], 3, scales.angle, 1);
    let w: Vec<W> = plane(pool, lens[2], 5, scales.width, 1);
    let mut maps = GraspMaps {
        quality: &mut q,
        angle: &a,
        width: &w,
        scales,
    };
    // The fuzz crate does not depend on heapless: let the signature name the type.
    let mut out = Default::default();
    let res = detect_grasps::<Q, A, W, 8>(&mut maps, params, &mut out);
    match res {
        Ok(()) => check(&out, params),
        Err(e) => {
            let _ = e.to_string();
            assert!(out.is_empty());
        }
    }
}

fn check(out: &[Grasp], p: &PostParams) {
    let md = p.min_distance as f32;
    for (i, g) in out.iter().enumerate() {
        assert!(g.row >= md && g.row < 224.0 - md && g.col >= md && g.col < 224.0 - md);
        assert!(g.quality > p.threshold);
        if let Some(prev) = i.checked_sub(1).map(|j| out[j]) {
            assert!(prev.quality >= g.quality, "not strongest first");
        }
        for h in &out[..i] {
            let d = (h.row - g.row).abs().max((h.col - g.col).abs());
            assert!(d >= md, "peaks closer than min_distance");
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let kind = b.u8();
    let params = PostParams {
        quality_sigma: b.f32(0.05),
        angle_sigma: b.f32(0.05),
        width_sigma: b.f32(0.05),
        truncate: b.f32(0.05),
        min_distance: match b.u8() {
            255 => usize::MAX,
            v => v as usize / 4,
        },
        threshold: b.f32(0.005) - 0.1,
        width_scale: b.f32(1.0),
        // Bit 2 of the first byte (bits 0-1 pick the plane types).
        angle_average: if kind & 4 == 0 {
            AngleAverage::Axial
        } else {
            AngleAverage::Linear
        },
    };
    let quant = b.u8() % 64;
    let lens = [0; 3].map(|_| match b.u8() {
        0 => MAP_PIXELS - 1,
        1 => 0,
        2 => MAP_PIXELS + 1,
        _ => MAP_PIXELS,
    });
    let scale = b.f32(1.0 / 4096.0);
    let scales = MapScales {
        quality: scale,
        angle: 1.0 / 8192.0,
        width: 1.0 / 127.0,
    };
    let pool = b.0;
    match kind % 4 {
        0 => run::<f32, f32, f32>(pool, lens, MapScales::UNIT, &params, quant),
        1 => run::<i16, i16, i16>(pool, lens, scales, &params, quant),
        2 => run::<i8, i16, i8>(pool, lens, scales, &params, quant),
        _ => run::<i8, i8, i8>(pool, lens, scales, &params, quant),
    }
});
