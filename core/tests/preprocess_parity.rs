//! `prepare_depth` / `prepare_rgb` against the reference's `input` tensors, and the
//! table-surface normalisation against the trainer's.
//!
//! Needs the shared fixtures: `$TFGRASP_SHARED` or `<workspace>/../shared`. Fails (does
//! not skip) when they are missing.

use tfgrasp_core::config::{IMAGE_SIZE, MAP_PIXELS};
use tfgrasp_core::preprocess::{prepare_depth, prepare_rgb, Crop, DepthFrame, RgbFrame};
use tfgrasp_core::table::TableSurface;
use tfgrasp_core::DepthNorm;
use tfgrasp_testdata::shared;

/// Largest difference allowed in the normalised input: numpy solves the least
/// squares by SVD, the core by the normal equations, both in f64; what differs
/// is far below an f32 step of the ~0.1 m values (~7e-9).
const INPUT_TOLERANCE: f32 = 1e-6;
/// Largest difference allowed in the surface's depth (metres).
const SURFACE_TOLERANCE: f64 = 1e-7;

fn read(path: &std::path::Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

fn tensor_f32(st: &safetensors::SafeTensors<'_>, name: &str) -> (Vec<usize>, Vec<f32>) {
    let t = st
        .tensor(name)
        .unwrap_or_else(|e| panic!("tensor {name}: {e}"));
    assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name} dtype");
    let v = t
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    (t.shape().to_vec(), v)
}

fn load_depth(path: &std::path::Path) -> (Vec<f32>, usize, usize) {
    // `image` does not decode single-channel f32 TIFFs; its `tiff` decoder does.
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(file))
        .unwrap_or_else(|e| panic!("decode {}: {e}", path.display()));
    let (w, h) = dec.dimensions().expect("tiff dimensions");
    match dec.read_image().expect("tiff pixels") {
        tiff::decoder::DecodingResult::F32(v) => (v, w as usize, h as usize),
        _ => panic!("{}: not a f32 TIFF", path.display()),
    }
}

fn load_rgb(path: &std::path::Path) -> (Vec<u8>, usize, usize) {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("decode {}: {e}", path.display()))
        .into_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    (img.into_raw(), w, h)
}

#[test]
fn depth_and_rgb_match_the_reference_inputs() {
    let shared = shared();
    let cornell = shared.join("data/cornell/01");
    let mut checked = 0;
    let mut worst_depth = 0f32;
    let mut worst_rgb = 0f32;
    for folder in [
        "random_c24_rgbd",
        "trained_c24_d_cornell01",
        "trained_c48_d_cornell01",
    ] {
        let dir = shared.join("reference").join(folder);
        let meta: serde_json::Value =
            serde_json::from_slice(&read(&dir.join("meta.json"))).expect("meta.json");
        let samples = meta["samples"].as_object().expect("samples");
        for (sample, info) in samples {
            let act = dir.join(format!("{sample}_activations.safetensors"));
            let bytes = read(&act);
            let st = safetensors::SafeTensors::deserialize(&bytes).expect("safetensors");
            let (shape, input) = tensor_f32(&st, "input");
            assert_eq!(&shape[2..], &[224, 224]);
            let chans = shape[1];
            let crop = Crop {
                top: info["crop"]["top"].as_u64().unwrap() as usize,
                left: info["crop"]["left"].as_u64().unwrap() as usize,
            };
            let centre = info["crop"]["center_row_col"].as_array().unwrap();
            assert_eq!(
                Crop::around(
                    centre[0].as_i64().unwrap(),
                    centre[1].as_i64().unwrap(),
                    640,
                    480
                ),
                Ok(crop),
                "{folder}/{sample}: crop rule"
            );

            let (depth, w, h) = load_depth(&cornell.join(format!("{sample}d.tiff")));
            let holes = depth
                .iter()
                .filter(|d| !d.is_finite() || **d == 0.0)
                .count();
            println!("{sample}d.tiff: {w}x{h}, {holes} hole pixels in the whole frame");
            let mut out = vec![0f32; MAP_PIXELS];
            let stats = prepare_depth(
                &DepthFrame::Metres {
                    data: &depth,
                    width: w,
                    height: h,
                },
                crop,
                DepthNorm::Mean,
                &mut out,
            )
            .unwrap();
            assert_eq!(stats.filled, 0, "{sample}: holes in the crop");
            let err = out
                .iter()
                .zip(&input[..MAP_PIXELS])
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            println!("{folder}/{sample}: depth max-abs error {err:e}");
            assert!(err <= 1e-5, "{folder}/{sample}: depth error {err}");
            worst_depth = worst_depth.max(err);

            if chans == 4 {
                let (rgb, w, h) = load_rgb(&cornell.join(format!("{sample}r.png")));
                let mut out = vec![0f32; 3 * MAP_PIXELS];
                prepare_rgb(
                    &RgbFrame {
                        data: &rgb,
                        width: w,
                        height: h,
                    },
                    crop,
                    &mut out,
                )
                .unwrap();
                let err = out
                    .iter()
                    .zip(&input[MAP_PIXELS..])
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                println!("{folder}/{sample}: rgb max-abs error {err:e}");
                assert!(err <= 1e-5, "{folder}/{sample}: rgb error {err}");
                worst_rgb = worst_rgb.max(err);
            } else {
                assert_eq!(chans, 1);
            }
            checked += 1;
        }
    }
    println!("worst depth error {worst_depth:e}, worst rgb error {worst_rgb:e}");
    assert_eq!(checked, 8);
}

