//! Scoring a base-frame grasp against the true scene geometry.
//!
//! # Model
//!
//! The Franka Hand opens its two fingers to the **window** half-width
//! `hw = min(opening_m / 2 + opening_margin_m, max_opening_m / 2)` (it
//! commands the predicted opening plus 1 cm clearance per side, never more
//! than its 80 mm stroke), descends vertically to the grasp height and closes
//! symmetrically along `closing_dir`. Each finger is a box
//! [`FingerGeometry`] (10 mm thick along the closing line, 20 mm wide,
//! 45 mm long, reaching 5 mm below the grasp line) whose inner face starts at
//! `±hw`.
//!
//! Checks, in order (the first failing one is the reason):
//!
//! 1. [`FailureReason::NoObject`]: no object material on the closing line
//!    (at the grasp height) between the open jaws.
//! 2. The **target** is the object on the closing line nearest the grasp
//!    centre. [`FailureReason::TooWide`] if it extends past both open jaws
//!    (wider than the commanded opening or than 80 mm), or if it intrudes into
//!    an open finger's box anywhere along the finger (e.g. wider higher up).
//! 3. [`FailureReason::OnlyOneSide`]: it extends past exactly one jaw, or it
//!    lies entirely on one side of the grasp centre (the centre is not over
//!    the object).
//! 4. [`FailureReason::OutsideFrictionCone`]: at the two outermost contacts
//!    along the closing line, the outward surface normal must lie within the
//!    friction cone about the closing direction (pointing towards the
//!    finger): angle ≤ `atan(mu)` with **mu = 0.5** (≈ 26.6°), a typical
//!    rubber-pad-on-plastic/cardboard value.
//! 5. [`FailureReason::HitsTable`]: a finger's box, over its sweep from the
//!    open position to its contact, reaches below the table top.
//! 6. [`FailureReason::HitsOtherObject`]: that sweep intersects another object
//!    (sampled on a grid of at most 2 mm spacing).
//!
//! The hand body above the fingers is not modelled.

use serde::{Deserialize, Serialize};

use super::geom::{add_scaled, cross, dot, normalize, Vec3};
use super::grasp::GraspPose;
use super::scene::{ObjectGeometry, Scene};

/// One finger, as a box.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FingerGeometry {
    /// Extent along the closing direction (m).
    pub thickness_m: f64,
    /// Extent across the closing direction, horizontally (m).
    pub width_m: f64,
    /// Extent along the approach axis (m).
    pub length_m: f64,
    /// How far the fingertip reaches below the grasp line (m).
    pub below_line_m: f64,
}

/// Gripper and contact parameters of the scorer.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScoreParams {
    /// Largest jaw opening (m): 0.08 for the Franka Hand.
    pub max_opening_m: f64,
    /// Clearance added on each side of the predicted opening (m).
    pub opening_margin_m: f64,
    /// Coulomb friction coefficient at the finger pads.
    pub friction_mu: f64,
    /// Finger box.
    pub finger: FingerGeometry,
    /// Largest spacing of the collision sample grid (m).
    pub sample_step_m: f64,
}

impl Default for ScoreParams {
    fn default() -> Self {
        ScoreParams {
            max_opening_m: 0.08,
            opening_margin_m: 0.01,
            friction_mu: 0.5,
            finger: FingerGeometry {
                thickness_m: 0.01,
                width_m: 0.02,
                length_m: 0.045,
                below_line_m: 0.005,
            },
            sample_step_m: 0.002,
        }
    }
}

/// Why a grasp (or a scene) failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureReason {
    /// The detector returned no grasp (set by the simulator, not the scorer).
    NoDetection,
    /// No valid depth near the detection's centre (set by the simulator).
    NoDepth,
    /// Nothing between the jaws on the closing line.
    NoObject,
    /// The target does not fit between the open jaws.
    TooWide,
    /// The closing line meets the target on one side only.
    OnlyOneSide,
    /// A contact normal is outside the friction cone.
    OutsideFrictionCone,
    /// A finger would go into the table.
    HitsTable,
    /// A finger would hit another object.
    HitsOtherObject,
}

/// The result of scoring one grasp.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Whether the grasp succeeds.
    pub success: bool,
    /// Why not, if it fails.
    pub reason: Option<FailureReason>,
    /// Index of the target object, once one is identified.
    pub target: Option<usize>,
    /// The two outermost contacts on the target (base frame), `[minus, plus]`
    /// along the closing direction, once found.
    pub contacts: Option<[Vec3; 2]>,
}

impl Outcome {
    fn fail(reason: FailureReason, target: Option<usize>, contacts: Option<[Vec3; 2]>) -> Self {
        Outcome {
            success: false,
            reason: Some(reason),
            target,
            contacts,
        }
    }

