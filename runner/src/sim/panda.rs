//! Franka Emika Panda forward kinematics and the wrist camera mount.
//!
//! Kinematics use Franka's published *modified* (Craig) Denavit-Hartenberg
//! parameters (Franka Control Interface documentation, "Robot and interface
//! specifications"): for joint i the transform from frame i-1 to frame i is
//! `RotX(alpha) * TransX(a) * RotZ(q_i) * TransZ(d)`.
//!
//! | joint  | a (m)   | d (m) | alpha  |
//! |--------|---------|-------|--------|
//! | 1      | 0       | 0.333 | 0      |
//! | 2      | 0       | 0     | -pi/2  |
//! | 3      | 0       | 0.316 | pi/2   |
//! | 4      | 0.0825  | 0     | pi/2   |
//! | 5      | -0.0825 | 0.384 | -pi/2  |
//! | 6      | 0       | 0     | pi/2   |
//! | 7      | 0.088   | 0     | pi/2   |
//! | flange | 0       | 0.107 | 0      |
//!
//! The Franka Hand is mounted on the flange rotated by -45° about z; its TCP
//! (between the fingertips) is 0.1034 m along the hand's z axis. Hand frame:
//! z = approach (out of the flange towards the fingers), y = the direction the
//! fingers move along (closing direction), x = y × z.
//!
//! Base frame: z up, x forward (away from the robot's cable side), origin at
//! the base of link 0. The table top is `Scene::table_z` in this frame
//! (0 = robot bolted onto the table top).

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use super::geom::Mat4;

/// One row of the modified DH table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DhRow {
    /// Link length `a` (m), along the previous x axis.
    pub a: f64,
    /// Link offset `d` (m), along the new z axis.
    pub d: f64,
    /// Link twist `alpha` (rad), about the previous x axis.
    pub alpha: f64,
}