/// The Cornell depth frames are already inpainted: no NaN, infinite or zero pixels.
#[test]
fn cornell_tiffs_have_no_holes() {
    let dir = shared().join("data/cornell/01");
    let mut files = 0;
    let mut holes = 0;
    for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "tiff") {
            let (d, _, _) = load_depth(&path);
            let n = d.iter().filter(|d| !d.is_finite() || **d == 0.0).count();
            if n > 0 {
                println!("{}: {n} holes", path.display());
            }
            holes += n;
            files += 1;
        }
    }
    println!("{files} tiffs, {holes} hole pixels");
    assert!(files > 0);
    assert_eq!(holes, 0);
}

/// `DepthNorm::TableSurface` against the trainer's `data.normalise` with the
/// table-surface input (`weights/train/table_fixture.py` wrote the fixture from
/// real Cornell crops): the engine prepares the input the networks were trained on.
#[test]
fn table_surface_input_matches_the_trainer() {
    let fixture: serde_json::Value =
        serde_json::from_str(include_str!("fixtures/table_surface.json")).expect("fixture parses");
    let crops = fixture["crops"].as_array().expect("crops");
    assert!(crops.len() >= 4);
    let dir = shared().join("data/cornell/01");
    for crop in crops {
        let sample = crop["sample"].as_str().unwrap();
        let at = |k: &str| crop[k].as_u64().unwrap() as usize;
        let (top, left, step) = (at("top"), at("left"), at("step"));
        let (depth, width, height) = load_depth(&dir.join(format!("{sample}d.tiff")));
        let frame = DepthFrame::Metres {
            data: &depth,
            width,
            height,
        };
        let mut out = vec![0f32; MAP_PIXELS];
        let stats = prepare_depth(
            &frame,
            Crop { top, left },
            DepthNorm::TableSurface,
            &mut out,
        )
        .unwrap();
        assert_eq!(
            stats.filled, 0,
            "{sample}: the fixture's crops have no holes"
        );

        let want: Vec<f32> = crop["input"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        let got: Vec<f32> = (0..IMAGE_SIZE)
            .step_by(step)
            .flat_map(|r| (0..IMAGE_SIZE).step_by(step).map(move |c| (r, c)))
            .map(|(r, c)| out[r * IMAGE_SIZE + c])
            .collect();
        assert_eq!(got.len(), want.len(), "{sample}");
        let worst = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        println!("{sample}: largest input difference {worst:e}");
        assert!(worst <= INPUT_TOLERANCE, "{sample}: {worst}");
        // The input is the objects' relief over the table: some of it stands
        // clear of 0 (pcd0177's object, the flattest, rises 7 mm).
        assert!(
            want.iter().any(|v| v.abs() > 0.005),
            "{sample}: a flat crop"
        );
        let mean = out.iter().map(|&v| v as f64).sum::<f64>() / MAP_PIXELS as f64;
        let want_mean = crop["input_mean"].as_f64().unwrap();
        assert!(
            (mean - want_mean).abs() < 1e-6,
            "{sample}: mean {mean} vs {want_mean}"
        );

        let raw: Vec<f32> = (0..MAP_PIXELS)
            .map(|i| depth[(top + i / IMAGE_SIZE) * width + left + i % IMAGE_SIZE])
            .collect();
        let fit = TableSurface::fit(raw.as_slice().try_into().unwrap());
        let last = IMAGE_SIZE - 1;
        let corners = [(0, 0), (0, last), (last, 0), (last, last)];
        for ((r, c), want) in corners
            .iter()
            .zip(crop["surface_corners"].as_array().unwrap())
        {
            let (got, want) = (fit.at(*r, *c), want.as_f64().unwrap());
            assert!(
                (got - want).abs() < SURFACE_TOLERANCE,
                "{sample} ({r}, {c}): {got} vs {want}"
            );
        }
    }
}
