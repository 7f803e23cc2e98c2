//! Scenes: a table plane and upright objects on it, from a seed or a JSON file.
//!
//! Coordinates are the robot base frame (metres, z up). Every object has a
//! pose `(position, yaw)`: `position` is the centre of its footprint at its
//! bottom (so an object resting on the table has `position[2] == table_z`)
//! and `yaw` rotates it about the vertical axis.
//!
//! # Scene file (JSON)
//!
//! ```json
//! {
//!   "table_z": 0.0,
//!   "objects": [
//!     { "shape": { "kind": "box", "size": [0.04, 0.1, 0.05] },
//!       "position": [0.36, 0.0, 0.0], "yaw": 0.3 },
//!     { "shape": { "kind": "cylinder", "radius": 0.03, "height": 0.08 },
//!       "position": [0.40, 0.05, 0.0], "yaw": 0.0 },
//!     { "shape": { "kind": "sphere", "radius": 0.025 }, "position": [0.3, -0.05, 0.0], "yaw": 0.0 },
//!     { "shape": { "kind": "l_shape", "length_x": 0.1, "length_y": 0.08, "width": 0.03, "height": 0.04 },
//!       "position": [0.32, 0.06, 0.0], "yaw": 1.0 },
//!     { "shape": { "kind": "mug", "radius": 0.04, "height": 0.09, "wall": 0.005 },
//!       "position": [0.42, -0.06, 0.0], "yaw": 2.0 }
//!   ]
//! }
//! ```
//!
//! Unknown fields are rejected; see [`Scene::validate`] for the value checks.

use std::f64::consts::PI;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::geom::{add_scaled, sub, Mat4, Rng, Vec3};
use super::solid::{self, Hit, Solid, Span};
use crate::camera::Intrinsics;

/// Smallest allowed object dimension (m).
pub const MIN_SIZE: f64 = 0.005;
/// Largest allowed object dimension (m).
pub const MAX_SIZE: f64 = 0.5;
/// Most objects a scene may hold.
pub const MAX_OBJECTS: usize = 64;
/// Largest scene file accepted (bytes).
pub const MAX_FILE_BYTES: u64 = 1 << 20;

/// An object's shape in its local frame (z up, origin at the footprint centre).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    /// A box of `size = [x, y, z]`.
    Box {
        /// Extents along local x, y, z.
        size: [f64; 3],
    },
    /// An upright solid cylinder.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Height.
        height: f64,
    },
    /// A sphere resting on its support.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// An L made of two boxes of the same `width` and `height`: one arm along
    /// local x (`length_x` long), one along local y (`length_y` long), meeting
    /// at the `(-x, -y)` corner of the `length_x` x `length_y` footprint.
    LShape {
        /// Length of the arm along x (also the footprint's x extent).
        length_x: f64,
        /// Length of the arm along y.
        length_y: f64,
        /// Width of both arms.
        width: f64,
        /// Height.
        height: f64,
    },
    /// A mug: an open cylindrical shell (bottom as thick as the wall) with a
    /// rectangular loop handle on its local +x side.
    Mug {
        /// Outer radius.
        radius: f64,
        /// Height.
        height: f64,
        /// Wall (and bottom) thickness.
        wall: f64,
    },
}

/// One object and its pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneObject {
    /// Shape.
    pub shape: Shape,
    /// Footprint centre at the object's bottom, base frame (m).
    pub position: [f64; 3],
    /// Rotation about the vertical axis (rad).
    #[serde(default)]
    pub yaw: f64,
}

/// A table top (the plane `z = table_z`) and objects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Height of the table top in the base frame (m).
    #[serde(default)]
    pub table_z: f64,
    /// Objects on the table.
    pub objects: Vec<SceneObject>,
}

/// What is wrong with a scene or scene file.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// Reading or writing the file failed.
    #[error("scene file {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The file is larger than [`MAX_FILE_BYTES`].
    #[error("scene file is {0} bytes, more than the {MAX_FILE_BYTES} allowed")]
    TooLarge(u64),
    /// Not valid scene JSON.
    #[error("scene file is not valid scene JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// A value is out of range.
    #[error("invalid scene: {0}")]
    Invalid(String),
}

