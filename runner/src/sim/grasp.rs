//! Grasps in the robot base frame, and the step from a detection in frame
//! pixels ([`PixelGrasp`]) to one (what a robot would execute for it).

use serde::{Deserialize, Serialize};

use super::geom::{normalize, Mat4, Vec3};
use super::render::pixel_to_base;
use super::DepthImage;
use crate::camera::{Intrinsics, PixelGrasp};

/// A top-down parallel-jaw grasp in the robot base frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspPose {
    /// Point between the fingertips' pads at the grasp height (m).
    pub centre_m: Vec3,
    /// Unit direction the jaws close along (horizontal).
    pub closing_dir: Vec3,
    /// Unit approach direction, hand towards fingertips (down, `[0, 0, -1]`).
    pub approach: Vec3,
    /// Commanded jaw opening (m), before the scorer's clearance margin.
    pub opening_m: f64,
}

/// How far below the observed surface the grasp line is placed (m), at most.
pub const DESCENT_M: f64 = 0.02;
/// Clearance kept between the grasp line and the surroundings' surface (m):
/// the fingertips reach 5 mm below the grasp line, plus 3 mm.
pub const TIP_CLEARANCE_M: f64 = 0.008;

/// Plans the executed grasp for a detection in the frame `depth` (same size as
/// the intrinsics), seen by a camera at `camera` (base → optical frame).
///
/// * Surface depth: [`DepthImage::robust_depth`] at the centre pixel (median of a 5x5
///   window, widened over holes).
/// * Grasp height: the deprojected surface point lowered by
///   `clamp(d_out - d_centre - TIP_CLEARANCE_M, 0, DESCENT_M)`, where `d_out`
///   is the farther of the robust depths just beyond the two jaw ends
///   (1.2 × half the length + 3 px from the centre), i.e. the supporting
///   surface; without it the full [`DESCENT_M`] is used.
/// * Closing direction: the image closing line lifted into the camera frame
///   ([`Intrinsics::grasp_in_camera`]), rotated into the base frame and
///   projected onto the horizontal; the approach is straight down.
/// * Opening: `length_px * d_centre / fx`.
///
/// `None` if the detection is not finite, lies outside the image, or no
/// valid depth is near its centre.
pub fn grasp_from_pixels(
    g: &PixelGrasp,
    depth: &DepthImage,
    k: &Intrinsics,
    camera: &Mat4,
) -> Option<GraspPose> {
    let (row, col, angle, length) = (g.row as f64, g.col as f64, g.angle as f64, g.length as f64);
    if ![row, col, angle, length].iter().all(|v| v.is_finite()) || length < 0.0 {
        return None;
    }
    if col < -0.5 || row < -0.5 || col > depth.width as f64 - 0.5 || row > depth.height as f64 - 0.5
    {
        return None;
    }
    let d_centre = depth.robust_depth(col, row)?;
    let cam = k.grasp_in_camera(row, col, angle, length, d_centre);
    let reach = 1.2 * length / 2.0 + 3.0;
    let (dc, dr) = (angle.cos() * reach, -angle.sin() * reach);
    let outside = [
        depth.robust_depth(col + dc, row + dr),
        depth.robust_depth(col - dc, row - dr),
    ];
    let d_out = outside.iter().flatten().copied().fold(f64::NAN, f64::max);
    let descent = if d_out.is_finite() {
        (d_out - d_centre - TIP_CLEARANCE_M).clamp(0.0, DESCENT_M)
    } else {
        DESCENT_M
    };
    let surface = pixel_to_base(k, camera, col, row, d_centre);
    let dir = camera.vector(cam.closing_dir());
    let closing_dir = normalize([dir[0], dir[1], 0.0])?;
    Some(GraspPose {
        centre_m: [surface[0], surface[1], surface[2] - descent],
        closing_dir,
        approach: [0.0, 0.0, -1.0],
        opening_m: cam.opening_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn down_camera(height: f64) -> Mat4 {
        Mat4::from_axes(
            [1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, -1.0],
            [0.0, 0.0, height],
        )
    }

    #[test]
    fn lifts_a_grasp_on_a_step() {
        let k = crate::sim::fixtures::SMALL;
        // Table at depth 0.5, a 5 cm high block (depth 0.45) in the middle columns.
        let depth = crate::sim::fixtures::block(40..60, |row, col| (row + col) % 7 == 0);
        let g = PixelGrasp {
            row: 50.0,
            col: 50.0,
            angle: 0.0,
            length: 30.0,
            quality: 1.0,
        };
        let p = grasp_from_pixels(&g, &depth, &k, &down_camera(0.5)).unwrap();
        assert!(
            (p.centre_m[2] - (0.05 - DESCENT_M)).abs() < 1e-6,
            "{:?}",
            p.centre_m
        );
        assert!((p.opening_m - 30.0 * 0.45 / 100.0).abs() < 1e-6);
        // angle 0: image +col = camera +x = base +x.
        assert!((p.closing_dir[0].abs() - 1.0).abs() < 1e-9);
        // angle +90°: up the image = camera -y = base +y.
        let g = PixelGrasp {
            angle: std::f32::consts::FRAC_PI_2,
            ..g
        };
        let p = grasp_from_pixels(&g, &depth, &k, &down_camera(0.5)).unwrap();
        assert!((p.closing_dir[1] - 1.0).abs() < 1e-6, "{:?}", p.closing_dir);
        // Bad input.
        let bad = PixelGrasp { row: f32::NAN, ..g };
        assert!(grasp_from_pixels(&bad, &depth, &k, &down_camera(0.5)).is_none());
        let outside = PixelGrasp { col: 500.0, ..g };
        assert!(grasp_from_pixels(&outside, &depth, &k, &down_camera(0.5)).is_none());
    }
}
