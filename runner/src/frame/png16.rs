//! 16-bit PNG depth frames in millimetres, 0 meaning "no reading" (the
//! RealSense convention).

use std::io::Cursor;

use image::codecs::png::{CompressionType, FilterType, PngDecoder, PngEncoder};
use image::{ColorType, ExtendedColorType, ImageDecoder, ImageEncoder};

use super::{check_dimensions, image_error, DepthImage, FrameError};

/// Decodes a single-channel 16-bit PNG; millimetres become metres, 0 becomes NaN.
pub(super) fn decode(bytes: &[u8]) -> Result<DepthImage, FrameError> {
    let decoder = PngDecoder::with_limits(Cursor::new(bytes), image::Limits::default())
        .map_err(|e| image_error(e, 0, 0))?;
    let (w, h) = decoder.dimensions();
    let (width, height) = check_dimensions(w.into(), h.into())?;
    match decoder.color_type() {
        ColorType::L16 => {}
        ColorType::L8 | ColorType::La8 | ColorType::Rgb8 | ColorType::Rgba8 => {
            return Err(FrameError::UnsupportedFormat {
                detail: format!(
                    "8-bit PNG ({:?}): depth PNGs must be 16-bit millimetres",
                    decoder.color_type()
                ),
            })
        }
        other => {
            return Err(FrameError::UnsupportedFormat {
                detail: format!("{other:?} PNG: depth PNGs must be single-channel 16-bit"),
            })
        }
    }
    let mut buf = vec![0u8; width * height * 2];
    decoder
        .read_image(&mut buf)
        .map_err(|e| image_error(e, width, height))?;
    // `image` hands 16-bit samples over in native byte order.
    let metres = buf
        .chunks_exact(2)
        .map(|b| match u16::from_ne_bytes([b[0], b[1]]) {
            0 => f32::NAN,
            mm => f32::from(mm) / 1000.0,
        })
        .collect();
    DepthImage::finish(width, height, metres)
}

