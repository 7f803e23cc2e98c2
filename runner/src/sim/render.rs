//! Ray-cast depth rendering of a [`Scene`] through a pinhole camera.
//!
//! Each pixel `(col, row)` casts the ray through its centre (OpenCV
//! convention, see [`crate::camera`]). The ray direction is built with a unit
//! z component in the optical frame, so the ray parameter of a hit *is* the
//! depth (optical-frame z), as a depth camera reports it.

use super::geom::{add_scaled, dot, Mat4, Vec3};
use super::scene::Scene;
use crate::camera::Intrinsics;

/// Surface id of pixels that see nothing.
pub const SURFACE_NONE: u16 = 0;
/// Surface id of pixels that see the table.
pub const SURFACE_TABLE: u16 = 1;
/// Surface id of object `i` is `SURFACE_OBJECT0 + i`.
pub const SURFACE_OBJECT0: u16 = 2;

/// A noise-free rendering, row-major, `width * height` entries per buffer.
#[derive(Clone, Debug)]
pub struct Render {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Depth (optical-frame z, metres); NaN where nothing is hit.
    pub depth: Vec<f32>,
    /// Surface id per pixel: [`SURFACE_NONE`], [`SURFACE_TABLE`], or
    /// [`SURFACE_OBJECT0`] + object index.
    pub surface: Vec<u16>,
    /// Outward unit surface normal in the optical frame (zero where nothing is hit).
    pub normal: Vec<[f32; 3]>,
    /// Cosine of the angle between the surface normal and the viewing ray
    /// (1 = facing the camera, 0 = grazing); 0 where nothing is hit.
    pub cos_incidence: Vec<f32>,
}

impl Render {
    /// The object index seen at pixel `(col, row)`, if any.
    pub fn object_at(&self, col: usize, row: usize) -> Option<usize> {
        let id = *self.surface.get(row * self.width + col)?;
        (id >= SURFACE_OBJECT0).then(|| (id - SURFACE_OBJECT0) as usize)
    }
}

/// The (non-normalised) ray direction through pixel `(col, row)` in the
/// optical frame, with z = 1.
pub fn pixel_ray(k: &Intrinsics, col: f64, row: f64) -> Vec3 {
    [(col - k.cx) / k.fx, (row - k.cy) / k.fy, 1.0]
}

/// Renders `scene` seen from `camera` (base → optical frame) with intrinsics `k`.
///
/// Objects whose bounding sphere the ray misses are skipped; the table is an
/// infinite plane `z = scene.table_z` seen from above only.
pub fn render(scene: &Scene, camera: &Mat4, k: &Intrinsics) -> Render {
    let n = k.width * k.height;
    let geometry = scene.geometry();
    let origin = camera.origin();
    let mut out = Render {
        width: k.width,
        height: k.height,
        depth: vec![f32::NAN; n],
        surface: vec![SURFACE_NONE; n],
        normal: vec![[0.0; 3]; n],
        cos_incidence: vec![0.0; n],
    };
    for row in 0..k.height {
        for col in 0..k.width {
            let dc = pixel_ray(k, col as f64, row as f64);
            let d = camera.vector(dc);
            let mut best_t = f64::INFINITY;
            let mut best: Option<(u16, Vec3)> = None;
            if d[2] < 0.0 && origin[2] > scene.table_z {
                let t = (scene.table_z - origin[2]) / d[2];
                best_t = t;
                best = Some((SURFACE_TABLE, [0.0, 0.0, 1.0]));
            }
            for (i, g) in geometry.iter().enumerate() {
                if let Some(h) = g.first_hit(origin, d, 1e-9) {
                    if h.t < best_t {
                        best_t = h.t;
                        best = Some((SURFACE_OBJECT0 + i as u16, h.normal));
                    }
                }
            }
            if let Some((id, nw)) = best {
                let idx = row * k.width + col;
                let nc = camera.inverse_vector(nw);
                let cos = (-dot(nc, dc) / dot(dc, dc).sqrt()).clamp(0.0, 1.0);
                out.depth[idx] = best_t as f32;
                out.surface[idx] = id;
                out.normal[idx] = [nc[0] as f32, nc[1] as f32, nc[2] as f32];
                out.cos_incidence[idx] = cos as f32;
            }
        }
    }
    out
}

/// The base-frame point seen at `(col, row)` with depth `depth_m`.
pub fn pixel_to_base(k: &Intrinsics, camera: &Mat4, col: f64, row: f64, depth_m: f64) -> Vec3 {
    add_scaled(
        camera.origin(),
        camera.vector(pixel_ray(k, col, row)),
        depth_m,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scene::{SceneObject, Shape};

    fn down_camera(height: f64) -> Mat4 {
        // Optical z down, x along base x, y along base -y.
        Mat4::from_axes(
            [1.0, 0.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, -1.0],
            [0.0, 0.0, height],
        )
    }

    fn small() -> Intrinsics {
        Intrinsics {
            fx: 150.0,
            fy: 150.0,
            cx: 80.0,
            cy: 60.0,
            width: 160,
            height: 120,
        }
    }

    #[test]
    fn table_and_box_depths() {
        let scene = Scene {
            table_z: 0.0,
            objects: vec![SceneObject {
                shape: Shape::Box {
                    size: [0.05, 0.05, 0.1],
                },
                position: [0.0, 0.0, 0.0],
                yaw: 0.3,
            }],
        };
        let k = small();
        let r = render(&scene, &down_camera(0.5), &k);
        let c = 60 * k.width + 80;
        assert!((r.depth[c] - 0.4).abs() < 1e-6);
        assert_eq!(r.object_at(80, 60), Some(0));
        assert!((r.cos_incidence[c] - 1.0).abs() < 1e-6);
        assert!((r.normal[c][2] + 1.0).abs() < 1e-6, "top faces the camera");
        assert!(
            (r.depth[0] - 0.5).abs() < 1e-6,
            "corner sees the table at z = 0.5"
        );
        assert_eq!(r.surface[0], SURFACE_TABLE);
        let p = pixel_to_base(&k, &down_camera(0.5), 80.0, 60.0, 0.4);
        assert!((p[2] - 0.1).abs() < 1e-9);
    }
}
