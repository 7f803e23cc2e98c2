//! Grasps in the 224x224 network frame.

/// A detected or annotated grasp in network pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Grasp {
    /// Centre row (pixels, image y pointing down).
    pub row: f32,
    /// Centre column (pixels).
    pub col: f32,
    /// Angle of the jaws' closing line in radians, in (-pi/2, pi/2].
    pub angle: f32,
    /// Gripper opening along the closing line, in pixels.
    pub length: f32,
    /// Jaw size across the closing line, in pixels (the reference uses length / 2).
    pub jaw: f32,
    /// Blurred quality at the centre.
    pub quality: f32,
}

/// A point `(row, col)` in pixels.
pub type Point = [f32; 2];

impl Grasp {
    /// The grasp's rectangle, corner by corner, as the reference builds it: the
    /// closing line runs from `p1` to `p2` and is offset by half the jaw size
    /// on each side. Corners are `(row, col)`.
    pub fn corners(&self) -> [Point; 4] {
        let (dy, dx) = (libm::sinf(self.angle), libm::cosf(self.angle));
        let half = self.length / 2.0;
        let (r1, c1) = (self.row + half * dy, self.col - half * dx);
        let (r2, c2) = (self.row - half * dy, self.col + half * dx);
        let j = self.jaw / 2.0;
        [
            [r1 - j * dx, c1 - j * dy],
            [r2 - j * dx, c2 - j * dy],
            [r2 + j * dx, c2 + j * dy],
            [r1 + j * dx, c1 + j * dy],
        ]
    }
}
