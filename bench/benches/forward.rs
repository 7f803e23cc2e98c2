//! One forward pass per precision and size, on one thread, with the portable
//! kernels and (on x86-64 with AVX2/FMA/F16C) the AVX2 build of the same
//! kernels as a same-process comparison. Weights are random but shaped like
//! the real models: the work is the same.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use tfgrasp_bench::random_blob;
use tfgrasp_core::blob::Precision;
use tfgrasp_core::config::MAP_PIXELS;
use tfgrasp_core::kernels::Kernels;
use tfgrasp_core::{Engine, Model, ModelConfig};

fn forward(c: &mut Criterion) {
    let mut group = c.benchmark_group("forward");
    group.sample_size(10);
    for cfg in [ModelConfig::DEPTH_C48, ModelConfig::DEPTH_C24] {
        for precision in [Precision::F32, Precision::F16, Precision::Int8] {
            let blob = random_blob(&cfg, precision);
            let model = Model::from_bytes(blob.as_bytes()).unwrap();
            let mut arena = vec![0u8; model.plan().arena_bytes()];
            let input: Vec<f32> = (0..MAP_PIXELS)
                .map(|i| ((i % 224) as f32 / 112.0) - 1.0)
                .collect();
            for kernels in Kernels::supported() {
                let mut engine = Engine::new(&model, &mut arena).unwrap();
                engine.set_kernels(kernels);
                engine.set_input(&input).unwrap();
                let id = format!(
                    "c{}/{:?}/{} ({} B working memory)",
                    cfg.embed_dim,
                    precision,
                    kernels.name,
                    model.plan().working_bytes()
                );
                group.bench_function(BenchmarkId::from_parameter(id), |b| {
                    b.iter(|| engine.infer().unwrap())
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, forward);
criterion_main!(benches);
