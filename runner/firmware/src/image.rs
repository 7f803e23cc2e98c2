//! The model blob and the frame, where the flasher wrote them, and the size
//! of the linked image.
//!
//! Both images start with a 64-byte header: a 4-byte magic, then
//! little-endian u32 fields; the payload follows at offset 64.
//!
//! | image | magic | fields after the magic | payload |
//! |---|---|---|---|
//! | blob  | `TFGB` | payload bytes | the `.tfg` blob |
//! | frame | `TFGF` | version 1, crop top, crop left, f32 count | the prepared input, f32 |
//! | frame | `TFGF` | version 2, crop top, crop left, width, height | the depth frame in metres, f32 (NaN for holes) |

/// Bytes of each image's header.
const HEADER: usize = 64;

extern "C" {
    static _blob_start: u8;
    static _blob_end: u8;
    static _frame_start: u8;
    static _frame_end: u8;
    static _flash_start: u8;
    static _ram_start: u8;
    static __sidata: u8;
    static __sdata: u8;
    static __edata: u8;
    static __sheap: u8;
}

/// Why an image could not be used.
#[derive(Clone, Copy, Debug)]
pub enum ImageError {
    /// No header with this magic at the region's start.
    Missing(&'static str),
    /// The header claims more bytes than the region holds.
    TooLong(&'static str),
    /// A frame image of another version.
    Version(u32),
    /// A depth frame whose size does not fit the address space.
    Size,
}

impl core::fmt::Display for ImageError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Missing(what) => write!(f, "no {what} image loaded at its address"),
            Self::TooLong(what) => write!(f, "the {what} image is larger than its region"),
            Self::Version(v) => write!(f, "frame image version {v}, expected 1 or 2"),
            Self::Size => f.write_str("the depth frame's width x height overflows"),
        }
    }
}

/// The bytes of a linker region.
fn region(start: &'static u8, end: &'static u8) -> &'static [u8] {
    let (s, e) = (start as *const u8, end as *const u8);
    // SAFETY: memory.x reserves start..end for this image alone (nothing is
    // linked there) and the flasher wrote it before reset; the program never
    // writes it, so a shared slice for the program's lifetime is sound.
    unsafe { core::slice::from_raw_parts(s, e as usize - s as usize) }
}

fn field(bytes: &[u8], index: usize) -> u32 {
    let at = 4 + 4 * index;
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

/// `bytes` if it starts with a header of `magic`.
fn with_header(
    bytes: &'static [u8],
    magic: &[u8; 4],
    what: &'static str,
) -> Result<&'static [u8], ImageError> {
    if bytes.len() < HEADER || &bytes[..4] != magic {
        return Err(ImageError::Missing(what));
    }
    Ok(bytes)
}

/// The `len` payload bytes after the header of `image` (checked by [`with_header`]).
fn payload(
    image: &'static [u8],
    len: usize,
    what: &'static str,
) -> Result<&'static [u8], ImageError> {
    image
        .get(HEADER..)
        .and_then(|p| p.get(..len))
        .ok_or(ImageError::TooLong(what))
}

/// The model blob in flash (64-byte aligned).
pub fn blob() -> Result<&'static [u8], ImageError> {
    // SAFETY: linker symbols; only their addresses are taken.
    let region = region(unsafe { &_blob_start }, unsafe { &_blob_end });
    let image = with_header(region, b"TFGB", "model")?;
    payload(image, field(image, 0) as usize, "model")
}

/// What the frame buffer holds.
pub enum Pixels {
    /// The network input, prepared by the host: `C_in x 224 x 224` values.
    Prepared(&'static [f32]),
    /// The depth frame itself, `width x height` depths in metres (NaN, zero
    /// or infinite for holes), for the device to crop and prepare.
    Depth {
        /// Depths, row-major.
        metres: &'static [f32],
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
    },
}

/// A frame and the corner of the 224x224 crop the grasps are reported in.
pub struct Frame {
    /// The crop window's top row in the frame.
    pub top: u32,
    /// The crop window's left column in the frame.
    pub left: u32,
    /// The frame's values.
    pub pixels: Pixels,
}

/// The frame in the frame buffer.
pub fn frame() -> Result<Frame, ImageError> {
    // SAFETY: linker symbols; only their addresses are taken.
    let region = region(unsafe { &_frame_start }, unsafe { &_frame_end });
    let image = with_header(region, b"TFGF", "frame")?;
    let (top, left) = (field(image, 1), field(image, 2));
    let pixels = match field(image, 0) {
        1 => {
            let count = field(image, 3) as usize;
            let data = payload(image, count.saturating_mul(4), "frame")?;
            Pixels::Prepared(bytemuck_f32(data))
        }
        2 => {
            let (width, height) = (field(image, 3) as usize, field(image, 4) as usize);
            let len = width
                .checked_mul(height)
                .and_then(|n| n.checked_mul(4))
                .ok_or(ImageError::Size)?;
            let data = payload(image, len, "frame")?;
            Pixels::Depth {
                metres: bytemuck_f32(data),
                width,
                height,
            }
        }
        version => return Err(ImageError::Version(version)),
    };
    Ok(Frame { top, left, pixels })
}

/// `data` (4-byte aligned: the region starts 64-byte aligned and the payload
/// at 64) as f32 values.
fn bytemuck_f32(data: &'static [u8]) -> &'static [f32] {
    assert!(data.as_ptr().align_offset(4) == 0);
    // SAFETY: aligned (checked above), length a multiple of 4 by construction
    // in `frame` (4 x a count), and every bit pattern is a valid f32.
    unsafe { core::slice::from_raw_parts(data.as_ptr().cast(), data.len() / 4) }
}

/// Flash the linked image occupies: code and constants up to the initial
/// values of `.data`, which the reset handler copies from flash.
pub fn flash_image_bytes() -> usize {
    // SAFETY: linker symbols; only their addresses are taken.
    unsafe {
        let start = &_flash_start as *const u8 as usize;
        let data_load = &__sidata as *const u8 as usize;
        let data = (&__edata as *const u8 as usize) - (&__sdata as *const u8 as usize);
        data_load + data - start
    }
}

/// RAM the linked image reserves statically: `.data`, `.bss` (the arena
/// among it) and `.uninit`, up to the start of the unused space the stack
/// grows into.
pub fn static_ram_bytes() -> usize {
    // SAFETY: linker symbols; only their addresses are taken.
    unsafe { (&__sheap as *const u8 as usize) - (&_ram_start as *const u8 as usize) }
}