fn check_size(what: &str, v: f64) -> Result<(), SceneError> {
    if !(v.is_finite() && (MIN_SIZE..=MAX_SIZE).contains(&v)) {
        return Err(SceneError::Invalid(format!(
            "{what} = {v} m is not within [{MIN_SIZE}, {MAX_SIZE}] m"
        )));
    }
    Ok(())
}

impl Shape {
    /// Checks sizes (finite, within [`MIN_SIZE`]..=[`MAX_SIZE`]) and shape-specific
    /// constraints (L arms narrower than their lengths, mug wall thinner than the radius).
    pub fn validate(&self) -> Result<(), SceneError> {
        match *self {
            Shape::Box { size } => {
                for (v, n) in size.iter().zip(["x", "y", "z"]) {
                    check_size(&format!("box size {n}"), *v)?;
                }
            }
            Shape::Cylinder { radius, height } => {
                check_size("cylinder radius", radius)?;
                check_size("cylinder height", height)?;
            }
            Shape::Sphere { radius } => check_size("sphere radius", radius)?,
            Shape::LShape {
                length_x,
                length_y,
                width,
                height,
            } => {
                check_size("l_shape length_x", length_x)?;
                check_size("l_shape length_y", length_y)?;
                check_size("l_shape width", width)?;
                check_size("l_shape height", height)?;
                if width >= length_x || width >= length_y {
                    return Err(SceneError::Invalid(
                        "l_shape width must be smaller than both lengths".into(),
                    ));
                }
            }
            Shape::Mug {
                radius,
                height,
                wall,
            } => {
                check_size("mug radius", radius)?;
                check_size("mug height", height)?;
                if !(wall.is_finite()
                    && wall >= 0.002
                    && wall <= radius / 2.0
                    && wall <= height / 2.0)
                {
                    return Err(SceneError::Invalid(format!(
                        "mug wall = {wall} m must be at least 0.002 m and at most half the radius and height"
                    )));
                }
            }
        }
        Ok(())
    }

    /// The shape as solid primitives in its local frame.
    pub fn solids(&self) -> Vec<Solid> {
        match *self {
            Shape::Box { size: [x, y, z] } => vec![Solid::Cuboid {
                min: [-x / 2.0, -y / 2.0, 0.0],
                max: [x / 2.0, y / 2.0, z],
            }],
            Shape::Cylinder { radius, height } => {
                vec![Solid::Cylinder {
                    centre: [0.0, 0.0],
                    radius,
                    z0: 0.0,
                    z1: height,
                }]
            }
            Shape::Sphere { radius } => vec![Solid::Sphere {
                centre: [0.0, 0.0, radius],
                radius,
            }],
            Shape::LShape {
                length_x,
                length_y,
                width,
                height,
            } => {
                let (x0, y0) = (-length_x / 2.0, -length_y / 2.0);
                vec![
                    Solid::Cuboid {
                        min: [x0, y0, 0.0],
                        max: [length_x / 2.0, y0 + width, height],
                    },
                    Solid::Cuboid {
                        min: [x0, y0, 0.0],
                        max: [x0 + width, length_y / 2.0, height],
                    },
                ]
            }
            Shape::Mug {
                radius,
                height,
                wall,
            } => {
                let (reach, bar, half_w) = Self::mug_handle(radius, wall);
                let (lo, hi) = (0.2 * height, 0.8 * height);
                let x_in = radius - wall / 2.0;
                let x_out = radius + reach;
                vec![
                    Solid::Tube {
                        outer: radius,
                        inner: radius - wall,
                        z1: height,
                        floor: wall,
                    },
                    Solid::Cuboid {
                        min: [x_in, -half_w, hi - bar],
                        max: [x_out, half_w, hi],
                    },
                    Solid::Cuboid {
                        min: [x_in, -half_w, lo],
                        max: [x_out, half_w, lo + bar],
                    },
                    Solid::Cuboid {
                        min: [x_out - bar, -half_w, lo],
                        max: [x_out, half_w, hi],
                    },
                ]
            }
        }
    }

    /// Mug handle dimensions: (reach beyond the wall, bar thickness, half width).
    fn mug_handle(radius: f64, wall: f64) -> (f64, f64, f64) {
        (0.6 * radius, wall.max(0.006), 0.007)
    }

