//! Image output and Cornell-format dataset export.
//!
//! A Cornell sample `pcdNNNN` is written as
//! * `pcdNNNNd.tiff`: the depth frame, one f32 channel in metres (holes as
//!   the noise model's hole value, NaN by default);
//! * `pcdNNNNcpos.txt`: ground-truth grasp rectangles, four lines `x y`
//!   (x = column, y = row) per rectangle; the first two corners run along the
//!   closing line, as in the Cornell data and `tfgrasp_core::grasp::Grasp::corners`;
//! * `pcdNNNNr.png`: a shaded render (colour per object);
//! * `pcdNNNNscene.json`: the true scene (not part of the Cornell format).
//!
//! `NNNN` is the scene index (`cfg.seed + NNNN` is its seed). Scenes without
//! any valid ground-truth grasp are skipped.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::geom::{add_scaled, Mat4, Vec3};
use super::grasp::{GraspPose, DESCENT_M, TIP_CLEARANCE_M};
use super::render::{Render, SURFACE_NONE, SURFACE_OBJECT0, SURFACE_TABLE};
use super::scene::Shape;
use super::score::{score_with_geometry, ScoreParams};
use super::{DepthImage, Frame, SimConfig, SimError, Simulator};
use crate::camera::Intrinsics;
use crate::camera::PixelGrasp;

fn output_err(path: &Path, e: impl std::fmt::Display) -> SimError {
    SimError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Creates `dir` (and parents).
pub fn create_dir(dir: &Path) -> Result<(), SimError> {
    std::fs::create_dir_all(dir).map_err(|e| output_err(dir, e))
}

/// Writes a depth frame as a single-channel 32-bit float TIFF (metres).
pub fn write_depth_tiff(depth: &DepthImage, path: &Path) -> Result<(), SimError> {
    let file = File::create(path).map_err(|e| output_err(path, e))?;
    let mut enc =
        tiff::encoder::TiffEncoder::new(BufWriter::new(file)).map_err(|e| output_err(path, e))?;
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(
        depth.width as u32,
        depth.height as u32,
        &depth.metres,
    )
    .map_err(|e| output_err(path, e))
}

/// A ground-truth grasp derived from the true geometry.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Object index.
    pub target: usize,
    /// Base-frame grasp (scored successful on the true scene).
    pub pose: GraspPose,
    /// The grasp in image pixels (quality 1), jaw size = length / 2.
    pub pixel: PixelGrasp,
    /// Rectangle corners `[col, row]`, Cornell order.
    pub corners: [[f32; 2]; 4],
}

/// Candidate antipodal grasps of one shape in its local frame:
/// `(centre (x, y), closing angle about z, width along it, line z, rectangle z)`.
fn candidates(shape: &Shape) -> Vec<([f64; 2], f64, f64, f64, f64)> {
    use std::f64::consts::PI;
    let line_z = |h: f64| h - (h - TIP_CLEARANCE_M).clamp(0.0, DESCENT_M);
    let fan = |w: f64, z: f64, zr: f64| -> Vec<_> {
        (0..6)
            .map(|i| ([0.0, 0.0], i as f64 * PI / 6.0, w, z, zr))
            .collect()
    };
    match *shape {
        Shape::Box { size: [x, y, h] } => {
            let mut v = Vec::new();
            for f in [-0.25, 0.0, 0.25] {
                v.push(([0.0, f * y], 0.0, x, line_z(h), h));
                v.push(([f * x, 0.0], PI / 2.0, y, line_z(h), h));
            }
            v
        }
        Shape::Cylinder { radius, height } => fan(2.0 * radius, line_z(height), height),
        Shape::Sphere { radius } => fan(2.0 * radius, radius, radius),
        Shape::LShape {
            length_x,
            length_y,
            width,
            height,
        } => {
            let (x0, y0) = (-length_x / 2.0, -length_y / 2.0);
            let mut v = Vec::new();
            for f in [0.35, 0.65, 0.9] {
                let x = x0 + width + f * (length_x - width);
                v.push((
                    [x, y0 + width / 2.0],
                    PI / 2.0,
                    width,
                    line_z(height),
                    height,
                ));
                let y = y0 + width + f * (length_y - width);
                v.push(([x0 + width / 2.0, y], 0.0, width, line_z(height), height));
            }
            v
        }
        Shape::Mug {
            radius,
            height,
            wall,
        } => {
            let mut v = fan(2.0 * radius, line_z(height), height);
            for i in 1..8 {
                let phi = i as f64 * PI / 4.0; // skip the handle at phi = 0
                let r = radius - wall / 2.0;
                v.push((
                    [r * phi.cos(), r * phi.sin()],
                    phi,
                    wall,
                    line_z(height),
                    height,
                ));
            }
            v
        }
    }
}

