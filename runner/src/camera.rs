//! Pinhole camera model: intrinsics, projection, and lifting an image grasp
//! into the camera's optical frame.
//!
//! # Frames and conventions
//!
//! * **Optical frame** (camera frame): x right, y down, z forward along the
//!   optical axis, metres. This is the RealSense / ROS `*_optical_frame`
//!   convention.
//! * **Pixels**: `(col, row)` = `(u, v)`, OpenCV style: integer coordinates are
//!   pixel *centres*, so pixel `(0, 0)` covers `[-0.5, 0.5]²`.
//! * **Image grasp angle** `a` (as in `tfgrasp-core`): with rows pointing down,
//!   the closing line of a grasp at `(row, col)` with length `l` runs from
//!   `(row + l/2 sin a, col - l/2 cos a)` to `(row - l/2 sin a, col + l/2 cos a)`,
//!   i.e. its direction is `(dcol, drow) = (cos a, -sin a)`. A positive angle
//!   therefore turns the line *counter-clockwise as the image is displayed*.

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics (no distortion: the D435 reports a zero-distortion
/// Brown-Conrady model for its depth and aligned streams).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point column, pixels.
    pub cx: f64,
    /// Principal point row, pixels.
    pub cy: f64,
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
}

/// A detection in full-frame (e.g. 640x480) pixels, image convention of
/// this module: closing-line direction `(dcol, drow) = (cos angle, -sin angle)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PixelGrasp {
    /// Centre row (pixels, down).
    pub row: f32,
    /// Centre column (pixels, right).
    pub col: f32,
    /// Closing-line angle (rad).
    pub angle: f32,
    /// Opening along the closing line (pixels).
    pub length: f32,
    /// Network quality; the simulator executes the highest.
    pub quality: f32,
}

/// Error for intrinsics that cannot describe a camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid camera intrinsics: {0}")]
pub struct IntrinsicsError(pub &'static str);

/// A grasp lifted into the camera's optical frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraGrasp {
    /// Grasp centre in the optical frame (metres): the deprojected centre pixel.
    pub position_m: [f64; 3],
    /// Rotation of the closing line about the optical axis, radians, in the
    /// *same sense as the image angle*: measured from the camera's +x axis
    /// towards its **-y** axis (counter-clockwise as the image is displayed).
    /// Equivalently, the closing direction is a rotation by `-yaw_rad` about
    /// +z (optical axis) applied to +x; see [`CameraGrasp::closing_dir`].
    /// With `fx == fy` this equals the image angle exactly.
    pub yaw_rad: f64,
    /// Jaw opening in metres at the grasp depth.
    pub opening_m: f64,
}

impl CameraGrasp {
    /// Unit closing direction in the optical frame: `(cos yaw, -sin yaw, 0)`.
    pub fn closing_dir(&self) -> [f64; 3] {
        [self.yaw_rad.cos(), -self.yaw_rad.sin(), 0.0]
    }
}

impl Intrinsics {
    /// Intel RealSense D435 at 640x480, depth **aligned to the colour stream**
    /// (`rs2::align` to colour), which is what grasping pipelines usually
    /// consume: fx = fy = 615, cx = 320, cy = 240 (horizontal FOV ≈ 55°).
    ///
    /// Source/assumption: typical factory calibration dumps of D435 units
    /// (`rs-enumerate-devices -c`) report fx ≈ fy ≈ 610–618 and a principal
    /// point within a few pixels of the centre for the 640x480 colour stream;
    /// we use round numbers. The *native* depth stream at 640x480 has a wider
    /// field of view, see [`Intrinsics::D435_DEPTH_640X480`].
    pub const D435_640X480: Intrinsics = Intrinsics {
        fx: 615.0,
        fy: 615.0,
        cx: 320.0,
        cy: 240.0,
        width: 640,
        height: 480,
    };

    /// Intel RealSense D435 native depth stream at 640x480 (not aligned):
    /// fx = fy ≈ 385 (HFOV ≈ 79° for the 4:3 mode; typical calibration dumps
    /// report 380–390), principal point at the centre.
    pub const D435_DEPTH_640X480: Intrinsics = Intrinsics {
        fx: 385.0,
        fy: 385.0,
        cx: 320.0,
        cy: 240.0,
        width: 640,
        height: 480,
    };

    /// Checks that the focal lengths are positive and finite, the principal
    /// point finite, and the image non-empty and at most 16384 pixels a side.
    pub fn validate(&self) -> Result<(), IntrinsicsError> {
        if !(self.fx.is_finite() && self.fx > 0.0 && self.fy.is_finite() && self.fy > 0.0) {
            return Err(IntrinsicsError("focal lengths must be positive and finite"));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err(IntrinsicsError("principal point must be finite"));
        }
        if self.width == 0 || self.height == 0 || self.width > 16384 || self.height > 16384 {
            return Err(IntrinsicsError(
                "image size must be 1..=16384 pixels a side",
            ));
        }
        Ok(())
    }

