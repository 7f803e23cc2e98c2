//! Turns float weights into the core's `.tfg` blob at a chosen precision.
//!
//! The canonical tensor order and shapes come from `tfgrasp_core::network::tensor_specs`;
//! this module only finds each tensor in the checkpoint, converts it and hands
//! the list to `tfgrasp_host::blob::AlignedBlob::encode` (the core's `write_blob`).

use anyhow::{bail, Context, Result};
use half::f16;
use tfgrasp_core::blob::{DType, Header, Precision};
use tfgrasp_core::network::{tensor_specs, Module, Param, TensorSpec};
use tfgrasp_core::points::POINT_COUNT;
use tfgrasp_core::ModelConfig;
use tfgrasp_host::blob::{AlignedBlob, OwnedTensor};

use crate::checkpoint::Checkpoint;

/// Symmetric per-row int8 quantisation: each row's scale is its largest
/// magnitude over 127 (1.0 for an all-zero row).
pub fn quantize_rows(values: &[f32], rows: usize, cols: usize) -> (Vec<i8>, Vec<f32>) {
    let mut q = Vec::with_capacity(rows * cols);
    let mut scales = Vec::with_capacity(rows);
    for row in values.chunks_exact(cols).take(rows) {
        let max = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let scale = if max > 0.0 { max / 127.0 } else { 1.0 };
        q.extend(
            row.iter()
                .map(|v| tfgrasp_core::numerics::quantize_i8(*v, 1.0 / scale)),
        );
        scales.push(scale);
    }
    (q, scales)
}

/// The f32 values the blob stores at `spec`, gathered from the checkpoint.
fn source_values(ck: &Checkpoint, spec: &TensorSpec) -> Result<Vec<f32>> {
    let numel = spec.shape[0] * spec.shape[1];
    let values = if spec.name.module == Module::Heads {
        let mut v = Vec::with_capacity(numel);
        for head in ["pos", "cos", "sin", "width"] {
            let key = format!("{head}_output.weight");
            v.extend_from_slice(
                ck.f32(&key)
                    .with_context(|| format!("checkpoint has no f32 tensor {key}"))?,
            );
        }
        v
    } else {
        let key = spec.name.to_string();
        ck.f32(&key)
            .with_context(|| format!("checkpoint has no f32 tensor {key}"))?
            .to_vec()
    };
    if values.len() != numel {
        bail!(
            "tensor {} has {} elements, the model needs {:?}",
            spec.name,
            values.len(),
            spec.shape
        );
    }
    Ok(values)
}

/// Builds the blob of `ck` (already validated against `cfg`) at `precision`.
///
/// `activation_scales` (one per activation point, see
/// `tfgrasp_core::points::Point::index`) is required for int8 and ignored otherwise.
pub fn build_blob(
    ck: &Checkpoint,
    cfg: &ModelConfig,
    precision: Precision,
    activation_scales: Option<&[f32]>,
) -> Result<AlignedBlob> {
    let mut specs = Vec::new();
    tensor_specs(cfg, precision, |s| specs.push(s));
    let mut owned: Vec<([u32; 2], OwnedTensor)> = Vec::with_capacity(specs.len());
    let mut pending_scales: Option<Vec<f32>> = None;
    for spec in &specs {
        let shape = [spec.shape[0] as u32, spec.shape[1] as u32];
        if spec.name.param == Param::Scales {
            let scales = pending_scales
                .take()
                .with_context(|| format!("{} without its matrix", spec.name))?;
            owned.push((shape, OwnedTensor::F32(scales)));
            continue;
        }
        let values = source_values(ck, spec)?;
        let data = match spec.dtype {
            DType::F32 => OwnedTensor::F32(values),
            DType::F16 => OwnedTensor::F16(values.iter().map(|v| f16::from_f32(*v)).collect()),
            DType::I8 => {
                let (q, scales) = quantize_rows(&values, spec.shape[0], spec.shape[1]);
                pending_scales = Some(scales);
                OwnedTensor::I8(q)
            }
            DType::I8Pairs => bail!(
                "{}: the network's tensor list names no paired tensors",
                spec.name
            ),
        };
        owned.push((shape, data));
    }
    let scales = match precision {
        Precision::Int8 => {
            let scales =
                activation_scales.context("int8 blobs need activation scales: calibrate first")?;
            if scales.len() != POINT_COUNT {
                bail!(
                    "{} activation scales given, {POINT_COUNT} needed",
                    scales.len()
                );
            }
            heapless::Vec::from_slice(scales)
                .map_err(|_| anyhow::anyhow!("too many activation scales"))?
        }
        Precision::F32 | Precision::F16 => heapless::Vec::new(),
    };
    let header = Header {
        config: *cfg,
        precision,
        activation_scales: scales,
        tensor_count: owned.len() as u32,
    };
    AlignedBlob::encode(&header, &owned).map_err(|e| anyhow::anyhow!("{e}"))
}
