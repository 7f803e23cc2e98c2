//! Colour frames (PNG or TIFF through the `image` crate), reduced to RGB8.

use std::io::Cursor;

use image::{DynamicImage, ImageDecoder, ImageReader};

use super::{image_error, FrameError, RgbImage, MAX_PIXELS, MAX_SIDE};

/// Decodes any colour or grey PNG/TIFF the `image` crate reads into RGB8.
pub(super) fn decode(bytes: &[u8]) -> Result<RgbImage, FrameError> {
    let mut reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| FrameError::Malformed {
            detail: e.to_string(),
        })?;
    if reader.format().is_none() {
        return Err(FrameError::UnsupportedFormat {
            detail: "the RGB frame is not a PNG or a TIFF".into(),
        });
    }
    reader.limits(image::Limits::default());
    let decoder = reader.into_decoder().map_err(|e| image_error(e, 0, 0))?;
    let (w, h) = decoder.dimensions();
    let (width, height) = (w as usize, h as usize);
    if width > MAX_SIDE || height > MAX_SIDE || width * height > MAX_PIXELS {
        return Err(FrameError::TooLarge { width, height });
    }
    let image = DynamicImage::from_decoder(decoder).map_err(|e| image_error(e, width, height))?;
    Ok(RgbImage {
        width,
        height,
        data: image.into_rgb8().into_raw(),
    })
}

#[cfg(test)]
mod tests {
    use super::super::test_util::scratch_path;
    use super::super::{load_rgb, FrameError, RgbImage};

    #[test]
    fn round_trips_rgb_and_rgba_pngs() {
        let rgb = image::RgbImage::from_fn(300, 226, |x, y| image::Rgb([x as u8, y as u8, 77]));
        let path = scratch_path("rgb.png");
        rgb.save(&path).unwrap();
        let img = load_rgb(&path).unwrap();
        std::fs::remove_file(&path).ok();
        assert_eq!((img.width, img.height), (300, 226));
        assert_eq!(img.data, rgb.into_raw());
        assert_eq!(img.get(5, 9), Some([9, 5, 77]));

        let rgba = image::RgbaImage::from_pixel(3, 2, image::Rgba([1, 2, 3, 4]));
        let mut out = std::io::Cursor::new(Vec::new());
        rgba.write_to(&mut out, image::ImageFormat::Png).unwrap();
        let img = RgbImage::from_bytes(out.get_ref()).unwrap();
        assert_eq!(img.data, [1, 2, 3].repeat(6));
    }

    #[test]
    fn garbage_and_truncated_rgb_are_refused() {
        assert!(matches!(
            RgbImage::from_bytes(b"hello"),
            Err(FrameError::UnsupportedFormat { .. })
        ));
        let rgb = image::RgbImage::from_fn(64, 64, |x, y| image::Rgb([x as u8, y as u8, 0]));
        let mut out = std::io::Cursor::new(Vec::new());
        rgb.write_to(&mut out, image::ImageFormat::Png).unwrap();
        let bytes = out.into_inner();
        let err = RgbImage::from_bytes(&bytes[..bytes.len() / 2]).unwrap_err();
        assert!(matches!(err, FrameError::Truncated { .. }), "{err}");
    }
}