    /// Radius of the object's footprint about its position (for spacing objects).
    pub fn footprint_radius(&self) -> f64 {
        match *self {
            Shape::Box { size: [x, y, _] } => (x * x + y * y).sqrt() / 2.0,
            Shape::Cylinder { radius, .. } | Shape::Sphere { radius } => radius,
            Shape::LShape {
                length_x, length_y, ..
            } => (length_x * length_x + length_y * length_y).sqrt() / 2.0,
            Shape::Mug { radius, wall, .. } => radius + Self::mug_handle(radius, wall).0,
        }
    }

    /// Short lowercase name (`box`, `cylinder`, `sphere`, `l_shape`, `mug`).
    pub fn kind(&self) -> &'static str {
        match self {
            Shape::Box { .. } => "box",
            Shape::Cylinder { .. } => "cylinder",
            Shape::Sphere { .. } => "sphere",
            Shape::LShape { .. } => "l_shape",
            Shape::Mug { .. } => "mug",
        }
    }
}

impl SceneObject {
    /// Base → object frame.
    pub fn pose(&self) -> Mat4 {
        Mat4::translation(self.position).mul(&Mat4::rot_z(self.yaw))
    }

    /// The object's solids placed in the base frame, for queries.
    pub fn geometry(&self) -> ObjectGeometry {
        let pose = self.pose();
        let solids = self.shape.solids();
        // Bounding sphere of the bounding spheres (loose but cheap).
        let parts: Vec<(Vec3, f64)> = solids.iter().map(Solid::bounding_sphere).collect();
        let n = parts.len() as f64;
        let mut c = [0.0; 3];
        for (pc, _) in &parts {
            c = add_scaled(c, *pc, 1.0 / n);
        }
        let r = parts
            .iter()
            .map(|(pc, pr)| super::geom::norm(sub(*pc, c)) + pr)
            .fold(0.0, f64::max);
        ObjectGeometry {
            pose,
            solids,
            bound_centre: pose.point(c),
            bound_radius: r,
        }
    }
}

/// An object's solids with its pose, answering line and point queries in the
/// base frame.
#[derive(Clone, Debug)]
pub struct ObjectGeometry {
    pose: Mat4,
    solids: Vec<Solid>,
    bound_centre: Vec3,
    bound_radius: f64,
}

impl ObjectGeometry {
    fn to_local(&self, o: Vec3, d: Vec3) -> (Vec3, Vec3) {
        (
            self.pose.inverse_vector(sub(o, self.pose.origin())),
            self.pose.inverse_vector(d),
        )
    }

    fn hit_to_world(&self, h: Hit) -> Hit {
        Hit {
            t: h.t,
            normal: self.pose.vector(h.normal),
        }
    }

    /// Whether the line `o + t d` can touch the object at all.
    pub fn line_near(&self, o: Vec3, d: Vec3) -> bool {
        let p = sub(self.bound_centre, o);
        let dd = super::geom::dot(d, d);
        let t = super::geom::dot(p, d) / dd;
        let q = sub(p, super::geom::scale(d, t));
        super::geom::dot(q, q) <= self.bound_radius * self.bound_radius
    }

    /// The sorted, disjoint intervals of the line `o + t d` (all real `t`)
    /// inside the object, with base-frame outward normals.
    pub fn spans(&self, o: Vec3, d: Vec3) -> Vec<Span> {
        if !self.line_near(o, d) {
            return Vec::new();
        }
        let (ol, dl) = self.to_local(o, d);
        let all: Vec<Span> = self
            .solids
            .iter()
            .flat_map(|s| s.spans(ol, dl))
            .flatten()
            .collect();
        solid::union(all)
            .into_iter()
            .map(|s| Span {
                enter: self.hit_to_world(s.enter),
                exit: self.hit_to_world(s.exit),
            })
            .collect()
    }

    /// The first surface the ray `o + t d`, `t > t_min`, enters (camera outside).
    pub fn first_hit(&self, o: Vec3, d: Vec3, t_min: f64) -> Option<Hit> {
        if !self.line_near(o, d) {
            return None;
        }
        let (ol, dl) = self.to_local(o, d);
        let mut best: Option<Hit> = None;
        for s in &self.solids {
            for span in s.spans(ol, dl).into_iter().flatten() {
                if span.enter.t > t_min && best.is_none_or(|b| span.enter.t < b.t) {
                    best = Some(span.enter);
                }
            }
        }
        best.map(|h| self.hit_to_world(h))
    }

