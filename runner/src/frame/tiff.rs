//! Float TIFF depth frames in metres (Cornell `pcdXXXXd.tiff`, Jacquard
//! `*_perfect_depth.tiff`), read with the `tiff` crate because the `image`
//! crate has no single-channel float colour type.

use std::io::Cursor;

use ::tiff::decoder::{Decoder, DecodingResult, Limits};
use ::tiff::{ColorType, TiffError};

use super::{check_dimensions, DepthImage, FrameError, MAX_PIXELS};

/// Decodes the first image of a single-channel 32 or 64-bit float TIFF.
pub(super) fn decode(bytes: &[u8]) -> Result<DepthImage, FrameError> {
    let mut limits = Limits::default();
    // The whole frame is decoded at once; f64 samples are the widest accepted.
    limits.decoding_buffer_size = MAX_PIXELS * 8;
    let mut decoder = Decoder::new(Cursor::new(bytes))
        .map_err(tiff_error)?
        .with_limits(limits);
    let (width, height) = decoder.dimensions().map_err(tiff_error)?;
    let (width, height) = check_dimensions(width.into(), height.into())?;
    match decoder.colortype().map_err(tiff_error)? {
        ColorType::Gray(32 | 64) => {}
        other => {
            return Err(FrameError::UnsupportedFormat {
                detail: format!(
                    "{other:?} TIFF: depth TIFFs must be single-channel 32-bit float metres"
                ),
            })
        }
    }
    let metres = match decoder.read_image().map_err(tiff_error)? {
        DecodingResult::F32(v) => v,
        DecodingResult::F64(v) => v.into_iter().map(|d| d as f32).collect(),
        _ => {
            return Err(FrameError::UnsupportedFormat {
                detail: "integer TIFF samples: depth TIFFs must be 32-bit float metres".into(),
            })
        }
    };
    DepthImage::finish(width, height, metres)
}

