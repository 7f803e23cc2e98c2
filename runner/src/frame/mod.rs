//! Depth and RGB frame decoders.
//!
//! Three depth formats are read, each into a [`DepthImage`] in metres:
//!
//! * **f32 TIFF** ([`tiff`]): single-channel 32-bit (or 64-bit) float, metres,
//!   uncompressed, LZW or Deflate — the Cornell `pcdXXXXd.tiff` and Jacquard
//!   `*_perfect_depth.tiff` frames.
//! * **16-bit PNG** ([`png16`]): single-channel millimetres, 0 meaning "no
//!   reading" — the RealSense convention.
//! * **Cornell point-cloud text** ([`pcd`]): the `pcdXXXX.txt` files, projected
//!   onto the 640x480 sensor grid by point index.
//!
//! Every decoder checks the header dimensions against [`MAX_SIDE`] and
//! [`MAX_PIXELS`] before allocating, and never panics on any input. A
//! [`DepthImage`] returned by them is at least [`MIN_SIDE`] pixels a side and
//! holds at least one valid depth; every missing reading (NaN, infinite, zero or
//! negative in the file) is stored as NaN, for the core's hole filling.
//!
//! Errors other than [`FrameError::Unreadable`] do not name the file: callers
//! that decode several frames prefix the path themselves.

pub mod pcd;
pub mod png16;
mod rgb;
pub mod tiff;

use std::fmt;
use std::io;
use std::path::{Path, PathBuf};

/// Smallest accepted frame side: the network input (224 pixels).
pub const MIN_SIDE: usize = tfgrasp_core::config::IMAGE_SIZE;
/// Largest accepted frame side, in pixels.
pub const MAX_SIDE: usize = 16384;
/// Largest accepted frame area, in pixels (2^26: 256 MiB of f32 depth).
pub const MAX_PIXELS: usize = 1 << 26;
/// Largest file [`load_depth`] and [`load_rgb`] will read, in bytes (1 GiB).
pub const MAX_FILE_BYTES: u64 = 1 << 30;

/// A depth frame in metres.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major depths in metres, `width * height` of them; NaN for missing.
    pub metres: Vec<f32>,
}

impl DepthImage {
    /// Decodes a depth frame of any supported format, recognised by content
    /// (TIFF and PNG signatures; anything textual is read as Cornell point-cloud
    /// text).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, FrameError> {
        match DepthFormat::detect(bytes)? {
            DepthFormat::Tiff => Self::from_tiff_bytes(bytes),
            DepthFormat::Png16 => Self::from_png16_bytes(bytes),
            DepthFormat::CornellPcd => Self::from_pcd_bytes(bytes),
        }
    }

    /// Decodes a single-channel float TIFF in metres.
    pub fn from_tiff_bytes(bytes: &[u8]) -> Result<Self, FrameError> {
        tiff::decode(bytes)
    }

    /// Decodes a single-channel 16-bit PNG in millimetres (0 = missing).
    pub fn from_png16_bytes(bytes: &[u8]) -> Result<Self, FrameError> {
        png16::decode(bytes)
    }

    /// Encodes the frame as a single-channel 16-bit PNG in millimetres, 0 for
    /// missing depths (what [`from_png16_bytes`](Self::from_png16_bytes) reads).
    pub fn to_png16_bytes(&self) -> Result<Vec<u8>, FrameError> {
        png16::encode(self)
    }

    /// Decodes Cornell point-cloud text (`pcdXXXX.txt`) into a 640x480 frame.
    pub fn from_pcd_bytes(bytes: &[u8]) -> Result<Self, FrameError> {
        pcd::decode(bytes)
    }

    /// The depth at `(row, col)` in metres (NaN if missing), or `None` outside
    /// the frame.
    pub fn get(&self, row: usize, col: usize) -> Option<f32> {
        if row >= self.height || col >= self.width {
            return None;
        }
        self.metres.get(row * self.width + col).copied()
    }

    /// Number of pixels holding a valid (finite, positive) depth.
    pub fn valid_pixels(&self) -> usize {
        self.metres.iter().filter(|d| is_valid_depth(**d)).count()
    }

    /// The median of the valid (finite, positive) depths in the `(2r+1)²` window
    /// around `(col, row)`, widening the window (r = 2, 5, 10) until one is found;
    /// `None` if none is, or for non-finite coordinates.
    pub fn robust_depth(&self, col: f64, row: f64) -> Option<f64> {
        if !(col.is_finite() && row.is_finite()) {
            return None;
        }
        let (c, r) = (col.round() as i64, row.round() as i64);
        let mut v: Vec<f32> = Vec::new();
        for radius in [2i64, 5, 10] {
            v.clear();
            for rr in r.saturating_sub(radius)..=r.saturating_add(radius) {
                for cc in c.saturating_sub(radius)..=c.saturating_add(radius) {
                    let (Ok(rr), Ok(cc)) = (usize::try_from(rr), usize::try_from(cc)) else {
                        continue;
                    };
                    if let Some(d) = self.get(rr, cc).filter(|d| is_valid_depth(*d)) {
                        v.push(d);
                    }
                }
            }
            if !v.is_empty() {
                let mid = v.len() / 2;
                return Some(f64::from(*v.select_nth_unstable_by(mid, f32::total_cmp).1));
            }
        }
        None
    }

    /// Checks the decoded samples and normalises every missing reading to NaN.
    fn finish(width: usize, height: usize, mut metres: Vec<f32>) -> Result<Self, FrameError> {
        if metres.len() != width * height {
            return Err(FrameError::Truncated {
                detail: format!(
                    "{} samples decoded for a {width}x{height} frame",
                    metres.len()
                ),
            });
        }
        let mut any_valid = false;
        for d in &mut metres {
            if is_valid_depth(*d) {
                any_valid = true;
            } else {
                *d = f32::NAN;
            }
        }
        if !any_valid {
            return Err(FrameError::AllInvalid);
        }
        Ok(Self {
            width,
            height,
            metres,
        })
    }
}