/// Wraps a line angle into `(-pi/2, pi/2]`.
fn wrap_line_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let mut a = a % PI;
    if a > PI / 2.0 {
        a -= PI;
    } else if a <= -PI / 2.0 {
        a += PI;
    }
    a
}

/// Projects a base-frame point to `[col, row]`.
fn project(k: &Intrinsics, camera: &Mat4, p: Vec3) -> Option<[f64; 2]> {
    let local = camera.inverse_vector(super::geom::sub(p, camera.origin()));
    k.project(local)
}

/// Ground-truth grasps for a frame: per object, antipodal grasps across its
/// narrow dimensions (boxes: across each side at three places; cylinders and
/// spheres: six diameters; L-shapes: across each arm; mugs: six diameters and
/// seven rim grasps away from the handle), with opening = width + 1 cm,
/// kept only if they succeed on the true scene with `params`, their centre
/// pixel sees the object and their rectangle lies inside the image.
pub fn ground_truth(frame: &Frame, k: &Intrinsics, params: &ScoreParams) -> Vec<GroundTruth> {
    let geometry = frame.scene.geometry();
    let mut out = Vec::new();
    for (i, obj) in frame.scene.objects.iter().enumerate() {
        let pose = obj.pose();
        for (c, theta, width, z_line, z_rect) in candidates(&obj.shape) {
            let dir = pose.vector([theta.cos(), theta.sin(), 0.0]);
            let opening = (width + 0.01).min(params.max_opening_m);
            let grasp = GraspPose {
                centre_m: pose.point([c[0], c[1], z_line]),
                closing_dir: dir,
                approach: [0.0, 0.0, -1.0],
                opening_m: opening,
            };
            if !score_with_geometry(frame.scene.table_z, &geometry, &grasp, params).success {
                continue;
            }
            let top = pose.point([c[0], c[1], z_rect]);
            let (Some(pc), Some(p1), Some(p2)) = (
                project(k, &frame.camera, top),
                project(k, &frame.camera, add_scaled(top, dir, -opening / 2.0)),
                project(k, &frame.camera, add_scaled(top, dir, opening / 2.0)),
            ) else {
                continue;
            };
            let (col, row) = (pc[0].round(), pc[1].round());
            if !(0.0..frame.render.width as f64).contains(&col)
                || !(0.0..frame.render.height as f64).contains(&row)
                || frame.render.object_at(col as usize, row as usize) != Some(i)
            {
                continue;
            }
            let (dc, dr) = (p2[0] - p1[0], p2[1] - p1[1]);
            let length = (dc * dc + dr * dr).sqrt();
            let angle = wrap_line_angle((-dr).atan2(dc));
            let g = tfgrasp_core::grasp::Grasp {
                row: pc[1] as f32,
                col: pc[0] as f32,
                angle: angle as f32,
                length: length as f32,
                jaw: length as f32 / 2.0,
                quality: 1.0,
            };
            let corners = g.corners().map(|[r, c]| [c, r]);
            let inside = corners.iter().all(|&[c, r]| {
                c >= 0.0 && r >= 0.0 && c <= (k.width - 1) as f32 && r <= (k.height - 1) as f32
            });
            if !inside {
                continue;
            }
            let pixel = PixelGrasp {
                row: g.row,
                col: g.col,
                angle: g.angle,
                length: g.length,
                quality: 1.0,
            };
            out.push(GroundTruth {
                target: i,
                pose: grasp,
                pixel,
                corners,
            });
        }
    }
    out
}

/// Just the pixel grasps of [`ground_truth`].
pub fn ground_truth_grasps(frame: &Frame, k: &Intrinsics, params: &ScoreParams) -> Vec<PixelGrasp> {
    ground_truth(frame, k, params)
        .into_iter()
        .map(|g| g.pixel)
        .collect()
}