    /// Whether the base-frame point `p` is inside the object.
    pub fn contains(&self, p: Vec3) -> bool {
        let d = sub(p, self.bound_centre);
        if super::geom::dot(d, d) > self.bound_radius * self.bound_radius {
            return false;
        }
        let pl = self.pose.inverse_vector(sub(p, self.pose.origin()));
        self.solids.iter().any(|s| s.contains(pl))
    }

    /// Bounding sphere `(centre, radius)` in the base frame.
    pub fn bounding_sphere(&self) -> (Vec3, f64) {
        (self.bound_centre, self.bound_radius)
    }
}

impl Scene {
    /// Checks the table height, object count, sizes and poses: everything
    /// finite, at most [`MAX_OBJECTS`] objects, positions within 5 m of the base
    /// horizontally, bottoms between the table top and 1 m above it.
    pub fn validate(&self) -> Result<(), SceneError> {
        if !(self.table_z.is_finite() && self.table_z.abs() <= 2.0) {
            return Err(SceneError::Invalid(format!(
                "table_z = {} must be finite and within 2 m of the base",
                self.table_z
            )));
        }
        if self.objects.len() > MAX_OBJECTS {
            return Err(SceneError::Invalid(format!(
                "{} objects, at most {MAX_OBJECTS} allowed",
                self.objects.len()
            )));
        }
        for (i, o) in self.objects.iter().enumerate() {
            let ctx = |e: SceneError| match e {
                SceneError::Invalid(m) => SceneError::Invalid(format!("object {i}: {m}")),
                e => e,
            };
            o.shape.validate().map_err(ctx)?;
            let [x, y, z] = o.position;
            if !(x.is_finite() && y.is_finite() && x.abs() <= 5.0 && y.abs() <= 5.0) {
                return Err(SceneError::Invalid(format!(
                    "object {i}: position ({x}, {y}) must be finite and within 5 m of the base"
                )));
            }
            if !(z >= self.table_z - 1e-6 && z <= self.table_z + 1.0) {
                return Err(SceneError::Invalid(format!(
                    "object {i}: bottom z = {z} must be between the table top ({}) and 1 m above it",
                    self.table_z
                )));
            }
            if !(o.yaw.is_finite() && o.yaw.abs() <= 1e3) {
                return Err(SceneError::Invalid(format!(
                    "object {i}: yaw = {} must be finite",
                    o.yaw
                )));
            }
        }
        Ok(())
    }

    /// Parses and validates a scene from JSON text.
    pub fn from_json(text: &str) -> Result<Scene, SceneError> {
        let scene: Scene = serde_json::from_str(text)?;
        scene.validate()?;
        Ok(scene)
    }

    /// Parses and validates a scene from JSON bytes (must be UTF-8).
    pub fn from_json_bytes(bytes: &[u8]) -> Result<Scene, SceneError> {
        let scene: Scene = serde_json::from_slice(bytes)?;
        scene.validate()?;
        Ok(scene)
    }

    /// Pretty JSON for the scene.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a scene always serialises")
    }

    /// Reads and validates a scene file (at most [`MAX_FILE_BYTES`]).
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let io = |source| SceneError::Io {
            path: path.display().to_string(),
            source,
        };
        let len = std::fs::metadata(path).map_err(io)?.len();
        if len > MAX_FILE_BYTES {
            return Err(SceneError::TooLarge(len));
        }
        let bytes = std::fs::read(path).map_err(io)?;
        Self::from_json_bytes(&bytes)
    }

    /// Writes the scene as pretty JSON.
    pub fn save(&self, path: &Path) -> Result<(), SceneError> {
        std::fs::write(path, self.to_json()).map_err(|source| SceneError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Every object's geometry, in object order.
    pub fn geometry(&self) -> Vec<ObjectGeometry> {
        self.objects.iter().map(SceneObject::geometry).collect()
    }
}

/// Where and how many objects [`random_scene`] places.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneParams {
    /// Table top height (m).
    pub table_z: f64,
    /// Centre of the placement rectangle on the table (x, y), base frame.
    pub centre: [f64; 2],
    /// Half extents of the placement rectangle along base x and y (m); object
    /// positions are drawn inside it.
    pub half_extent: [f64; 2],
    /// Objects are drawn from 1 to this many (at least 1).
    pub max_objects: usize,
    /// Probability that an object is drawn too wide for the 80 mm gripper.
    pub too_wide_prob: f64,
}