/// Maps a `tiff` crate error to a frame error.
fn tiff_error(err: TiffError) -> FrameError {
    match err {
        // Reads past the end of the buffer: a cut file, or an offset or a
        // compressed stream damaged so that it points or runs past the end.
        TiffError::IoError(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
            FrameError::Truncated {
                detail: format!("the TIFF data ends early ({e})"),
            }
        }
        TiffError::UnsupportedError(e) => FrameError::UnsupportedFormat {
            detail: format!("TIFF {e}"),
        },
        TiffError::LimitsExceeded => FrameError::Malformed {
            detail: "TIFF metadata exceeds the decoder's limits".into(),
        },
        other => FrameError::Malformed {
            detail: format!("TIFF {other}"),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{scratch_path, synthetic_depth};
    use super::super::{load_depth, DepthImage, FrameError};
    use ::tiff::encoder::{colortype, Compression, TiffEncoder};

    fn encode_f32(width: u32, height: u32, data: &[f32], compression: Compression) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        TiffEncoder::new(&mut out)
            .unwrap()
            .with_compression(compression)
            .write_image::<colortype::Gray32Float>(width, height, data)
            .unwrap();
        out.into_inner()
    }

    fn same(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| x == y || (x.is_nan() && y.is_nan()))
    }

    #[test]
    fn round_trips_uncompressed_and_lzw_files() {
        let (w, h) = (300, 240);
        let data = synthetic_depth(w, h);
        for compression in [Compression::Uncompressed, Compression::Lzw] {
            let path = scratch_path("depth.tiff");
            std::fs::write(&path, encode_f32(w as u32, h as u32, &data, compression)).unwrap();
            let img = load_depth(&path).unwrap();
            assert_eq!((img.width, img.height), (w, h));
            assert!(same(&img.metres, &data));
            std::fs::remove_file(path).ok();
        }
    }

    #[test]
    fn truncated_tiff_is_reported() {
        let data = synthetic_depth(224, 224);
        let bytes = encode_f32(224, 224, &data, Compression::Uncompressed);
        for cut in [bytes.len() / 2, 8, 5] {
            let err = DepthImage::from_tiff_bytes(&bytes[..cut]).unwrap_err();
            assert!(
                matches!(
                    err,
                    FrameError::Truncated { .. } | FrameError::Malformed { .. }
                ),
                "cut {cut}: {err}"
            );
        }
        // The strips are read at their recorded offsets: cutting the tail of
        // the pixel data (before the IFD, which the encoder writes last) must fail.
        let err = DepthImage::from_bytes(&bytes[..bytes.len() - 200]).unwrap_err();
        assert!(matches!(
            err,
            FrameError::Truncated { .. } | FrameError::Malformed { .. }
        ));
    }

    #[test]
    fn small_all_nan_and_integer_tiffs_are_refused() {
        let small = encode_f32(2, 2, &[0.5; 4], Compression::Uncompressed);
        assert!(matches!(
            DepthImage::from_tiff_bytes(&small),
            Err(FrameError::TooSmall {
                width: 2,
                height: 2
            })
        ));
        let nan = encode_f32(224, 224, &[f32::NAN; 224 * 224], Compression::Lzw);
        assert!(matches!(
            DepthImage::from_tiff_bytes(&nan),
            Err(FrameError::AllInvalid)
        ));
        let mut out = std::io::Cursor::new(Vec::new());
        TiffEncoder::new(&mut out)
            .unwrap()
            .write_image::<colortype::Gray16>(224, 224, &[500u16; 224 * 224])
            .unwrap();
        let err = DepthImage::from_tiff_bytes(out.get_ref()).unwrap_err();
        assert!(matches!(err, FrameError::UnsupportedFormat { .. }), "{err}");
        let mut out = std::io::Cursor::new(Vec::new());
        TiffEncoder::new(&mut out)
            .unwrap()
            .write_image::<colortype::RGB8>(224, 224, &[7u8; 224 * 224 * 3])
            .unwrap();
        let err = DepthImage::from_tiff_bytes(out.get_ref()).unwrap_err();
        assert!(matches!(err, FrameError::UnsupportedFormat { .. }), "{err}");
    }

    #[test]
    fn huge_dimensions_are_refused_before_allocating() {
        // Wider than MAX_SIDE: refused as too large even though it is 1 row.
        let wide = encode_f32(16400, 1, &[0.5; 16400], Compression::Lzw);
        let err = DepthImage::from_tiff_bytes(&wide).unwrap_err();
        assert!(
            matches!(
                err,
                FrameError::TooLarge {
                    width: 16400,
                    height: 1
                }
            ),
            "{err}"
        );

        // A 224x224 file whose ImageWidth/ImageLength tags (256 / 257) are
        // patched to 60000x60000, one LONG each: the strips no longer match,
        // and either check must give a typed error without decoding.
        let data = synthetic_depth(224, 224);
        let mut bytes = encode_f32(224, 224, &data, Compression::Uncompressed);
        let mut patched = 0;
        let ifd = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
        let entries = u16::from_le_bytes([bytes[ifd], bytes[ifd + 1]]) as usize;
        for e in 0..entries {
            let at = ifd + 2 + 12 * e;
            let tag = u16::from_le_bytes([bytes[at], bytes[at + 1]]);
            if tag == 256 || tag == 257 {
                bytes[at + 2..at + 4].copy_from_slice(&4u16.to_le_bytes());
                bytes[at + 4..at + 8].copy_from_slice(&1u32.to_le_bytes());
                bytes[at + 8..at + 12].copy_from_slice(&60000u32.to_le_bytes());
                patched += 1;
            }
        }
        assert_eq!(patched, 2);
        let err = DepthImage::from_tiff_bytes(&bytes).unwrap_err();
        assert!(
            matches!(
                err,
                FrameError::TooLarge { .. } | FrameError::Malformed { .. }
            ),
            "{err}"
        );
    }
}