/// Formats rectangles as Cornell `cpos.txt` text.
pub fn cpos_text(gts: &[GroundTruth]) -> String {
    let mut s = String::new();
    for g in gts {
        for [c, r] in g.corners {
            s.push_str(&format!("{c:.2} {r:.2}\n"));
        }
    }
    s
}

const PALETTE: [[u8; 3]; 6] = [
    [230, 90, 70],
    [70, 150, 230],
    [90, 200, 110],
    [230, 190, 60],
    [170, 100, 220],
    [60, 200, 200],
];

/// Writes a shaded RGB render (table grey, objects coloured, Lambert shading
/// with the light at the camera).
pub fn write_shaded_png(r: &Render, path: &Path) -> Result<(), SimError> {
    let mut buf = Vec::with_capacity(r.width * r.height * 3);
    for i in 0..r.width * r.height {
        let base = match r.surface[i] {
            SURFACE_NONE => [0, 0, 0],
            SURFACE_TABLE => [170, 160, 150],
            id => PALETTE[(id - SURFACE_OBJECT0) as usize % PALETTE.len()],
        };
        let shade = 0.25 + 0.75 * r.cos_incidence[i];
        buf.extend(base.iter().map(|&c| (c as f32 * shade) as u8));
    }
    save_rgb(buf, r.width, r.height, path)
}

fn save_rgb(buf: Vec<u8>, w: usize, h: usize, path: &Path) -> Result<(), SimError> {
    let img = image::RgbImage::from_raw(w as u32, h as u32, buf)
        .ok_or_else(|| output_err(path, "image buffer size mismatch"))?;
    img.save(path).map_err(|e| output_err(path, e))
}

fn draw_line(buf: &mut [u8], w: usize, h: usize, a: [f32; 2], b: [f32; 2], colour: [u8; 3]) {
    let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).clamp(1, 10_000);
    for s in 0..=steps {
        let t = s as f32 / steps as f32;
        let (c, r) = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]));
        if c >= 0.0 && r >= 0.0 && (c as usize) < w && (r as usize) < h {
            let i = (r as usize * w + c as usize) * 3;
            buf[i..i + 3].copy_from_slice(&colour);
        }
    }
}

/// Writes `depth` as a grey PNG (near = bright, holes dark blue) with the
/// grasp's rectangle drawn: jaw plates red, sides yellow, and the closing
/// line green for a success, magenta for a failure.
pub fn draw_frame(
    depth: &DepthImage,
    grasp: Option<&PixelGrasp>,
    success: bool,
    path: &Path,
) -> Result<(), SimError> {
    let valid = depth
        .metres
        .iter()
        .copied()
        .filter(|d| d.is_finite() && *d > 0.0);
    let (lo, hi) = valid.fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), d| {
        (l.min(d), h.max(d))
    });
    let span = if hi > lo { hi - lo } else { 1.0 };
    let mut buf = Vec::with_capacity(depth.metres.len() * 3);
    for &d in &depth.metres {
        if d.is_finite() && d > 0.0 {
            let g = (255.0 * (1.0 - (d - lo) / span) * 0.8 + 40.0) as u8;
            buf.extend([g, g, g]);
        } else {
            buf.extend([0, 0, 90]);
        }
    }
    if let Some(g) = grasp {
        let core = tfgrasp_core::grasp::Grasp {
            row: g.row,
            col: g.col,
            angle: g.angle,
            length: g.length,
            jaw: g.length / 2.0,
            quality: g.quality,
        };
        let c = core.corners().map(|[r, c]| [c, r]);
        let (w, h) = (depth.width, depth.height);
        draw_line(&mut buf, w, h, c[0], c[1], [240, 220, 40]);
        draw_line(&mut buf, w, h, c[2], c[3], [240, 220, 40]);
        draw_line(&mut buf, w, h, c[0], c[3], [230, 30, 30]);
        draw_line(&mut buf, w, h, c[1], c[2], [230, 30, 30]);
        let (s, co) = (g.angle.sin(), g.angle.cos());
        let half = g.length / 2.0;
        let line = if success {
            [40, 220, 60]
        } else {
            [230, 40, 230]
        };
        draw_line(
            &mut buf,
            w,
            h,
            [g.col - half * co, g.row + half * s],
            [g.col + half * co, g.row - half * s],
            line,
        );
    }
    save_rgb(buf, depth.width, depth.height, path)
}