    /// Distance between the contacts (m), if found.
    pub fn contact_width_m(&self) -> Option<f64> {
        self.contacts
            .map(|[a, b]| super::geom::norm(super::geom::sub(b, a)))
    }
}

/// An oriented box: centre + `half[i]` along `axes[i]`.
struct Obb {
    centre: Vec3,
    axes: [Vec3; 3],
    half: [f64; 3],
}

impl Obb {
    fn corners_min_z(&self) -> f64 {
        let mut m = f64::INFINITY;
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for sz in [-1.0, 1.0] {
                    let mut p = self.centre;
                    p = add_scaled(p, self.axes[0], sx * self.half[0]);
                    p = add_scaled(p, self.axes[1], sy * self.half[1]);
                    p = add_scaled(p, self.axes[2], sz * self.half[2]);
                    m = m.min(p[2]);
                }
            }
        }
        m
    }

    /// Whether any grid sample of the box lies inside `g`.
    fn intersects(&self, g: &ObjectGeometry, step: f64) -> bool {
        let (bc, br) = g.bounding_sphere();
        let reach = (self.half[0].powi(2) + self.half[1].powi(2) + self.half[2].powi(2)).sqrt();
        if super::geom::norm(super::geom::sub(bc, self.centre)) > br + reach {
            return false;
        }
        let n: Vec<usize> = self
            .half
            .iter()
            .map(|h| ((2.0 * h / step).ceil() as usize).max(1))
            .collect();
        for i in 0..=n[0] {
            let u = -self.half[0] + 2.0 * self.half[0] * i as f64 / n[0] as f64;
            for j in 0..=n[1] {
                let v = -self.half[1] + 2.0 * self.half[1] * j as f64 / n[1] as f64;
                for l in 0..=n[2] {
                    let w = -self.half[2] + 2.0 * self.half[2] * l as f64 / n[2] as f64;
                    let p = add_scaled(
                        add_scaled(add_scaled(self.centre, self.axes[0], u), self.axes[1], v),
                        self.axes[2],
                        w,
                    );
                    if g.contains(p) {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// A clipped interval of the closing line inside one object.
struct LineSpan {
    lo: f64,
    hi: f64,
    lo_normal: Vec3,
    hi_normal: Vec3,
    cut_lo: bool,
    cut_hi: bool,
}

/// Scores `grasp` against `scene` (see the module docs for the model).
pub fn score(scene: &Scene, grasp: &GraspPose, params: &ScoreParams) -> Outcome {
    let geometry = scene.geometry();
    score_with_geometry(scene.table_z, &geometry, grasp, params)
}

/// [`score`] with the scene's geometry already built (for scoring many grasps).
pub fn score_with_geometry(
    table_z: f64,
    geometry: &[ObjectGeometry],
    grasp: &GraspPose,
    params: &ScoreParams,
) -> Outcome {
    use FailureReason::*;
    let centre = grasp.centre_m;
    let (Some(c), Some(a)) = (normalize(grasp.closing_dir), normalize(grasp.approach)) else {
        return Outcome::fail(NoObject, None, None);
    };
    let Some(w) = normalize(cross(a, c)) else {
        return Outcome::fail(NoObject, None, None);
    };
    if !centre.iter().all(|v| v.is_finite()) {
        return Outcome::fail(NoObject, None, None);
    }
    let opening = if grasp.opening_m.is_finite() && grasp.opening_m > 0.0 {
        grasp.opening_m
    } else {
        params.max_opening_m
    };
    let hw = (opening / 2.0 + params.opening_margin_m).min(params.max_opening_m / 2.0);

    // 1. Material on the closing line between the open jaws, per object.
    let mut per_object: Vec<Vec<LineSpan>> = Vec::with_capacity(geometry.len());
    for g in geometry {
        let spans = g
            .spans(centre, c)
            .into_iter()
            .filter(|s| s.exit.t > -hw && s.enter.t < hw)
            .map(|s| LineSpan {
                lo: s.enter.t.max(-hw),
                hi: s.exit.t.min(hw),
                lo_normal: s.enter.normal,
                hi_normal: s.exit.normal,
                cut_lo: s.enter.t < -hw,
                cut_hi: s.exit.t > hw,
            })
            .collect();
        per_object.push(spans);
    }
    let distance = |spans: &Vec<LineSpan>| {
        spans
            .iter()
            .map(|s| {
                if s.lo <= 0.0 && s.hi >= 0.0 {
                    0.0
                } else {
                    s.lo.abs().min(s.hi.abs())
                }
            })
            .fold(f64::INFINITY, f64::min)
    };
    let Some(target) = (0..per_object.len())
        .filter(|&i| !per_object[i].is_empty())
        .min_by(|&i, &j| distance(&per_object[i]).total_cmp(&distance(&per_object[j])))
    else {
        return Outcome::fail(NoObject, None, None);
    };
    let spans = &per_object[target];
    let (first, last) = (&spans[0], &spans[spans.len() - 1]);
    let contacts = [
        add_scaled(centre, c, first.lo),
        add_scaled(centre, c, last.hi),
    ];
    let t = Some(target);
    let k = Some(contacts);

    // 2–3. Does the target fit between the jaws, with the centre over it?
    let f = params.finger;
    let finger_at = |s_inner: f64, s_outer: f64| {
        let mid = (s_inner + s_outer) / 2.0;
        let along_a = (f.below_line_m - (f.length_m - f.below_line_m)) / 2.0;
        Obb {
            centre: add_scaled(add_scaled(centre, c, mid), a, along_a),
            axes: [c, w, a],
            half: [
                (s_outer - s_inner).abs() / 2.0,
                f.width_m / 2.0,
                f.length_m / 2.0,
            ],
        }
    };
    match (first.cut_lo, last.cut_hi) {
        (true, true) => return Outcome::fail(TooWide, t, k),
        (true, false) | (false, true) => return Outcome::fail(OnlyOneSide, t, k),
        (false, false) => {}
    }
    let open_plus = finger_at(hw, hw + f.thickness_m);
    let open_minus = finger_at(-hw, -hw - f.thickness_m);
    let step = params.sample_step_m.max(1e-4);
    if open_plus.intersects(&geometry[target], step)
        || open_minus.intersects(&geometry[target], step)
    {
        return Outcome::fail(TooWide, t, k);
    }
    if first.lo > 0.0 || last.hi < 0.0 {
        return Outcome::fail(OnlyOneSide, t, k);
    }

    // 4. Friction cones at the outermost contacts.
    let cos_cone = params.friction_mu.atan().cos();
    let within = |n: Vec3, dir: Vec3| normalize(n).is_some_and(|n| dot(n, dir) >= cos_cone);
    if !within(last.hi_normal, c) || !within(first.lo_normal, [-c[0], -c[1], -c[2]]) {
        return Outcome::fail(OutsideFrictionCone, t, k);
    }

    // 5–6. Fingers swept from open to contact.
    let sweep_plus = finger_at(last.hi, hw + f.thickness_m);
    let sweep_minus = finger_at(first.lo, -hw - f.thickness_m);
    if sweep_plus.corners_min_z() < table_z || sweep_minus.corners_min_z() < table_z {
        return Outcome::fail(HitsTable, t, k);
    }
    for (i, g) in geometry.iter().enumerate() {
        if i != target && (sweep_plus.intersects(g, step) || sweep_minus.intersects(g, step)) {
            return Outcome::fail(HitsOtherObject, t, k);
        }
    }
    Outcome {
        success: true,
        reason: None,
        target: t,
        contacts: k,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scene::{SceneObject, Shape};
    use FailureReason::*;

    /// A 4 cm (x) x 10 cm (y) x 5 cm (z) box centred at (0.4, 0), on the table at z = 0.
    fn box_scene() -> Scene {
        Scene {
            table_z: 0.0,
            objects: vec![SceneObject {
                shape: Shape::Box {
                    size: [0.04, 0.10, 0.05],
                },
                position: [0.4, 0.0, 0.0],
                yaw: 0.0,
            }],
        }
    }

    fn grasp(x: f64, y: f64, z: f64, dir: Vec3, opening: f64) -> GraspPose {
        GraspPose {
            centre_m: [x, y, z],
            closing_dir: dir,
            approach: [0.0, 0.0, -1.0],
            opening_m: opening,
        }
    }

    fn run(scene: &Scene, g: GraspPose) -> Outcome {
        score(scene, &g, &ScoreParams::default())
    }

    const X: Vec3 = [1.0, 0.0, 0.0];
    const Y: Vec3 = [0.0, 1.0, 0.0];

    #[test]
    fn good_grasp_across_a_box_succeeds() {
        let o = run(&box_scene(), grasp(0.4, 0.0, 0.03, X, 0.05));
        assert!(o.success, "{o:?}");
        assert_eq!(o.target, Some(0));
        assert!((o.contact_width_m().unwrap() - 0.04).abs() < 1e-9);
        // Slightly off-centre and rotated by 20° (< atan 0.5): still fine.
        let d = [20f64.to_radians().cos(), 20f64.to_radians().sin(), 0.0];
        assert!(run(&box_scene(), grasp(0.405, 0.02, 0.03, d, 0.06)).success);
    }

    #[test]
    fn too_wide_object_fails() {
        // Across the 10 cm side: wider than the 80 mm stroke.
        let o = run(&box_scene(), grasp(0.4, 0.0, 0.03, Y, 0.12));
        assert_eq!(o.reason, Some(TooWide));
        // Predicted opening too small for the 4 cm side (window 1.5 + 2 x 1 cm).
        let o = run(&box_scene(), grasp(0.4, 0.0, 0.03, X, 0.015));
        assert_eq!(o.reason, Some(TooWide));
    }

    #[test]
    fn off_the_object_fails() {
        let o = run(&box_scene(), grasp(0.5, 0.0, 0.03, X, 0.05));
        assert_eq!(o.reason, Some(NoObject));
        // Centre beside the box: the box is on one side, partly under one jaw.
        let o = run(&box_scene(), grasp(0.435, 0.0, 0.03, X, 0.05));
        assert_eq!(o.reason, Some(OnlyOneSide));
        // Centre beside a 2 cm box, which lies between the jaws but entirely
        // on one side of the centre.
        let mut narrow = box_scene();
        narrow.objects[0].shape = Shape::Box {
            size: [0.02, 0.10, 0.05],
        };
        let o = run(&narrow, grasp(0.42, 0.0, 0.03, X, 0.06));
        assert_eq!(o.reason, Some(OnlyOneSide));
        // Above the box.
        let o = run(&box_scene(), grasp(0.4, 0.0, 0.06, X, 0.05));
        assert_eq!(o.reason, Some(NoObject));
    }

    #[test]
    fn grasp_too_low_hits_the_table() {
        let o = run(&box_scene(), grasp(0.4, 0.0, 0.003, X, 0.05));
        assert_eq!(o.reason, Some(HitsTable));
    }

    #[test]
    fn neighbour_in_the_fingers_way_fails() {
        let mut s = box_scene();
        // A cylinder whose side is 1.5 cm beyond the box's +x face: inside the
        // sweep of the +x finger (window half-width 3.5 cm, finger 1 cm thick).
        s.objects.push(SceneObject {
            shape: Shape::Cylinder {
                radius: 0.02,
                height: 0.06,
            },
            position: [0.4 + 0.02 + 0.015 + 0.02, 0.0, 0.0],
            yaw: 0.0,
        });
        let o = run(&s, grasp(0.4, 0.0, 0.03, X, 0.05));
        assert_eq!(o.reason, Some(HitsOtherObject), "{o:?}");
        assert_eq!(o.target, Some(0));
        // Moved 4 cm further away, it is clear.
        s.objects[1].position[0] += 0.04;
        assert!(run(&s, grasp(0.4, 0.0, 0.03, X, 0.05)).success);
    }

    #[test]
    fn slanted_faces_leave_the_friction_cone() {
        let mut s = box_scene();
        s.objects[0].yaw = 40f64.to_radians();
        let o = run(&s, grasp(0.4, 0.0, 0.03, X, 0.06));
        assert_eq!(o.reason, Some(OutsideFrictionCone), "{o:?}");
    }

    #[test]
    fn spheres_and_mugs() {
        let ball = Scene {
            table_z: 0.0,
            objects: vec![SceneObject {
                shape: Shape::Sphere { radius: 0.025 },
                position: [0.4, 0.0, 0.0],
                yaw: 0.0,
            }],
        };
        assert!(run(&ball, grasp(0.4, 0.0, 0.025, X, 0.05)).success);
        // Near the top the normals point up, out of the cone.
        let o = run(&ball, grasp(0.4, 0.0, 0.045, X, 0.05));
        assert_eq!(o.reason, Some(OutsideFrictionCone));

        let mug = Scene {
            table_z: 0.0,
            objects: vec![SceneObject {
                shape: Shape::Mug {
                    radius: 0.03,
                    height: 0.09,
                    wall: 0.005,
                },
                position: [0.4, 0.0, 0.0],
                yaw: std::f64::consts::FRAC_PI_2, // handle towards +y
            }],
        };
        // Across the body (6 cm).
        assert!(run(&mug, grasp(0.4, 0.0, 0.07, X, 0.065)).success);
        // On the rim.
        assert!(run(&mug, grasp(0.4275, 0.0, 0.08, X, 0.005)).success);
        // Across the handle side: body plus handle (3 cm + 1.8 cm reach) does not fit.
        let o = run(&mug, grasp(0.4, 0.0, 0.05, Y, 0.08));
        assert_eq!(o.reason, Some(TooWide));
    }

    #[test]
    fn degenerate_grasps_fail_cleanly() {
        let o = run(&box_scene(), grasp(f64::NAN, 0.0, 0.03, X, 0.05));
        assert!(!o.success);
        let o = run(&box_scene(), grasp(0.4, 0.0, 0.03, [0.0, 0.0, 0.0], 0.05));
        assert_eq!(o.reason, Some(NoObject));
        // NaN opening is treated as fully open.
        assert!(run(&box_scene(), grasp(0.4, 0.0, 0.03, X, f64::NAN)).success);
    }
}
