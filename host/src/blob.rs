//! Blob bytes in memory aligned for `tfgrasp_core::Model::from_bytes`, and blobs
//! encoded from tensors held in vectors.

use std::path::Path;

use tfgrasp_core::blob::{encoded_len, write_blob, Header, TensorData, WriteError, BASE_ALIGN};

/// One tensor's elements, owned: what a host tool builds before writing a blob.
#[derive(Clone, Debug, PartialEq)]
pub enum OwnedTensor {
    /// f32 elements.
    F32(Vec<f32>),
    /// f16 elements.
    F16(Vec<half::f16>),
    /// i8 elements.
    I8(Vec<i8>),
    /// An int8 matrix's bytes as `tfgrasp_core::blob::encode_pairs` writes them.
    I8Pairs(Vec<u8>),
}

impl OwnedTensor {
    /// The elements as the core's blob writer takes them.
    pub fn view(&self) -> TensorData<'_> {
        match self {
            Self::F32(v) => TensorData::F32(v),
            Self::F16(v) => TensorData::F16(v),
            Self::I8(v) => TensorData::I8(v),
            Self::I8Pairs(v) => TensorData::I8Pairs(v),
        }
    }
}

/// `.tfg` bytes (or room for them) at an address `Model::from_bytes` accepts
/// (16-byte aligned; `tfgrasp_core::blob::BASE_ALIGN`).
#[derive(Clone)]
pub struct AlignedBlob {
    words: Vec<u128>,
    len: usize,
}

impl AlignedBlob {
    /// `len` zero bytes, to be filled through [`as_mut_bytes`](Self::as_mut_bytes).
    pub fn zeroed(len: usize) -> Self {
        // u128 is 16-byte aligned on the hosts these tools run on (x86-64, AArch64).
        const _: () = assert!(core::mem::align_of::<u128>() >= BASE_ALIGN);
        Self {
            words: vec![0; len.div_ceil(16)],
            len,
        }
    }

    /// Copies `bytes` into aligned memory.
    pub fn from_bytes(bytes: &[u8]) -> Self {
        let mut blob = Self::zeroed(bytes.len());
        blob.as_mut_bytes().copy_from_slice(bytes);
        blob
    }

    /// Reads a file into aligned memory.
    pub fn read(path: &Path) -> std::io::Result<Self> {
        std::fs::read(path).map(|bytes| Self::from_bytes(&bytes))
    }

    /// Encodes `header` and `tensors` (shape, elements; in the header's order) with
    /// `tfgrasp_core::blob::write_blob`.
    pub fn encode(
        header: &Header,
        tensors: &[([u32; 2], OwnedTensor)],
    ) -> Result<Self, WriteError> {
        let views: Vec<([u32; 2], TensorData<'_>)> = tensors
            .iter()
            .map(|(shape, t)| (*shape, t.view()))
            .collect();
        Self::encode_views(header, &views)
    }

    /// [`encode`](Self::encode) for elements borrowed from elsewhere (another blob's
    /// tensors, say).
    pub fn encode_views(
        header: &Header,
        tensors: &[([u32; 2], TensorData<'_>)],
    ) -> Result<Self, WriteError> {
        let mut blob = Self::zeroed(encoded_len(header, tensors)?);
        write_blob(header, tensors, blob.as_mut_bytes())?;
        Ok(blob)
    }

    /// The bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &bytemuck::cast_slice(&self.words)[..self.len]
    }

    /// The bytes, writable.
    pub fn as_mut_bytes(&mut self) -> &mut [u8] {
        &mut bytemuck::cast_slice_mut(&mut self.words)[..self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tfgrasp_core::blob::{DType, Precision};
    use tfgrasp_core::network::tensor_specs;
    use tfgrasp_core::{Model, ModelConfig};

    #[test]
    fn bytes_are_aligned_and_kept() {
        for len in [0usize, 1, 15, 16, 17, 1000] {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 7 + 3) as u8).collect();
            let blob = AlignedBlob::from_bytes(&bytes);
            assert_eq!(blob.as_bytes(), bytes.as_slice());
            assert_eq!(blob.as_bytes().as_ptr() as usize % BASE_ALIGN, 0);
        }
    }

    /// An embed-8 depth model at `precision` with every weight `fill`, in the blob's order.
    fn constant_tensors(precision: Precision, fill: f32) -> (Header, Vec<([u32; 2], OwnedTensor)>) {
        let cfg = ModelConfig::new(1, 8);
        let mut tensors = Vec::new();
        tensor_specs(&cfg, precision, |s| {
            let n = s.shape[0] * s.shape[1];
            let data = match s.dtype {
                DType::F32 => OwnedTensor::F32(vec![fill; n]),
                DType::F16 => OwnedTensor::F16(vec![half::f16::from_f32(fill); n]),
                DType::I8 | DType::I8Pairs => OwnedTensor::I8(vec![1; n]),
            };
            tensors.push(([s.shape[0] as u32, s.shape[1] as u32], data));
        });
        let header = Header {
            config: cfg,
            precision,
            activation_scales: Default::default(),
            tensor_count: tensors.len() as u32,
        };
        (header, tensors)
    }

    #[test]
    fn encoded_tensors_load_as_written() {
        for precision in [Precision::F32, Precision::F16] {
            let (header, tensors) = constant_tensors(precision, 0.25);
            let blob = AlignedBlob::encode(&header, &tensors).expect("consistent tensors");
            let model = Model::from_bytes(blob.as_bytes()).expect("the encoded blob loads");
            assert_eq!(model.precision(), precision);
            assert_eq!(*model.config(), header.config);
        }
    }

    #[test]
    fn encode_refuses_a_header_that_miscounts_its_tensors() {
        let (mut header, tensors) = constant_tensors(Precision::F32, 0.0);
        header.tensor_count += 1;
        assert!(matches!(
            AlignedBlob::encode(&header, &tensors),
            Err(WriteError::Inconsistent(_))
        ));
    }

    #[test]
    fn read_reports_a_missing_file() {
        let err = AlignedBlob::read(Path::new("/nonexistent/model.tfg"))
            .err()
            .expect("a missing file fails");
        assert_eq!(err.kind(), std::io::ErrorKind::NotFound);
    }
}
