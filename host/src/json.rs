//! The fields a grasp has in the tools' JSON output, so that `tfgrasp detect --json`,
//! `tfgrasp firmware-report` and `tfgrasp-quantize eval --json` name them alike.

use serde::Serialize;
use tfgrasp_core::Grasp;

/// A [`Grasp`] as the tools print it (`width` is [`Grasp::jaw`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct GraspJson {
    /// Centre row, pixels.
    pub row: f32,
    /// Centre column, pixels.
    pub col: f32,
    /// Angle of the closing line, radians.
    pub angle: f32,
    /// Opening along the closing line, pixels.
    pub length: f32,
    /// Jaw size across the closing line, pixels.
    pub width: f32,
    /// Blurred quality at the centre.
    pub quality: f32,
}

impl From<&Grasp> for GraspJson {
    fn from(g: &Grasp) -> Self {
        Self {
            row: g.row,
            col: g.col,
            angle: g.angle,
            length: g.length,
            width: g.jaw,
            quality: g.quality,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_field_comes_from_its_own_grasp_field() {
        let g = Grasp {
            row: 1.0,
            col: 2.0,
            angle: 0.5,
            length: 30.0,
            jaw: 15.0,
            quality: 0.9,
        };
        let j = GraspJson::from(&g);
        assert_eq!(
            [j.row, j.col, j.angle, j.length, j.width, j.quality],
            [1.0, 2.0, 0.5, 30.0, 15.0, 0.9]
        );
    }
}
