//! safetensors files, through the `safetensors` crate.
//!
//! F32 tensors and I64 buffers are read as they are; F16 and BF16 tensors are
//! widened to f32 exactly. Any other element type is an error naming the
//! tensor. The crate validates the header (offsets inside the buffer, no
//! overlap, shape consistent with the byte length) before any tensor is read.
//! [`write`] stores a checkpoint as it is (f32 and i64).

use ::safetensors::tensor::TensorView;
use ::safetensors::{Dtype, SafeTensors};

use super::pytorch::f16_to_f32;
use super::{Checkpoint, ImportError, Tensor, TensorData};

/// A checkpoint as safetensors bytes, every tensor in its own element type.
pub fn write(ck: &Checkpoint) -> Result<Vec<u8>, ImportError> {
    let bytes: Vec<(&str, Dtype, &[usize], Vec<u8>)> = ck
        .tensors
        .iter()
        .map(|(name, t)| {
            let (dtype, raw) = match &t.data {
                TensorData::F32(v) => {
                    (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect())
                }
                TensorData::I64(v) => {
                    (Dtype::I64, v.iter().flat_map(|x| x.to_le_bytes()).collect())
                }
            };
            (name.as_str(), dtype, t.shape.as_slice(), raw)
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(name, dtype, shape, raw)| {
            TensorView::new(*dtype, shape.to_vec(), raw)
                .map(|v| (*name, v))
                .map_err(|e| ImportError::Safetensors(format!("`{name}`: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    ::safetensors::serialize(views, &None).map_err(|e| ImportError::Safetensors(e.to_string()))
}

/// Reads a safetensors file from memory.
pub fn read(bytes: &[u8]) -> Result<Checkpoint, ImportError> {
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| ImportError::Safetensors(e.to_string()))?;
    let mut ck = Checkpoint::default();
    for (name, view) in st.iter() {
        let raw = view.data();
        let shape = view.shape().to_vec();
        let numel = shape
            .iter()
            .try_fold(1usize, |a, &n| a.checked_mul(n))
            .ok_or_else(|| ImportError::Safetensors(format!("`{name}`: shape overflows")))?;
        let elem = view.dtype().size();
        if numel.checked_mul(elem) != Some(raw.len()) {
            return Err(ImportError::Safetensors(format!(
                "`{name}`: shape {shape:?} does not match its {} bytes",
                raw.len()
            )));
        }
        let data = match view.dtype() {
            Dtype::F32 => TensorData::F32(
                raw.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            ),
            Dtype::F16 => TensorData::F32(
                raw.chunks_exact(2)
                    .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
                    .collect(),
            ),
            Dtype::BF16 => TensorData::F32(
                raw.chunks_exact(2)
                    .map(|c| f32::from_bits(u32::from(u16::from_le_bytes([c[0], c[1]])) << 16))
                    .collect(),
            ),
            Dtype::I64 => TensorData::I64(
                raw.chunks_exact(8)
                    .map(|c| {
                        let mut a = [0u8; 8];
                        a.copy_from_slice(c);
                        i64::from_le_bytes(a)
                    })
                    .collect(),
            ),
            other => {
                return Err(ImportError::UnsupportedDtype {
                    name: name.to_string(),
                    dtype: format!("{other:?}"),
                })
            }
        };
        ck.tensors.insert(name.to_string(), Tensor { shape, data });
    }
    Ok(ck)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(tensors: &[(&str, Dtype, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
        let views: Vec<(String, TensorView<'_>)> = tensors
            .iter()
            .map(|(n, d, s, b)| (n.to_string(), TensorView::new(*d, s.clone(), b).unwrap()))
            .collect();
        ::safetensors::serialize(views, &None).unwrap()
    }

    #[test]
    fn written_checkpoints_read_back_equal() {
        let mut ck = Checkpoint::default();
        for (name, shape, data) in [
            (
                "w",
                vec![2, 3],
                TensorData::F32(vec![1.0, -0.5, 3.25, 0.0, -0.0, 7.0]),
            ),
            ("index", vec![2], TensorData::I64(vec![-3, 1 << 40])),
        ] {
            ck.tensors.insert(name.into(), Tensor { shape, data });
        }
        assert_eq!(read(&write(&ck).unwrap()).unwrap(), ck);
    }

    #[test]
    fn dtypes() {
        let f32s: Vec<u8> = [1.5f32, -2.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let f16s: Vec<u8> = [0x3c00u16, 0xc000]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let bf16s: Vec<u8> = [0x3fc0u16, 0xc000]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let i64s: Vec<u8> = [7i64, -1].iter().flat_map(|v| v.to_le_bytes()).collect();
        let bytes = file(&[
            ("a", Dtype::F32, vec![2], f32s),
            ("b", Dtype::F16, vec![1, 2], f16s),
            ("c", Dtype::BF16, vec![2, 1], bf16s),
            ("d", Dtype::I64, vec![2], i64s),
        ]);
        let ck = read(&bytes).unwrap();
        assert_eq!(ck.f32("a").unwrap(), [1.5, -2.0]);
        assert_eq!(ck.f32("b").unwrap(), [1.0, -2.0]);
        assert_eq!(ck.get("b").unwrap().shape, [1, 2]);
        assert_eq!(ck.f32("c").unwrap(), [1.5, -2.0]);
        assert_eq!(ck.get("d").unwrap().as_i64().unwrap(), [7, -1]);

        let bytes = file(&[("x", Dtype::F64, vec![1], 1f64.to_le_bytes().to_vec())]);
        let e = read(&bytes).unwrap_err();
        assert!(matches!(e, ImportError::UnsupportedDtype { .. }), "{e}");
        assert!(e.to_string().contains("`x`"), "{e}");
    }

    #[test]
    fn broken_files() {
        let good = file(&[("a", Dtype::F32, vec![2], vec![0; 8])]);
        for cut in [0, 5, 9, good.len() - 1] {
            assert!(read(&good[..cut]).is_err(), "cut {cut}");
        }
        let mut bad = good.clone();
        bad[0] = 0xff;
        assert!(read(&bad).is_err());
    }
}