/// What [`export_dataset`] wrote.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExportSummary {
    /// Samples written.
    pub samples: usize,
    /// Rectangles written in total.
    pub rectangles: usize,
    /// Scenes skipped because no ground-truth grasp was valid.
    pub skipped: usize,
}

/// Writes `cfg.scenes` scenes into `dir` as Cornell-format samples (see the module docs).
pub fn export_dataset(cfg: &SimConfig, dir: &Path) -> Result<ExportSummary, SimError> {
    let sim = Simulator::new(cfg)?;
    create_dir(dir)?;
    let mut summary = ExportSummary {
        samples: 0,
        rectangles: 0,
        skipped: 0,
    };
    for index in 0..cfg.scenes {
        let frame = sim.frame(index);
        let gts = ground_truth(&frame, &cfg.intrinsics, &cfg.score);
        if gts.is_empty() {
            summary.skipped += 1;
            continue;
        }
        let stem = dir.join(format!("pcd{index:04}"));
        let with = |suffix: &str| std::path::PathBuf::from(format!("{}{suffix}", stem.display()));
        write_depth_tiff(&frame.depth, &with("d.tiff"))?;
        let cpos = with("cpos.txt");
        let mut f = File::create(&cpos).map_err(|e| output_err(&cpos, e))?;
        f.write_all(cpos_text(&gts).as_bytes())
            .map_err(|e| output_err(&cpos, e))?;
        write_shaded_png(&frame.render, &with("r.png"))?;
        let scene_path = with("scene.json");
        frame.scene.save(&scene_path)?;
        summary.samples += 1;
        summary.rectangles += gts.len();
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exported_samples_reread_with_sensible_rectangles() {
        let dir = std::env::temp_dir().join(format!("tfgrasp-export-{}", std::process::id()));
        let cfg = SimConfig {
            scenes: 3,
            seed: 5,
            ..Default::default()
        };
        let summary = export_dataset(&cfg, &dir).unwrap();
        assert!(summary.samples >= 1, "{summary:?}");
        let mut checked = 0;
        for index in 0..3 {
            let stem = dir.join(format!("pcd{index:04}"));
            let tiff = std::path::PathBuf::from(format!("{}d.tiff", stem.display()));
            if !tiff.exists() {
                continue;
            }
            let depth = crate::frame::load_depth(&tiff).unwrap();
            assert_eq!((depth.width, depth.height), (640, 480));
            let valid: Vec<f32> = depth
                .metres
                .iter()
                .copied()
                .filter(|d| d.is_finite())
                .collect();
            assert!(valid.len() > 640 * 480 * 9 / 10);
            assert!(valid.iter().all(|&d| (0.3..0.7).contains(&d)));
            let text = std::fs::read_to_string(format!("{}cpos.txt", stem.display())).unwrap();
            let pts: Vec<[f32; 2]> = text
                .lines()
                .map(|l| {
                    let v: Vec<f32> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
                    [v[0], v[1]]
                })
                .collect();
            assert!(!pts.is_empty() && pts.len().is_multiple_of(4));
            for rect in pts.chunks(4) {
                let len = |a: [f32; 2], b: [f32; 2]| {
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
                };
                let (l, jaw) = (len(rect[0], rect[1]), len(rect[1], rect[2]));
                // Openings of 1.4–8 cm at ~0.45–0.55 m: roughly 15–110 px.
                assert!((10.0..=120.0).contains(&l), "length {l}");
                assert!((jaw - l / 2.0).abs() < 0.1, "jaw {jaw} vs {l}");
                // The rectangle centre sees a surface nearer than the table.
                let c = [
                    (rect[0][0] + rect[2][0]) / 2.0,
                    (rect[0][1] + rect[2][1]) / 2.0,
                ];
                let table = depth.get(2, 2).unwrap_or(f32::NAN); // (row, col)
                let d = depth.robust_depth(c[0] as f64, c[1] as f64).unwrap();
                assert!(
                    table.is_nan() || (d as f32) < table,
                    "centre depth {d} vs table {table}"
                );
                for p in rect {
                    assert!(p[0] >= 0.0 && p[0] < 640.0 && p[1] >= 0.0 && p[1] < 480.0);
                }
            }
            checked += 1;
        }
        assert_eq!(checked, summary.samples);
        std::fs::remove_dir_all(&dir).ok();
    }
}