impl SceneParams {
    /// Placement under a camera: centred where the optical axis meets the
    /// table, over the central `fraction` of the image's footprint on the table
    /// (assumes the camera looks roughly straight down). Falls back to a
    /// rectangle below the camera if the axis does not meet the table.
    pub fn under_camera(camera: &Mat4, k: &Intrinsics, table_z: f64, fraction: f64) -> SceneParams {
        let o = camera.origin();
        let z = camera.axis(2);
        let height = o[2] - table_z;
        let t = if z[2] < -1e-6 {
            height / -z[2]
        } else {
            height.abs().max(0.3)
        };
        let hit = add_scaled(o, z, t);
        let hx = t * (k.width as f64 / 2.0) / k.fx * fraction;
        let hy = t * (k.height as f64 / 2.0) / k.fy * fraction;
        // Image x/y map onto the table's x/y up to the camera yaw; stay inside
        // the smaller extent unless the camera is axis-aligned.
        let ax = camera.axis(0);
        let aligned = ax[0].abs() > 0.99 || ax[1].abs() > 0.99;
        let half_extent = if aligned {
            if ax[0].abs() > 0.99 {
                [hx, hy]
            } else {
                [hy, hx]
            }
        } else {
            [hx.min(hy), hx.min(hy)]
        };
        SceneParams {
            table_z,
            centre: [hit[0], hit[1]],
            half_extent,
            max_objects: 3,
            too_wide_prob: 0.15,
        }
    }
}

/// Draws one shape; `too_wide` makes it wider than an 80 mm gripper can open
/// in every direction.
fn random_shape(rng: &mut Rng, too_wide: bool) -> Shape {
    let pick = rng.uniform();
    if pick < 0.3 {
        let (x, y) = if too_wide {
            let x = rng.range(0.085, 0.12);
            (x, rng.range(x, 0.15))
        } else {
            let x = rng.range(0.02, 0.07);
            (x, rng.range(x, 0.15))
        };
        Shape::Box {
            size: [x, y, rng.range(0.02, 0.10)],
        }
    } else if pick < 0.5 {
        let radius = if too_wide {
            rng.range(0.045, 0.06)
        } else {
            rng.range(0.012, 0.037)
        };
        Shape::Cylinder {
            radius,
            height: rng.range(0.03, 0.12),
        }
    } else if pick < 0.65 {
        let radius = if too_wide {
            rng.range(0.045, 0.055)
        } else {
            rng.range(0.015, 0.036)
        };
        Shape::Sphere { radius }
    } else if pick < 0.8 {
        let width = rng.range(0.02, 0.05);
        let length_x = rng.range(width + 0.04, 0.14);
        let length_y = rng.range(width + 0.04, 0.12);
        Shape::LShape {
            length_x,
            length_y,
            width,
            height: rng.range(0.02, 0.06),
        }
    } else {
        // Diameters of 6–9 cm: some mugs only fit the gripper at the rim.
        Shape::Mug {
            radius: rng.range(0.03, 0.045),
            height: rng.range(0.07, 0.11),
            wall: rng.range(0.004, 0.006),
        }
    }
}

