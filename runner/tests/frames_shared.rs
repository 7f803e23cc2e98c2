//! Frame decoding on the shared Cornell and Jacquard data. The data lives
//! outside the repository (`$TFGRASP_SHARED`, default `../../shared` from the
//! runner crate); these tests fail, not skip, when it is missing.

use std::path::PathBuf;

use tfgrasp::frame::{load_depth, DepthImage};
use tfgrasp_testdata::shared;

/// Valid-pixel count and (min, median, max) depth.
fn stats(img: &DepthImage) -> (usize, f32, f32, f32) {
    let mut valid: Vec<f32> = img
        .metres
        .iter()
        .copied()
        .filter(|d| d.is_finite())
        .collect();
    valid.sort_by(f32::total_cmp);
    (
        valid.len(),
        valid[0],
        valid[valid.len() / 2],
        valid[valid.len() - 1],
    )
}

#[test]
fn cornell_tiff_decodes_with_plausible_depths() {
    let path = shared().join("data/cornell/01/pcd0100d.tiff");
    let img = load_depth(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!((img.width, img.height), (640, 480));
    let (valid, min, median, max) = stats(&img);
    eprintln!("cornell: {valid} valid, min {min} median {median} max {max}");
    // This file is already hole-filled: every pixel is valid. Its depths run
    // 0.03..2.03 m with the median at 1.20 m (not 0.5..0.8 m as first expected).
    assert_eq!(valid, 640 * 480);
    assert!((1.0..=1.4).contains(&median), "median {median} m");
    assert!(min > 0.0 && max < 2.5, "range {min}..{max} m");
    // Exact samples, read independently from the raw strip (f32 LE at 368).
    for (row, col, bits) in [
        (0, 0, 1072893721u32),
        (240, 320, 1066524426),
        (479, 639, 1065723400),
        (100, 500, 1069982778),
    ] {
        assert_eq!(
            img.get(row, col),
            Some(f32::from_bits(bits)),
            "({row}, {col})"
        );
    }
}

#[test]
fn jacquard_lzw_tiff_decodes() {
    let root = shared().join("data/jacquard");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&root)
        .unwrap_or_else(|e| panic!("{}: {e}", root.display()))
        .flatten()
        .map(|scene| {
            scene.path().join(format!(
                "0_{}_perfect_depth.tiff",
                scene.file_name().to_string_lossy()
            ))
        })
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(
        !files.is_empty(),
        "no Jacquard depth tiffs under {}",
        root.display()
    );
    for path in files.iter().take(3) {
        let img = load_depth(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!((img.width, img.height), (1024, 1024));
        let (valid, min, median, max) = stats(&img);
        eprintln!(
            "{}: {valid} valid, min {min} median {median} max {max}",
            path.display()
        );
        assert!(valid > 1024 * 1024 / 2);
        assert!(min > 0.1 && max < 5.0, "range {min}..{max} m");
    }
}
