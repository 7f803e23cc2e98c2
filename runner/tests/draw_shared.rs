//! Drawing on a real Cornell frame. Writes the picture to `$TFGRASP_DRAW_OUT`
//! (default: the temp dir) for a person to look at; fails when the shared data
//! (`$TFGRASP_SHARED`, default `../../shared` from the runner crate) is missing.

use std::path::PathBuf;

use tfgrasp::draw::{colourise_depth, draw_grasps, save_png, DrawGrasp, JAW_COLOUR};
use tfgrasp::frame::{load_depth, load_rgb, RgbImage};
use tfgrasp_core::preprocess::Crop;
use tfgrasp_testdata::shared;

/// The network window of pcd0100 at the reference's crop (centre row 302, col 285).
const PCD0100_WINDOW: Crop = Crop {
    top: 190,
    left: 173,
};

/// The first positive rectangle of `pcd0100cpos.txt`, corners as `(row, col)`
/// (the file writes `x y`, i.e. column first).
fn first_positive_rectangle() -> [[f32; 2]; 4] {
    let path = shared().join("data/cornell/01/pcd0100cpos.txt");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let pts: Vec<[f32; 2]> = text
        .lines()
        .take(4)
        .map(|l| {
            let v: Vec<f32> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            [v[1], v[0]]
        })
        .collect();
    [pts[0], pts[1], pts[2], pts[3]]
}

/// The grasp of a rectangle, as the reference's `GraspRectangle.as_grasp`.
fn as_grasp(p: [[f32; 2]; 4], quality: f32) -> DrawGrasp {
    let (dr, dc) = (p[1][0] - p[0][0], p[1][1] - p[0][1]);
    let (dr2, dc2) = (p[2][0] - p[1][0], p[2][1] - p[1][1]);
    let pi = std::f32::consts::PI;
    DrawGrasp {
        row: p.iter().map(|q| q[0]).sum::<f32>() / 4.0,
        col: p.iter().map(|q| q[1]).sum::<f32>() / 4.0,
        angle: ((-dr).atan2(dc) + pi / 2.0).rem_euclid(pi) - pi / 2.0,
        length: dr.hypot(dc),
        jaw: dr2.hypot(dc2),
        quality,
    }
}

#[test]
fn cornell_frame_with_grasps_draws_the_annotated_rectangle() {
    let depth = load_depth(&shared().join("data/cornell/01/pcd0100d.tiff")).unwrap();
    let rect = first_positive_rectangle();
    let best = as_grasp(rect, 0.9);
    // The drawing rule gives back the annotated corners, in order.
    for (got, want) in best.corners().iter().zip(&rect) {
        assert!(
            (got[0] - want[0]).abs() < 0.6 && (got[1] - want[1]).abs() < 0.6,
            "corner {got:?} vs annotation {want:?}"
        );
    }
    let grasps = [
        best,
        DrawGrasp {
            row: 250.0,
            col: 330.0,
            angle: 0.8,
            length: 60.0,
            jaw: 30.0,
            quality: 0.4,
        },
        // Partly outside the frame: clipped.
        DrawGrasp {
            row: 5.0,
            col: 630.0,
            angle: -0.4,
            length: 80.0,
            jaw: 40.0,
            quality: 0.1,
        },
    ];
    let out = std::env::var_os("TFGRASP_DRAW_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("tfgrasp-draw-test.png"));

    let mut img = colourise_depth(&depth, Some(PCD0100_WINDOW));
    draw_grasps(&mut img, &grasps);
    // The jaw edge at the annotation's first end is drawn.
    let mid = [
        (rect[3][0] + rect[0][0]) / 2.0,
        (rect[3][1] + rect[0][1]) / 2.0,
    ];
    assert_eq!(
        img.get(mid[0].round() as usize, mid[1].round() as usize),
        Some(JAW_COLOUR)
    );
    save_png(&img, &out).unwrap();
    assert_eq!(load_rgb(&out).unwrap(), img);

    // The same grasps on the RGB image.
    let mut rgb = load_rgb(&shared().join("data/cornell/01/pcd0100r.png")).unwrap();
    rgb.check_matches(&depth).unwrap();
    draw_grasps(&mut rgb, &grasps);
    save_png(&rgb, &out.with_extension("rgb.png")).unwrap();
}

/// Colour distance (sum of channel differences) between two pixels of `img`.
fn colour_distance(img: &RgbImage, a: (usize, usize), b: (usize, usize)) -> i32 {
    let (pa, pb) = (img.get(a.0, a.1).unwrap(), img.get(b.0, b.1).unwrap());
    pa.iter()
        .zip(&pb)
        .map(|(x, y)| (i32::from(*x) - i32::from(*y)).abs())
        .sum()
}

#[test]
fn cornell_object_stands_out_when_coloured_by_the_window() {
    let depth = load_depth(&shared().join("data/cornell/01/pcd0100d.tiff")).unwrap();
    let rect = first_positive_rectangle();
    // The annotated grasp's centre lies on the object; the window's top-left corner
    // is table.
    let object = (
        (rect.iter().map(|p| p[0]).sum::<f32>() / 4.0).round() as usize,
        (rect.iter().map(|p| p[1]).sum::<f32>() / 4.0).round() as usize,
    );
    let table = (PCD0100_WINDOW.top + 10, PCD0100_WINDOW.left + 10);
    let whole = colour_distance(&colourise_depth(&depth, None), object, table);
    let window = colour_distance(
        &colourise_depth(&depth, Some(PCD0100_WINDOW)),
        object,
        table,
    );
    println!("object vs table colour distance: whole-frame range {whole}, window range {window}");
    assert!(
        window > 150 && window > 3 * whole,
        "whole {whole}, window {window}"
    );
}
