//! The int8 product against the instruction bound it meets on x86-64 CPUs
//! without VNNI, one thread, in the same process. Criterion's throughput is
//! multiply-adds a second for both:
//!
//! - `int8_bound/vpmaddwd_vpaddd`: chains of `vpmaddwd` + `vpaddd` (16 exact
//!   i16 multiply-adds a pair, 12 independent accumulators), the AVX2 int8
//!   kernel's inner step with nothing around it;
//! - `int8_bound/gemm_i8/<m>x<k>x<n>`: the selected kernel set's int8
//!   product (on packed panels where it takes them) at shapes of the embed-48
//!   network: one attention head's q, k or v of a window, the MLP's two
//!   layers in stage 0 and stage 2.
//!
//! `cargo bench -p tfgrasp-bench --bench int8_bound`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use tfgrasp_bench::random_i8;
use tfgrasp_core::kernels::{Kernels, PanelGroup, Panels};
use tfgrasp_core::network::Matrix;

#[cfg(target_arch = "x86_64")]
mod pairs {
    use core::arch::x86_64::*;

    /// Accumulators: enough chains that the pairs' latency never limits them.
    pub const CHAINS: usize = 12;

    /// `n` rounds of one `vpmaddwd` + `vpaddd` on each of [`CHAINS`]
    /// accumulators (each multiplies its own bits as i16 by `b`).
    #[target_feature(enable = "avx2")]
    pub fn run(n: usize, b: i16) -> i32 {
        let b = _mm256_set1_epi16(b);
        let mut acc: [__m256i; CHAINS] = core::array::from_fn(|j| _mm256_set1_epi32(j as i32));
        for _ in 0..n {
            for a in &mut acc {
                *a = _mm256_add_epi32(*a, _mm256_madd_epi16(*a, b));
            }
        }
        let mut sum = _mm256_setzero_si256();
        for a in acc {
            sum = _mm256_add_epi32(sum, a);
        }
        _mm256_extract_epi32::<0>(sum)
    }
}

fn int8_bound(c: &mut Criterion) {
    let mut group = c.benchmark_group("int8_bound");
    group.sample_size(20);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        const ROUNDS: usize = 100_000;
        group.throughput(Throughput::Elements((ROUNDS * pairs::CHAINS * 16) as u64));
        group.bench_function("vpmaddwd_vpaddd", |bench| {
            bench.iter(|| {
                // SAFETY: AVX2 was detected above.
                unsafe { pairs::run(std::hint::black_box(ROUNDS), 3) }
            })
        });
    }
    let kernels = Kernels::detect();
    for (m, k, n) in [(49, 48, 48), (32, 48, 192), (32, 192, 48), (16, 192, 768)] {
        let a = random_i8(m * k, 1);
        let w = random_i8(n * k, 2);
        let a_scales = vec![0.01f32; m];
        let w_scales = vec![0.02f32; n];
        let plain = Matrix {
            rows: n,
            cols: k,
            stride: k,
            data: &w,
            scales: &w_scales,
            panels: None,
            pairs: false,
        };
        let mut store = vec![PanelGroup::ZERO; Panels::groups_for(n, k, n)];
        let mat = match kernels
            .packs_i8
            .and_then(|pack| pack(&plain, n, &mut store))
        {
            Some(panels) => plain.with_panels(panels),
            None => plain,
        };
        let mut out = vec![0.0f32; m * n];
        group.throughput(Throughput::Elements((m * k * n) as u64));
        let id = format!("gemm_i8/{}/{m}x{k}x{n}", kernels.name);
        group.bench_function(BenchmarkId::from_parameter(id), |bench| {
            bench.iter(|| (kernels.i8)(&a, &a_scales, m, &mat, &mut out, false))
        });
    }
    group.finish();
}

criterion_group!(benches, int8_bound);
criterion_main!(benches);