    /// Projects a point in the optical frame to continuous pixel coordinates
    /// `[col, row]`. `None` if the point is not in front of the camera
    /// (`z <= 0`) or not finite. The result may lie outside the image.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if !p.iter().all(|v| v.is_finite()) || p[2] <= 0.0 {
            return None;
        }
        Some([
            self.fx * p[0] / p[2] + self.cx,
            self.fy * p[1] / p[2] + self.cy,
        ])
    }

    /// The point in the optical frame seen at pixel `(col, row)` with depth
    /// `depth_m` (the z coordinate, as depth cameras report it, not the range
    /// along the ray).
    pub fn deproject(&self, col: f64, row: f64, depth_m: f64) -> [f64; 3] {
        [
            (col - self.cx) * depth_m / self.fx,
            (row - self.cy) * depth_m / self.fy,
            depth_m,
        ]
    }

    /// Lifts an image grasp (centre `(row, col)`, image angle `angle` in
    /// radians, opening `length_px` in pixels; see the module docs for the
    /// convention) seen at depth `depth_m` into the optical frame.
    ///
    /// The grasp is assumed to lie in the plane `z = depth_m` (fronto-parallel),
    /// where image directions map linearly to metric ones: the closing
    /// direction is `(cos a / fx, -sin a / fy, 0)` normalised and the opening is
    /// `length_px * depth_m * |(cos a / fx, sin a / fy)|`, which is
    /// `length_px * depth_m / fx` for square pixels.
    pub fn grasp_in_camera(
        &self,
        row: f64,
        col: f64,
        angle: f64,
        length_px: f64,
        depth_m: f64,
    ) -> CameraGrasp {
        let (s, c) = angle.sin_cos();
        let (mx, my) = (c / self.fx, s / self.fy); // metres per pixel per metre of depth
        let per_px = (mx * mx + my * my).sqrt();
        let yaw_rad = if self.fx == self.fy {
            angle
        } else {
            my.atan2(mx)
        };
        CameraGrasp {
            position_m: self.deproject(col, row, depth_m),
            yaw_rad,
            opening_m: length_px * depth_m * per_px,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_deproject_round_trip() {
        let k = Intrinsics::D435_640X480;
        let p = k.deproject(100.0, 400.0, 0.5);
        let uv = k.project(p).unwrap();
        assert!((uv[0] - 100.0).abs() < 1e-9 && (uv[1] - 400.0).abs() < 1e-9);
        assert!(k.project([0.0, 0.0, -1.0]).is_none());
        assert!(k.project([f64::NAN, 0.0, 1.0]).is_none());
    }

    #[test]
    fn grasp_lifts_with_documented_convention() {
        let k = Intrinsics::D435_640X480;
        // 61.5 px at 0.5 m with fx = 615 -> 5 cm.
        let g = k.grasp_in_camera(240.0, 320.0, std::f64::consts::FRAC_PI_2, 61.5, 0.5);
        assert!((g.opening_m - 0.05).abs() < 1e-12);
        assert_eq!(g.position_m, [0.0, 0.0, 0.5]);
        // angle +90°: the closing line points up the image, i.e. along -y.
        let d = g.closing_dir();
        assert!(d[0].abs() < 1e-12 && (d[1] + 1.0).abs() < 1e-12);
        // The endpoints of the image closing line deproject onto the metric line.
        let a: f64 = 0.3;
        let l = 80.0;
        let g = k.grasp_in_camera(200.0, 300.0, a, l, 0.6);
        let end = k.deproject(300.0 + l / 2.0 * a.cos(), 200.0 - l / 2.0 * a.sin(), 0.6);
        let dir = g.closing_dir();
        for i in 0..3 {
            let expect = g.position_m[i] + dir[i] * g.opening_m / 2.0;
            assert!((end[i] - expect).abs() < 1e-12);
        }
    }

    #[test]
    fn anisotropic_pixels() {
        let k = Intrinsics {
            fx: 500.0,
            fy: 250.0,
            ..Intrinsics::D435_640X480
        };
        let g = k.grasp_in_camera(240.0, 320.0, std::f64::consts::FRAC_PI_2, 50.0, 1.0);
        assert!((g.opening_m - 0.2).abs() < 1e-12);
        assert!(k.validate().is_ok());
        assert!(Intrinsics { fx: 0.0, ..k }.validate().is_err());
    }
}
