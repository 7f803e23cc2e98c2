//! Reading a fuzz input as a stream of parameters.

/// A fuzz input read front to back; once it runs out every read gives zero
/// bytes, so any input decodes to some parameters.
pub struct Bytes<'a>(pub &'a [u8]);

impl Bytes<'_> {
    /// The next byte.
    pub fn u8(&mut self) -> u8 {
        match self.0.split_first() {
            Some((&b, rest)) => {
                self.0 = rest;
                b
            }
            None => 0,
        }
    }

    /// The next two bytes, little-endian.
    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }

    /// The next eight bytes, little-endian.
    pub fn i64(&mut self) -> i64 {
        let mut b = [0u8; 8];
        b.iter_mut().for_each(|x| *x = self.u8());
        i64::from_le_bytes(b)
    }

    /// Mostly values on a grid of `scale` (0 to 251 steps); sometimes NaN,
    /// infinity, -1 or junk bits.
    pub fn f32(&mut self, scale: f32) -> f32 {
        match self.u8() {
            0 => f32::NAN,
            1 => f32::INFINITY,
            2 => -1.0,
            3 => f32::from_bits(u32::from_le_bytes([
                self.u8(),
                self.u8(),
                self.u8(),
                self.u8(),
            ])),
            v => (v - 4) as f32 * scale,
        }
    }
}