/// A random scene for `seed`: 1 to `params.max_objects` upright objects in
/// random positions and yaws inside the placement rectangle, at least 1 cm
/// apart (footprint circles; an object without a free spot after 50 tries
/// is dropped, the first always fits). The same seed gives the same scene on every
/// platform.
pub fn random_scene(seed: u64, params: &SceneParams) -> Scene {
    let mut rng = Rng::new(seed, 0x5CE7E);
    let count = 1 + rng.below(params.max_objects.max(1) as u64) as usize;
    let mut objects: Vec<SceneObject> = Vec::with_capacity(count);
    for _ in 0..count {
        // Draw the shape once and retry only its position, so large shapes are
        // not under-represented; an object without a free spot is dropped.
        let too_wide = rng.chance(params.too_wide_prob);
        let shape = random_shape(&mut rng, too_wide);
        let r = shape.footprint_radius();
        for _attempt in 0..50 {
            let x = params.centre[0] + rng.range(-1.0, 1.0) * params.half_extent[0];
            let y = params.centre[1] + rng.range(-1.0, 1.0) * params.half_extent[1];
            let yaw = rng.range(-PI, PI);
            let free = objects.iter().all(|o| {
                let (dx, dy) = (o.position[0] - x, o.position[1] - y);
                (dx * dx + dy * dy).sqrt() >= r + o.shape.footprint_radius() + 0.01
            });
            if free {
                objects.push(SceneObject {
                    shape,
                    position: [x, y, params.table_z],
                    yaw,
                });
                break;
            }
        }
    }
    Scene {
        table_z: params.table_z,
        objects,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> SceneParams {
        SceneParams {
            table_z: 0.0,
            centre: [0.36, 0.0],
            half_extent: [0.08, 0.06],
            max_objects: 3,
            too_wide_prob: 0.15,
        }
    }

    #[test]
    fn random_scenes_are_deterministic_valid_and_spaced() {
        for seed in 0..200 {
            let a = random_scene(seed, &params());
            assert_eq!(a, random_scene(seed, &params()));
            a.validate().unwrap();
            assert!(!a.objects.is_empty() && a.objects.len() <= 3);
            for (i, o) in a.objects.iter().enumerate() {
                for p in &a.objects[i + 1..] {
                    let d = ((o.position[0] - p.position[0]).powi(2)
                        + (o.position[1] - p.position[1]).powi(2))
                    .sqrt();
                    assert!(d >= o.shape.footprint_radius() + p.shape.footprint_radius());
                }
            }
        }
        assert_ne!(random_scene(1, &params()), random_scene(2, &params()));
    }

    #[test]
    fn json_round_trip_and_errors() {
        let s = random_scene(7, &params());
        assert_eq!(Scene::from_json(&s.to_json()).unwrap(), s);
        let doc = include_str!("../../../fuzz/corpus/scene_file/seed-1.json");
        let s = Scene::from_json(doc).unwrap();
        assert_eq!(s.objects.len(), 5);
        for bad in [
            "",
            "{",
            "[]",
            r#"{"objects": [{"shape": {"kind": "box", "size": [0.1, 0.1]}, "position": [0,0,0]}]}"#,
            r#"{"objects": [{"shape": {"kind": "box", "size": [0.1, 0.1, -1]}, "position": [0,0,0]}]}"#,
            r#"{"objects": [{"shape": {"kind": "blob"}, "position": [0,0,0]}]}"#,
            r#"{"objects": [{"shape": {"kind": "sphere", "radius": 0.02}, "position": [0,0,-1]}]}"#,
            r#"{"objects": [{"shape": {"kind": "sphere", "radius": 0.02}, "position": [0,0,0], "colour": 1}]}"#,
            r#"{"objects": [{"shape": {"kind": "mug", "radius": 0.02, "height": 0.1, "wall": 0.02}, "position": [0,0,0]}]}"#,
            r#"{"table_z": 1e999, "objects": []}"#,
        ] {
            assert!(Scene::from_json(bad).is_err(), "accepted {bad}");
        }
    }

    #[test]
    fn mug_geometry_is_hollow_with_a_handle() {
        let m = SceneObject {
            shape: Shape::Mug {
                radius: 0.04,
                height: 0.1,
                wall: 0.005,
            },
            position: [0.5, 0.0, 0.0],
            yaw: 0.0,
        };
        let g = m.geometry();
        assert!(!g.contains([0.5, 0.0, 0.05]));
        assert!(g.contains([0.5 + 0.0375, 0.0, 0.05]));
        // Handle's outer bar: 0.04 + 0.024 reach.
        assert!(g.contains([0.5 + 0.062, 0.0, 0.05]));
        let spans = g.spans([0.0, 0.0, 0.05], [1.0, 0.0, 0.0]);
        assert_eq!(spans.len(), 3, "{spans:?}"); // near wall, far wall, handle bar
    }
}