/// A colour frame, 8 bits per channel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major interleaved RGB8, `width * height * 3` bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// A black image. Sizes are not limited here: callers pass frame sizes
    /// already checked by a decoder.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0; width * height * 3],
        }
    }

    /// Decodes a colour frame (8 or 16-bit grey, grey-alpha, RGB or RGBA PNG or
    /// TIFF; alpha is dropped, 16-bit samples are reduced to 8).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, FrameError> {
        rgb::decode(bytes)
    }

    /// Checks that this colour frame has the depth frame's size.
    pub fn check_matches(&self, depth: &DepthImage) -> Result<(), FrameError> {
        if (self.width, self.height) == (depth.width, depth.height) {
            Ok(())
        } else {
            Err(FrameError::SizeMismatch {
                rgb_width: self.width,
                rgb_height: self.height,
                depth_width: depth.width,
                depth_height: depth.height,
            })
        }
    }

    /// The colour at `(row, col)`, or `None` outside the image.
    pub fn get(&self, row: usize, col: usize) -> Option<[u8; 3]> {
        if row >= self.height || col >= self.width {
            return None;
        }
        let i = (row * self.width + col) * 3;
        let px = self.data.get(i..i + 3)?;
        Some([px[0], px[1], px[2]])
    }
}

/// The depth file formats [`DepthImage::from_bytes`] recognises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DepthFormat {
    /// Float TIFF in metres.
    Tiff,
    /// 16-bit PNG in millimetres.
    Png16,
    /// Cornell point-cloud text.
    CornellPcd,
}

