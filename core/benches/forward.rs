//! One forward pass per precision and size, on one thread, with the portable
//! kernels and (on x86-64 with AVX2/FMA/F16C) the AVX2 build of the same
//! kernels as a same-process comparison. Weights are random but shaped like
//! the real models: the work is the same.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use tfgrasp_core::blob::{encoded_len, write_blob, DType, Header, Precision, TensorData};
use tfgrasp_core::config::MAP_PIXELS;
use tfgrasp_core::kernels::Kernels;
use tfgrasp_core::network::tensor_specs;
use tfgrasp_core::points::POINT_COUNT;
use tfgrasp_core::{Engine, Model, ModelConfig};

/// A blob of `cfg` at `precision` with deterministic pseudo-random weights.
fn random_blob(cfg: &ModelConfig, precision: Precision) -> (Vec<u128>, usize) {
    let mut specs = Vec::new();
    tensor_specs(cfg, precision, |s| specs.push(s));
    let mut seed = 0x9e37_79b9_u32;
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        (seed as f32 / u32::MAX as f32) - 0.5
    };
    enum Owned {
        F32(Vec<f32>),
        F16(Vec<half::f16>),
        I8(Vec<i8>),
    }
    let owned: Vec<([u32; 2], Owned)> = specs
        .iter()
        .map(|s| {
            let n = s.shape[0] * s.shape[1];
            let scale = 1.0 / (s.shape[1] as f32).sqrt();
            let data = match s.dtype {
                DType::F32 => Owned::F32((0..n).map(|_| 1.0 + next() * scale).collect()),
                DType::F16 => Owned::F16(
                    (0..n)
                        .map(|_| half::f16::from_f32(next() * scale))
                        .collect(),
                ),
                DType::I8 | DType::I8Pairs => {
                    Owned::I8((0..n).map(|_| (next() * 250.0) as i8).collect())
                }
            };
            ([s.shape[0] as u32, s.shape[1] as u32], data)
        })
        .collect();
    let tensors: Vec<_> = owned
        .iter()
        .map(|(s, d)| {
            let v = match d {
                Owned::F32(v) => TensorData::F32(v),
                Owned::F16(v) => TensorData::F16(v),
                Owned::I8(v) => TensorData::I8(v),
            };
            (*s, v)
        })
        .collect();
    let scales = match precision {
        Precision::Int8 => heapless::Vec::from_slice(&[0.02; POINT_COUNT]).unwrap(),
        _ => heapless::Vec::new(),
    };
    let header = Header {
        config: *cfg,
        precision,
        activation_scales: scales,
        tensor_count: tensors.len() as u32,
    };
    let len = encoded_len(&header, &tensors).unwrap();
    let mut words = vec![0u128; len.div_ceil(16)];
    write_blob(
        &header,
        &tensors,
        &mut bytemuck::cast_slice_mut(&mut words)[..len],
    )
    .unwrap();
    (words, len)
}

fn forward(c: &mut Criterion) {
    let mut group = c.benchmark_group("forward");
    group.sample_size(10);
    for cfg in [ModelConfig::DEPTH_C48, ModelConfig::DEPTH_C24] {
        for precision in [Precision::F32, Precision::F16, Precision::Int8] {
            let (words, len) = random_blob(&cfg, precision);
            let model = Model::from_bytes(&bytemuck::cast_slice(&words)[..len]).unwrap();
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