/// Encodes a depth frame as a single-channel 16-bit PNG in millimetres (rounded to the
/// nearest, clamped to 1..=65535), missing depths as 0: what [`decode`] reads back to
/// the millimetre.
pub(super) fn encode(depth: &DepthImage) -> Result<Vec<u8>, FrameError> {
    let (w, h) = check_dimensions(depth.width as u64, depth.height as u64)?;
    if depth.metres.len() != w * h {
        return Err(FrameError::Truncated {
            detail: format!("{} depths for a {w}x{h} frame", depth.metres.len()),
        });
    }
    let mut bytes = Vec::with_capacity(w * h * 2);
    for &d in &depth.metres {
        let mm = if super::is_valid_depth(d) {
            (f64::from(d) * 1000.0).round().clamp(1.0, 65535.0) as u16
        } else {
            0
        };
        // `image` takes 16-bit samples in native byte order, as it hands them out.
        bytes.extend_from_slice(&mm.to_ne_bytes());
    }
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Best, FilterType::Adaptive)
        .write_image(&bytes, w as u32, h as u32, ExtendedColorType::L16)
        .map_err(|e| FrameError::Malformed {
            detail: format!("PNG encoder: {e}"),
        })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::super::test_util::scratch_path;
    use super::super::{load_depth, DepthImage, FrameError};
    use image::{ImageBuffer, Luma};

    fn encode_mm(width: u32, height: u32, f: impl Fn(u32, u32) -> u16) -> Vec<u8> {
        let img: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_fn(width, height, |x, y| Luma([f(x, y)]));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    }

    #[test]
    fn round_trips_millimetres_with_zero_as_hole() {
        let mm = |x: u32, y: u32| {
            if (x + y).is_multiple_of(29) {
                0
            } else {
                400 + (x * 3 + y) as u16
            }
        };
        let path = scratch_path("depth.png");
        std::fs::write(&path, encode_mm(320, 240, mm)).unwrap();
        let img = load_depth(&path).unwrap();
        std::fs::remove_file(path).ok();
        assert_eq!((img.width, img.height), (320, 240));
        for y in 0..240 {
            for x in 0..320 {
                let got = img.get(y, x).unwrap();
                match mm(x as u32, y as u32) {
                    0 => assert!(got.is_nan()),
                    v => assert_eq!(got, f32::from(v) / 1000.0),
                }
            }
        }
        // A value whose two bytes differ pins the byte order: 0x1234 mm.
        let img = DepthImage::from_png16_bytes(&encode_mm(224, 224, |_, _| 0x1234)).unwrap();
        assert_eq!(img.metres[0], 4.66);
    }

    #[test]
    fn encode_round_trips_to_the_millimetre() {
        let (w, h) = (240usize, 230usize);
        let mut metres: Vec<f32> = (0..w * h)
            .map(|i| 0.3 + (i % 977) as f32 * 0.00123)
            .collect();
        metres[7] = f32::NAN;
        metres[8] = -1.0;
        metres[9] = 1.0e9;
        let depth = DepthImage {
            width: w,
            height: h,
            metres,
        };
        let back = DepthImage::from_png16_bytes(&super::encode(&depth).unwrap()).unwrap();
        assert_eq!((back.width, back.height), (w, h));
        for (i, (&a, &b)) in depth.metres.iter().zip(&back.metres).enumerate() {
            match i {
                7 | 8 => assert!(b.is_nan(), "{i}: {b}"),
                9 => assert_eq!(b, 65.535),
                _ => assert!((a - b).abs() <= 0.0005 + 1e-6, "{i}: {a} vs {b}"),
            }
        }
        // Sizes the decoder refuses are refused here too.
        let small = DepthImage {
            width: 10,
            height: 10,
            metres: vec![0.5; 100],
        };
        assert!(matches!(
            super::encode(&small),
            Err(FrameError::TooSmall { .. })
        ));
    }

    #[test]
    fn eight_bit_small_empty_and_truncated_pngs_are_refused() {
        let grey8 = image::GrayImage::from_pixel(224, 224, image::Luma([100]));
        let mut out = std::io::Cursor::new(Vec::new());
        grey8.write_to(&mut out, image::ImageFormat::Png).unwrap();
        let err = DepthImage::from_png16_bytes(out.get_ref()).unwrap_err();
        assert!(matches!(err, FrameError::UnsupportedFormat { .. }));
        assert!(err.to_string().contains("8-bit PNG"), "{err}");

        assert!(matches!(
            DepthImage::from_png16_bytes(&encode_mm(2, 2, |_, _| 500)),
            Err(FrameError::TooSmall {
                width: 2,
                height: 2
            })
        ));
        assert!(matches!(
            DepthImage::from_png16_bytes(&encode_mm(224, 230, |_, _| 0)),
            Err(FrameError::AllInvalid)
        ));

        let bytes = encode_mm(224, 224, |x, y| (x * 7 + y * 13) as u16 + 1);
        for cut in [bytes.len() - 20, bytes.len() / 2, 40, 9] {
            let err = DepthImage::from_bytes(&bytes[..cut]).unwrap_err();
            assert!(
                matches!(err, FrameError::Truncated { .. }),
                "cut {cut}: {err}"
            );
        }
    }

    #[test]
    fn huge_header_dimensions_are_refused_before_allocating() {
        // IHDR of a 100000x100000 16-bit grey PNG (CRC deliberately left wrong:
        // the size check must come first or the error must still be typed).
        let mut bytes = encode_mm(224, 224, |_, _| 500);
        bytes[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        bytes[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let err = DepthImage::from_png16_bytes(&bytes).unwrap_err();
        assert!(
            matches!(
                err,
                FrameError::TooLarge { .. } | FrameError::Malformed { .. }
            ),
            "{err}"
        );
    }
}