/// Franka's modified DH parameters for joints 1–7.
pub const DH: [DhRow; 7] = [
    DhRow {
        a: 0.0,
        d: 0.333,
        alpha: 0.0,
    },
    DhRow {
        a: 0.0,
        d: 0.0,
        alpha: -FRAC_PI_2,
    },
    DhRow {
        a: 0.0,
        d: 0.316,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: 0.0825,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: -0.0825,
        d: 0.384,
        alpha: -FRAC_PI_2,
    },
    DhRow {
        a: 0.0,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
    DhRow {
        a: 0.088,
        d: 0.0,
        alpha: FRAC_PI_2,
    },
];

/// Flange offset along link 7's z axis (m).
pub const FLANGE_D: f64 = 0.107;
/// Rotation of the Franka Hand about the flange's z axis (rad).
pub const HAND_YAW: f64 = -FRAC_PI_4;
/// Distance from the flange to the hand's TCP along the hand's z axis (m).
pub const TCP_D: f64 = 0.1034;

/// Joint position limits (rad), from Franka's datasheet.
pub const JOINT_LIMITS: [(f64, f64); 7] = [
    (-2.8973, 2.8973),
    (-1.7628, 1.7628),
    (-2.8973, 2.8973),
    (-3.0718, -0.0698),
    (-2.8973, 2.8973),
    (-0.0175, 3.7525),
    (-2.8973, 2.8973),
];

/// Offset of the camera's optical centre in the **hand** frame (m): 5.5 cm along
/// hand x (beside the hand body, away from the robot in the ready pose) and
/// 3.5 cm along the approach axis from the flange (about mid-height of the
/// hand body), centred in y. Chosen to resemble common D435 wrist brackets.
pub const HAND_CAMERA_OFFSET: [f64; 3] = [0.055, 0.0, 0.035];

/// Joint configuration outside the Panda's limits (or not finite).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("joint {joint} = {value} rad is outside the Panda's limits [{min}, {max}]")]
pub struct JointLimitError {
    /// 1-based joint number.
    pub joint: usize,
    /// Requested value.
    pub value: f64,
    /// Lower limit.
    pub min: f64,
    /// Upper limit.
    pub max: f64,
}

/// The "ready" pose of Franka's examples and `franka_ros`:
/// `[0, -pi/4, 0, -3pi/4, 0, pi/2, pi/4]`. The hand points straight down with
/// its TCP at about (0.307, 0, 0.487) m.
pub fn ready_pose() -> [f64; 7] {
    [
        0.0,
        -FRAC_PI_4,
        0.0,
        -3.0 * FRAC_PI_4,
        0.0,
        FRAC_PI_2,
        FRAC_PI_4,
    ]
}

/// Checks every joint against [`JOINT_LIMITS`]; NaN and infinities fail.
pub fn check_joint_limits(q: &[f64; 7]) -> Result<(), JointLimitError> {
    for (i, (&v, &(min, max))) in q.iter().zip(JOINT_LIMITS.iter()).enumerate() {
        if !(v >= min && v <= max) {
            return Err(JointLimitError {
                joint: i + 1,
                value: v,
                min,
                max,
            });
        }
    }
    Ok(())
}

/// The modified-DH transform of one joint.
pub fn dh_transform(row: &DhRow, q: f64) -> Mat4 {
    Mat4::rot_x(row.alpha)
        .mul(&Mat4::translation([row.a, 0.0, 0.0]))
        .mul(&Mat4::rot_z(q))
        .mul(&Mat4::translation([0.0, 0.0, row.d]))
}

/// Base → link-7 frame (the frame after joint 7's rotation).
pub fn link7_pose(q: &[f64; 7]) -> Mat4 {
    DH.iter()
        .zip(q.iter())
        .fold(Mat4::IDENTITY, |t, (row, &qi)| {
            t.mul(&dh_transform(row, qi))
        })
}

/// Base → flange.
pub fn flange_pose(q: &[f64; 7]) -> Mat4 {
    link7_pose(q).mul(&Mat4::translation([0.0, 0.0, FLANGE_D]))
}

/// Base → hand (at the flange, rotated by [`HAND_YAW`]).
pub fn hand_pose(q: &[f64; 7]) -> Mat4 {
    flange_pose(q).mul(&Mat4::rot_z(HAND_YAW))
}

/// Base → TCP (between the fingertips).
pub fn tcp_pose(q: &[f64; 7]) -> Mat4 {
    hand_pose(q).mul(&Mat4::translation([0.0, 0.0, TCP_D]))
}

/// Hand → camera optical frame: the optical axis is parallel to the hand's
/// approach axis (camera z = hand z), camera x = hand x, camera y = hand y
/// (so image rows run along the fingers' closing direction), origin at
/// [`HAND_CAMERA_OFFSET`].
pub fn hand_to_camera() -> Mat4 {
    Mat4::translation(HAND_CAMERA_OFFSET)
}

/// Base → camera optical frame for a joint configuration.
pub fn camera_pose(q: &[f64; 7]) -> Mat4 {
    hand_pose(q).mul(&hand_to_camera())
}

/// Wraps an angle into `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < tol)
    }

    /// q = 0 (arm straight up). Chaining the DH rows by hand:
    /// * frame 1: origin (0, 0, 0.333), axes = base axes;
    /// * frame 2 (alpha -90°): same origin, z2 = +y0;
    /// * frame 3 (alpha +90°, d 0.316 along z3 = +z0): origin (0, 0, 0.649), axes = base;
    /// * frame 4 (alpha +90°, a 0.0825 along x3 = x0): origin (0.0825, 0, 0.649), z4 = -y0;
    /// * frame 5 (alpha -90°, a -0.0825 along x4 = x0, d 0.384 along z5 = +z0):
    ///   origin (0, 0, 1.033), axes = base;
    /// * frame 6 (alpha +90°): z6 = -y0;
    /// * frame 7 (alpha +90°, a 0.088 along x6 = x0): origin (0.088, 0, 1.033), z7 = -z0;
    /// * flange (d 0.107 along z7 = -z0): (0.088, 0, 0.926), pointing down.
    #[test]
    fn fk_zero_pose_matches_hand_derivation() {
        let f = flange_pose(&[0.0; 7]);
        assert!(
            close(f.origin(), [0.088, 0.0, 0.926], 1e-9),
            "{:?}",
            f.origin()
        );
        assert!(close(f.axis(2), [0.0, 0.0, -1.0], 1e-9));
        assert!(close(f.axis(0), [1.0, 0.0, 0.0], 1e-9));
    }

    /// q = [0, 0, 0, -pi/2, 0, pi/2, 0]: by hand, frame 4 is at (0.0825, 0, 0.649)
    /// and after RotZ(-90°) its x axis is -z0 and y axis is +x0; frame 5 then moves
    /// a = -0.0825 along x4 (-> +0.0825 in z0) to (0.0825, 0, 0.7315) and d = 0.384
    /// along z5 = +x0 to (0.4665, 0, 0.7315); after RotZ(+90°) of joint 6, frame 7
    /// moves a = 0.088 along +x0 to (0.5545, 0, 0.7315) with z7 = -z0; the flange is
    /// 0.107 lower: (0.5545, 0, 0.6245), pointing down.
    #[test]
    fn fk_elbow_bent_pose_matches_hand_derivation() {
        let q = [0.0, 0.0, 0.0, -FRAC_PI_2, 0.0, FRAC_PI_2, 0.0];
        let f = flange_pose(&q);
        assert!(
            close(f.origin(), [0.5545, 0.0, 0.6245], 1e-9),
            "{:?}",
            f.origin()
        );
        assert!(close(f.axis(2), [0.0, 0.0, -1.0], 1e-9));
    }

    /// The ready pose's TCP is the well-known (0.307, 0, 0.487) pointing down,
    /// with the hand's x axis along base x and y along base -y (quaternion
    /// (x, y, z, w) = (1, 0, 0, 0) in `franka_ros`).
    #[test]
    fn fk_ready_pose() {
        let q = ready_pose();
        check_joint_limits(&q).unwrap();
        let t = tcp_pose(&q);
        assert!(
            close(t.origin(), [0.3069, 0.0, 0.4867], 1e-3),
            "{:?}",
            t.origin()
        );
        assert!(close(t.axis(0), [1.0, 0.0, 0.0], 1e-9));
        assert!(close(t.axis(1), [0.0, -1.0, 0.0], 1e-9));
        assert!(close(t.axis(2), [0.0, 0.0, -1.0], 1e-9));
    }

    #[test]
    fn default_camera_looks_down_from_04_to_06_m() {
        let c = camera_pose(&ready_pose());
        let z = c.axis(2);
        assert!(z[2] < -0.999, "optical axis {z:?}");
        let height = c.origin()[2]; // table top at z = 0
        assert!((0.4..=0.6).contains(&height), "camera height {height}");
    }

    #[test]
    fn joint_limits_are_checked() {
        let mut q = ready_pose();
        assert!(check_joint_limits(&q).is_ok());
        q[3] = 0.0;
        assert_eq!(check_joint_limits(&q).unwrap_err().joint, 4);
        q[3] = f64::NAN;
        assert!(check_joint_limits(&q).is_err());
    }

    #[test]
    fn wrap() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-12);
    }
}