const PNG_SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
const TIFF_SIGNATURES: [&[u8]; 4] = [b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"];

impl DepthFormat {
    /// Recognises a depth file by its first bytes.
    pub fn detect(bytes: &[u8]) -> Result<Self, FrameError> {
        if bytes.is_empty() {
            return Err(FrameError::Truncated {
                detail: "the file is empty".into(),
            });
        }
        let is_prefix_of = |sig: &[u8]| bytes.len() < sig.len() && sig.starts_with(bytes);
        if bytes.starts_with(PNG_SIGNATURE) {
            return Ok(Self::Png16);
        }
        if TIFF_SIGNATURES.iter().any(|sig| bytes.starts_with(sig)) {
            return Ok(Self::Tiff);
        }
        if is_prefix_of(PNG_SIGNATURE) || TIFF_SIGNATURES.iter().any(|s| is_prefix_of(s)) {
            return Err(FrameError::Truncated {
                detail: format!("only {} bytes of an image signature", bytes.len()),
            });
        }
        let head = &bytes[..bytes.len().min(512)];
        let textual = head
            .iter()
            .all(|&b| b.is_ascii_graphic() || b.is_ascii_whitespace());
        if textual {
            Ok(Self::CornellPcd)
        } else {
            Err(FrameError::UnsupportedFormat {
                detail: "not a TIFF, a PNG or Cornell point-cloud text".into(),
            })
        }
    }
}

/// Why a frame could not be used.
#[derive(Debug)]
pub enum FrameError {
    /// The file could not be opened or read.
    Unreadable {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        source: io::Error,
    },
    /// The file is larger than [`MAX_FILE_BYTES`].
    FileTooLarge {
        /// Its size in bytes.
        bytes: u64,
    },
    /// The data ends before the frame does.
    Truncated {
        /// What was missing.
        detail: String,
    },
    /// The data is damaged or inconsistent (bad compression stream, bad
    /// point line, ...).
    Malformed {
        /// What is wrong.
        detail: String,
    },
    /// A valid file of a kind this runner does not take as a frame (8-bit depth
    /// PNG, RGB TIFF as depth, binary PCD, ...).
    UnsupportedFormat {
        /// What the file is and what was expected.
        detail: String,
    },
    /// A side is shorter than [`MIN_SIDE`].
    TooSmall {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// A side exceeds [`MAX_SIDE`] or the area exceeds [`MAX_PIXELS`].
    TooLarge {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
    /// No pixel holds a finite, positive depth.
    AllInvalid,
    /// The RGB frame's size differs from the depth frame's.
    SizeMismatch {
        /// RGB columns.
        rgb_width: usize,
        /// RGB rows.
        rgb_height: usize,
        /// Depth columns.
        depth_width: usize,
        /// Depth rows.
        depth_height: usize,
    },
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Unreadable { path, source } => {
                write!(f, "cannot read {}: {source}", path.display())
            }
            Self::FileTooLarge { bytes } => write!(
                f,
                "the file is {bytes} bytes; files above {MAX_FILE_BYTES} bytes are refused"
            ),
            Self::Truncated { detail } => write!(f, "truncated frame: {detail}"),
            Self::Malformed { detail } => write!(f, "corrupt frame: {detail}"),
            Self::UnsupportedFormat { detail } => write!(f, "unsupported frame: {detail}"),
            Self::TooSmall { width, height } => write!(
                f,
                "the frame is {width}x{height}; both sides must be at least {MIN_SIDE} pixels \
                 (the network input)"
            ),
            Self::TooLarge { width, height } => write!(
                f,
                "the frame is {width}x{height}; frames above {MAX_SIDE} pixels a side or \
                 {MAX_PIXELS} pixels in all are refused"
            ),
            Self::AllInvalid => write!(
                f,
                "the frame has no valid depth (every pixel is missing, NaN, zero or negative)"
            ),
            Self::SizeMismatch {
                rgb_width,
                rgb_height,
                depth_width,
                depth_height,
            } => write!(
                f,
                "the RGB frame is {rgb_width}x{rgb_height} but the depth frame is \
                 {depth_width}x{depth_height}"
            ),
        }
    }
}

impl std::error::Error for FrameError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Unreadable { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// Reads and decodes a depth frame, recognising the format by content.
pub fn load_depth(path: &Path) -> Result<DepthImage, FrameError> {
    DepthImage::from_bytes(&read_file(path)?)
}

/// Reads and decodes a colour frame.
pub fn load_rgb(path: &Path) -> Result<RgbImage, FrameError> {
    RgbImage::from_bytes(&read_file(path)?)
}

/// Reads a whole file, refusing files above [`MAX_FILE_BYTES`].
fn read_file(path: &Path) -> Result<Vec<u8>, FrameError> {
    use std::io::Read;
    let unreadable = |source| FrameError::Unreadable {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(unreadable)?;
    let mut bytes = Vec::new();
    // One byte past the limit tells an over-long file (or a device) apart.
    file.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(unreadable)?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(FrameError::FileTooLarge {
            bytes: bytes.len() as u64,
        });
    }
    Ok(bytes)
}

/// A depth reading the network can use.
pub(crate) fn is_valid_depth(d: f32) -> bool {
    d.is_finite() && d > 0.0
}

/// Checks header dimensions: too large first (before anything is allocated),
/// then too small.
fn check_dimensions(width: u64, height: u64) -> Result<(usize, usize), FrameError> {
    let clamp = |v: u64| usize::try_from(v).unwrap_or(usize::MAX);
    let (w, h) = (clamp(width), clamp(height));
    let too_large = w > MAX_SIDE || h > MAX_SIDE || w.saturating_mul(h) > MAX_PIXELS;
    if too_large {
        return Err(FrameError::TooLarge {
            width: w,
            height: h,
        });
    }
    if w < MIN_SIDE || h < MIN_SIDE {
        return Err(FrameError::TooSmall {
            width: w,
            height: h,
        });
    }
    Ok((w, h))
}

/// Maps an `image` crate error (PNG or TIFF colour decoding) to a frame error.
fn image_error(err: image::ImageError, width: usize, height: usize) -> FrameError {
    use image::ImageError as E;
    match err {
        E::IoError(e) if e.kind() == io::ErrorKind::UnexpectedEof => FrameError::Truncated {
            detail: format!("the image data ends early ({e})"),
        },
        E::Unsupported(e) => FrameError::UnsupportedFormat {
            detail: e.to_string(),
        },
        E::Limits(_) => FrameError::TooLarge { width, height },
        other => FrameError::Malformed {
            detail: other.to_string(),
        },
    }
}

#[cfg(test)]
pub(crate) mod test_util {
    //! Helpers shared by the decoder tests.
    use std::path::PathBuf;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// A fresh scratch path in the system temp dir (no dev-dependency needed).
    pub fn scratch_path(name: &str) -> PathBuf {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("tfgrasp-frame-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        dir.join(format!("{n}-{name}"))
    }

    /// A smooth synthetic depth frame in metres with a hole every 37 pixels.
    pub fn synthetic_depth(width: usize, height: usize) -> Vec<f32> {
        (0..width * height)
            .map(|i| {
                if i % 37 == 5 {
                    f32::NAN
                } else {
                    0.5 + 0.3 * ((i % width) as f32 / width as f32) + 0.001 * (i / width) as f32
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_formats_by_signature() {
        assert_eq!(
            DepthFormat::detect(b"\x89PNG\r\n\x1a\nrest").unwrap(),
            DepthFormat::Png16
        );
        assert_eq!(
            DepthFormat::detect(b"II*\0....").unwrap(),
            DepthFormat::Tiff
        );
        assert_eq!(
            DepthFormat::detect(b"MM\0*....").unwrap(),
            DepthFormat::Tiff
        );
        assert_eq!(
            DepthFormat::detect(b"# .PCD v.7 - Point Cloud Data\n").unwrap(),
            DepthFormat::CornellPcd
        );
        assert!(matches!(
            DepthFormat::detect(b""),
            Err(FrameError::Truncated { .. })
        ));
        assert!(matches!(
            DepthFormat::detect(b"\x89PN"),
            Err(FrameError::Truncated { .. })
        ));
        assert!(matches!(
            DepthFormat::detect(b"\xff\xd8\xff\xe0 jpeg"),
            Err(FrameError::UnsupportedFormat { .. })
        ));
    }

    #[test]
    fn dimension_checks_order_too_large_before_too_small() {
        assert!(check_dimensions(224, 224).is_ok());
        assert!(matches!(
            check_dimensions(223, 480),
            Err(FrameError::TooSmall {
                width: 223,
                height: 480
            })
        ));
        assert!(matches!(
            check_dimensions(16385, 1),
            Err(FrameError::TooLarge { .. })
        ));
        assert!(matches!(
            check_dimensions(16384, 16384),
            Err(FrameError::TooLarge { .. })
        ));
        assert!(matches!(
            check_dimensions(u64::MAX, u64::MAX),
            Err(FrameError::TooLarge { .. })
        ));
    }

    #[test]
    fn finish_normalises_missing_and_rejects_all_invalid() {
        let img = DepthImage::finish(2, 1, vec![0.0, 0.7]).unwrap();
        assert!(img.metres[0].is_nan());
        assert_eq!(img.metres[1], 0.7);
        assert_eq!(img.valid_pixels(), 1);
        assert!(matches!(
            DepthImage::finish(3, 1, vec![f32::NAN, -1.0, f32::INFINITY]),
            Err(FrameError::AllInvalid)
        ));
    }

    #[test]
    fn robust_depth_widens_the_window_over_holes() {
        let mut metres = vec![f32::NAN; 40 * 40];
        // Three valid depths 4 pixels from (20, 20): outside the 5x5 window, inside 11x11.
        for (i, d) in [(16usize, 0.5f32), (17, 0.9), (18, 0.7)] {
            metres[24 * 40 + i] = d;
        }
        let depth = DepthImage {
            width: 40,
            height: 40,
            metres,
        };
        assert_eq!(depth.robust_depth(20.0, 20.0), Some(f64::from(0.7f32)));
        // From a corner, the window is clipped to the frame and finds nothing.
        assert_eq!(depth.robust_depth(0.0, 0.0), None);
        assert_eq!(depth.robust_depth(-1.0e30, 3.0), None);
        assert_eq!(depth.robust_depth(f64::NAN, 3.0), None);
    }

    #[test]
    fn unreadable_file_names_the_path() {
        let path = Path::new("/nonexistent/tfgrasp/frame.tiff");
        let err = load_depth(path).unwrap_err();
        assert!(matches!(err, FrameError::Unreadable { .. }));
        assert!(err.to_string().contains("/nonexistent/tfgrasp/frame.tiff"));
        assert!(matches!(load_rgb(path), Err(FrameError::Unreadable { .. })));
    }

    #[test]
    fn rgb_size_mismatch_is_reported() {
        let depth = DepthImage {
            width: 640,
            height: 480,
            metres: vec![0.6; 640 * 480],
        };
        assert!(RgbImage::new(640, 480).check_matches(&depth).is_ok());
        let err = RgbImage::new(320, 240).check_matches(&depth).unwrap_err();
        assert!(matches!(err, FrameError::SizeMismatch { .. }));
        assert_eq!(
            err.to_string(),
            "the RGB frame is 320x240 but the depth frame is 640x480"
        );
    }
}
