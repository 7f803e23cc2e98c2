//! Blob bytes in memory aligned for `tfgrasp_core::Model::from_bytes`.

use std::path::Path;

use tfgrasp_core::blob::BASE_ALIGN;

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

    #[test]
    fn bytes_are_aligned_and_kept() {
        for len in [0usize, 1, 15, 16, 17, 1000] {
            let bytes: Vec<u8> = (0..len).map(|i| (i * 7 + 3) as u8).collect();
            let blob = AlignedBlob::from_bytes(&bytes);
            assert_eq!(blob.as_bytes(), bytes.as_slice());
            assert_eq!(blob.as_bytes().as_ptr() as usize % BASE_ALIGN, 0);
        }
    }

    #[test]
    fn read_reports_a_missing_file() {
        let err = AlignedBlob::read(Path::new("/nonexistent/model.tfg"))
            .err()
            .expect("a missing file fails");
        assert_eq!(err.kind(), std::io::ErrorKind::NotFound);
    }
}
