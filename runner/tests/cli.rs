//! End-to-end tests of the `tfgrasp` binary: `detect`, `sim`, `bench` and
//! bad input.
//!
//! The model blobs are built here, into a temp dir, from the shared reference
//! checkpoints (`$TFGRASP_SHARED`, default `../../shared` from the runner
//! crate), so the tests do not depend on `weights/`. They fail, not skip, when
//! the shared data is missing. Run them with `--release`: the network is slow
//! in a debug build.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

use serde_json::Value;
use tfgrasp_core::points::POINT_COUNT;
use tfgrasp_core::preprocess::{prepare_depth, Crop, DepthFrame};
use tfgrasp_core::{DepthNorm, Model, Precision};
use tfgrasp_quantize::calibrate::{Calibrator, Method};
use tfgrasp_quantize::checkpoint;
use tfgrasp_quantize::convert::build_blob;
use tfgrasp_testdata::shared;

const BIN: &str = env!("CARGO_BIN_EXE_tfgrasp");

fn cornell(name: &str) -> PathBuf {
    shared().join("data/cornell/01").join(name)
}

/// This process's scratch directory.
fn temp_root() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("tfgrasp-cli-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        dir
    })
}

/// A fresh empty directory.
fn scratch(name: &str) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let dir = temp_root().join(format!("{}-{name}", N.fetch_add(1, Ordering::Relaxed)));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn reference_meta(folder: &str) -> Value {
    let path = shared().join("reference").join(folder).join("meta.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("meta.json")
}

/// Writes the blob of a reference checkpoint at `precision`; int8 is
/// calibrated (min-max) on Cornell pcd0100 and pcd0121 at their reference crops.
fn build_model(folder: &str, precision: Precision) -> PathBuf {
    let ck_path = shared().join("reference").join(folder).join("weights.pt");
    let (ck, cfg) = checkpoint::load_validated(&ck_path)
        .unwrap_or_else(|e| panic!("{}: {e}", ck_path.display()));
    let scales = (precision == Precision::Int8).then(|| {
        let f32_blob = build_blob(&ck, &cfg, Precision::F32, None).expect("f32 blob");
        let model = Model::from_bytes(f32_blob.as_bytes()).expect("f32 model");
        let meta = reference_meta(folder);
        let mut inputs = Vec::new();
        for id in ["pcd0100", "pcd0121"] {
            let depth = tfgrasp::frame::load_depth(&cornell(&format!("{id}d.tiff"))).unwrap();
            let crop = &meta["samples"][id]["crop"];
            let crop = Crop {
                top: crop["top"].as_u64().unwrap() as usize,
                left: crop["left"].as_u64().unwrap() as usize,
            };
            let frame = DepthFrame::Metres {
                data: &depth.metres,
                width: depth.width,
                height: depth.height,
            };
            let mut plane = vec![0f32; 224 * 224];
            prepare_depth(&frame, crop, DepthNorm::Mean, &mut plane).unwrap();
            inputs.push(plane);
        }
        let mut cal = Calibrator::default();
        cal.observe_inputs(&model, inputs.iter().map(Vec::as_slice))
            .expect("calibration");
        let scales = cal.scales(Method::MinMax);
        assert_eq!(scales.len(), POINT_COUNT);
        scales
    });
    let blob = build_blob(&ck, &cfg, precision, scales.as_deref()).expect("blob");
    let name = format!("{folder}.{precision:?}.tfg");
    let path = temp_root().join(name);
    std::fs::write(&path, blob.as_bytes()).expect("write blob");
    path
}

/// The trained embed-24 depth model at f32.
fn depth_model() -> &'static Path {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| build_model("trained_c24_d_cornell01", Precision::F32))
}

/// The trained embed-24 depth model at int8.
fn depth_model_int8() -> &'static Path {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| build_model("trained_c24_d_cornell01", Precision::Int8))
}

/// The random-weight RGB-D model at f32.
fn rgbd_model() -> &'static Path {
    static P: OnceLock<PathBuf> = OnceLock::new();
    P.get_or_init(|| build_model("random_c24_rgbd", Precision::F32))
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("run tfgrasp")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn ok(out: Output) -> Output {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        out.status.code(),
        stdout(&out),
        stderr(&out)
    );
    out
}

/// Checks that a run failed cleanly: exit 2, one `error: ...` line naming
/// `needle`, no panic.
fn fails_with(out: Output, needle: &str) {
    let err = stderr(&out);
    assert_eq!(
        out.status.code(),
        Some(2),
        "stdout: {}\nstderr: {err}",
        stdout(&out)
    );
    assert!(!err.contains("panicked"), "{err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one line expected: {err}");
    assert!(lines[0].starts_with("error: "), "{err}");
    assert!(
        err.to_lowercase().contains(&needle.to_lowercase()),
        "{needle:?} not in {err}"
    );
}

fn json_lines(out: &Output) -> Vec<Value> {
    stdout(out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The reference's top-1 grasp for pcd0100 in frame pixels, and the crop centre.
fn reference_top1() -> ((f64, f64), (i64, i64)) {
    let meta = reference_meta("trained_c24_d_cornell01");
    let sample = &meta["samples"]["pcd0100"];
    let crop = &sample["crop"];
    let centre = &crop["center_row_col"];
    let g = &sample["grasps_top5"][0];
    (
        (
            f(&g["row"]) + f(&crop["top"]),
            f(&g["col"]) + f(&crop["left"]),
        ),
        (centre[0].as_i64().unwrap(), centre[1].as_i64().unwrap()),
    )
}

fn check_top1_near_reference(model: &Path) {
    let ((ref_row, ref_col), (crow, ccol)) = reference_top1();
    let crop = format!("{crow},{ccol}");
    let frame = cornell("pcd0100d.tiff");
    let out = ok(run(&[
        "detect",
        "--model",
        s(model),
        s(&frame),
        "--crop",
        &crop,
        "--json",
    ]));
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 1);
    let v = &lines[0];
    assert_eq!(v["frame"], s(&frame));
    assert_eq!(v["crop"]["top"], 190);
    assert_eq!(v["crop"]["left"], 173);
    let grasps = v["grasps"].as_array().unwrap();
    assert!(!grasps.is_empty() && grasps.len() <= 5, "{v}");
    let top = &grasps[0];
    for key in ["row", "col", "angle", "length", "width", "quality"] {
        assert!(top[key].is_number(), "{key} in {top}");
    }
    assert!(
        top.get("camera").is_none(),
        "no intrinsics, no camera: {top}"
    );
    let (dr, dc) = (f(&top["row"]) - ref_row, f(&top["col"]) - ref_col);
    eprintln!(
        "top-1 ({}, {}) vs reference ({ref_row}, {ref_col})",
        top["row"], top["col"]
    );
    assert!(
        dr.abs() <= 3.0 && dc.abs() <= 3.0,
        "top-1 {top} vs reference ({ref_row}, {ref_col})"
    );
    // Strongest first.
    let q: Vec<f64> = grasps.iter().map(|g| f(&g["quality"])).collect();
    assert!(q.windows(2).all(|w| w[0] >= w[1]), "{q:?}");
}

#[test]
fn detect_top1_matches_the_reference_f32() {
    check_top1_near_reference(depth_model());
}

#[test]
fn detect_top1_matches_the_reference_int8() {
    check_top1_near_reference(depth_model_int8());
}

#[test]
fn detect_with_intrinsics_reports_camera_grasps() {
    let frame = cornell("pcd0100d.tiff");
    let out = ok(run(&[
        "detect",
        "--model",
        s(depth_model()),
        s(&frame),
        "--camera",
        "d435",
        "--grasps",
        "3",
        "--json",
    ]));
    let v = &json_lines(&out)[0];
    // Default crop: centred in 640x480.
    assert_eq!(v["crop"]["top"], 128);
    assert_eq!(v["crop"]["left"], 208);
    let grasps = v["grasps"].as_array().unwrap();
    assert!(!grasps.is_empty() && grasps.len() <= 3);
    for g in grasps {
        let c = &g["camera"];
        let z = f(&c["z"]);
        assert!((0.03..2.5).contains(&z), "{c}");
        // x from the pinhole model at the centre column.
        let x = (f(&g["col"]) - 320.0) * z / 615.0;
        assert!((f(&c["x"]) - x).abs() < 1e-4, "{g}");
        assert!((f(&c["yaw"]) - f(&g["angle"])).abs() < 1e-6);
        assert!((f(&c["opening"]) - f(&g["length"]) * z / 615.0).abs() < 1e-4);
    }
    // Text output with explicit intrinsics.
    let out = ok(run(&[
        "detect",
        "--model",
        s(depth_model()),
        s(&frame),
        "--intrinsics",
        "600,600,319.5,239.5",
    ]));
    let text = stdout(&out);
    assert!(text.contains("#1") && text.contains("camera x"), "{text}");
}

#[test]
fn detect_draws_frames_and_maps() {
    let dir = scratch("draw");
    let out_png = dir.join("out.png");
    let maps = dir.join("maps");
    let frame = cornell("pcd0100d.tiff");
    ok(run(&[
        "detect",
        "--model",
        s(depth_model()),
        s(&frame),
        "--draw",
        s(&out_png),
        "--maps",
        s(&maps),
    ]));
    let img = image::open(&out_png).expect("drawn png").to_rgb8();
    assert_eq!(img.dimensions(), (640, 480));
    // The grasp lines are drawn: some pixels carry the jaw colour.
    assert!(img.pixels().any(|p| p.0 == [255, 0, 255]));
    for name in ["quality", "angle", "width"] {
        let path = maps.join(format!("pcd0100d_{name}.png"));
        let map = image::open(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgb8();
        assert_eq!(map.dimensions(), (224, 224), "{name}");
    }
    // Several frames: the frame stem is appended to the --draw path.
    let two = dir.join("two.png");
    ok(run(&[
        "detect",
        "--model",
        s(depth_model()),
        s(&frame),
        s(&cornell("pcd0121d.tiff")),
        "--draw",
        s(&two),
        "--json",
    ]));
    for stem in ["pcd0100d", "pcd0121d"] {
        assert!(dir.join(format!("two_{stem}.png")).is_file(), "{stem}");
    }
    assert!(!two.exists());
}

#[test]
fn detect_rgbd_model_with_rgb() {
    let out = ok(run(&[
        "detect",
        "--model",
        s(rgbd_model()),
        s(&cornell("pcd0100d.tiff")),
        "--rgb",
        s(&cornell("pcd0100r.png")),
        "--json",
    ]));
    assert_eq!(json_lines(&out).len(), 1);
}

#[test]
fn default_model_comes_from_the_weights_env_dir() {
    let dir = scratch("weights");
    std::fs::copy(depth_model(), dir.join("tfgrasp_c24_d_table.int8.tfg")).unwrap();
    let out = Command::new(BIN)
        .args(["detect", s(&cornell("pcd0100d.tiff")), "--json"])
        .env("TFGRASP_WEIGHTS", &dir)
        .output()
        .unwrap();
    assert_eq!(json_lines(&ok(out)).len(), 1);
}

/// `--crop auto` centres the window where `focus::object_centre` puts it,
/// preferring objects the hand closes across when the camera is known.
#[test]
fn detect_crop_auto_centres_on_the_object_focus_picks() {
    let frame = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../docs/sample/sim_depth.png"
    ));
    let depth = tfgrasp::frame::load_depth(frame).unwrap();
    let k = tfgrasp::camera::Intrinsics::D435_640X480;
    let hand = tfgrasp::focus::Hand {
        fx: k.fx,
        max_width_m: tfgrasp::profile::ProfileParams::default().widest_object_m(),
    };
    for (camera, hand) in [(&["--camera", "d435"][..], Some(&hand)), (&[][..], None)] {
        let (row, col) =
            tfgrasp::focus::object_centre(&depth, hand).expect("objects in the sample");
        let crop_of = |crop: &str| {
            let args = [
                &[
                    "detect",
                    "--model",
                    s(depth_model()),
                    s(frame),
                    "--json",
                    "--crop",
                    crop,
                ][..],
                camera,
            ]
            .concat();
            json_lines(&ok(run(&args)))[0]["crop"].clone()
        };
        let auto = crop_of("auto");
        assert_eq!(auto, crop_of(&format!("{row},{col}")));
        assert_ne!(
            auto,
            json_lines(&ok(run(&[
                &["detect", "--model", s(depth_model()), s(frame), "--json"][..],
                camera
            ]
            .concat())))[0]["crop"]
        );
    }
}

/// With intrinsics `detect` plans as `sim` does: on the sample frame (default
/// model) its first
/// grasp is the one the simulator executes in the sample's scene, fitted grasps
/// come before the others, and `--no-profile-fit` reports the grasps as detected.
#[test]
fn detect_with_a_camera_reports_the_grasp_sim_executes() {
    let sample = |name: &str| {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../docs/sample")
            .join(name)
    };
    let (frame, scene) = (sample("sim_depth.png"), sample("sim_scene.json"));
    let grasps = |extra: &[&str]| -> Vec<Value> {
        let args = [
            &["detect", s(&frame), "--camera", "d435"][..],
            &["--crop", "auto", "--grasps", "32", "--json"],
            extra,
        ]
        .concat();
        json_lines(&ok(run(&args)))[0]["grasps"]
            .as_array()
            .unwrap()
            .clone()
    };
    let sim: Value = serde_json::from_str(
        stdout(&ok(run(&[
            "sim",
            "--scene",
            s(&scene),
            "--seed",
            "2",
            "--json",
        ])))
        .trim(),
    )
    .expect("sim json");
    let planned = &sim["per_scene"][0];
    let same = |g: &Value, p: &Value| {
        ["row", "col", "angle", "length", "quality"]
            .iter()
            .all(|k| (f(&g[*k]) - f(&p[*k])).abs() < 1e-3)
    };
    let fitted = grasps(&[]);
    assert!(
        same(&fitted[0], &planned["executed"]),
        "{fitted:?} {planned}"
    );
    assert_eq!(fitted[0]["fitted"], true);
    let flags: Vec<bool> = fitted
        .iter()
        .map(|g| g["fitted"].as_bool().unwrap())
        .collect();
    assert!(flags.windows(2).all(|w| w[0] >= w[1]), "{flags:?}");
    let detected = grasps(&["--no-profile-fit"]);
    assert!(
        same(&detected[0], &planned["detection"]),
        "{detected:?} {planned}"
    );
    assert!(detected.iter().all(|g| g.get("fitted").is_none()));
    assert_eq!(fitted.len(), detected.len());
    assert_ne!(
        planned["executed"], planned["detection"],
        "the fit moves this grasp"
    );
}

#[test]
fn sim_json_is_valid_and_reproducible() {
    let args = [
        "sim",
        "--model",
        s(depth_model()),
        "--scenes",
        "3",
        "--seed",
        "1",
        "--json",
    ];
    let first = ok(run(&args));
    let v: Value = serde_json::from_str(stdout(&first).trim()).expect("sim json");
    assert_eq!(v["scenes"], 3);
    assert_eq!(v["per_scene"].as_array().unwrap().len(), 3);
    let rate = f(&v["success_rate"]);
    assert!((0.0..=1.0).contains(&rate));
    assert_eq!(
        f(&v["successes"]) / 3.0,
        rate,
        "success_rate = successes / scenes"
    );
    let second = ok(run(&args));
    assert_eq!(stdout(&first), stdout(&second), "same seed, same result");
    // Text summary.
    let text = stdout(&ok(run(&[
        "sim",
        "--model",
        s(depth_model()),
        "--scenes",
        "2",
        "--seed",
        "4",
        "--no-noise",
    ])));
    assert!(text.contains("success rate"), "{text}");
}

#[test]
fn sim_crop_follows_the_scene_unless_fixed() {
    let scenes = |extra: &[&str]| -> Vec<Value> {
        let mut args = vec![
            "sim",
            "--model",
            s(depth_model()),
            "--scenes",
            "4",
            "--seed",
            "1",
        ];
        args.extend_from_slice(extra);
        args.push("--json");
        let v: Value = serde_json::from_str(stdout(&ok(run(&args))).trim()).expect("sim json");
        v["per_scene"].as_array().unwrap().clone()
    };
    let follow = scenes(&[]);
    let fixed = scenes(&["--fixed-crop"]);
    // The centred crop spans rows 128..352 and columns 208..432 of the 640x480 frame.
    let inside = |d: &Value| {
        (128.0..352.0).contains(&f(&d["row"])) && (208.0..432.0).contains(&f(&d["col"]))
    };
    let detections = |r: &[Value]| -> Vec<Value> {
        r.iter()
            .filter_map(|s| s.get("detection").filter(|d| !d.is_null()).cloned())
            .collect()
    };
    assert!(detections(&fixed).iter().all(inside));
    assert_ne!(detections(&follow), detections(&fixed));
}

#[test]
fn sim_exports_a_dataset_without_a_model() {
    let dir = scratch("export");
    let out = ok(run(&[
        "sim",
        "--scenes",
        "2",
        "--seed",
        "3",
        "--export-dataset",
        s(&dir),
        "--json",
    ]));
    let v: Value = serde_json::from_str(stdout(&out).trim()).unwrap();
    let samples = v["samples"].as_u64().unwrap();
    assert!(samples >= 1, "{v}");
    assert!(dir.join("pcd0000d.tiff").is_file() || dir.join("pcd0001d.tiff").is_file());
}

#[test]
fn bench_json_has_the_fields() {
    let out = ok(run(&[
        "bench",
        "--model",
        s(depth_model()),
        "--runs",
        "3",
        "--warmup",
        "1",
        "--json",
    ]));
    let v: Value = serde_json::from_str(stdout(&out).trim()).expect("bench json");
    let median = f(&v["median_ms"]);
    let p99 = f(&v["p99_ms"]);
    assert!(median > 0.0 && p99 >= median, "{v}");
    assert!(v["working_memory_bytes"].as_u64().unwrap() > 100_000);
    let stages = v["stages"].as_array().unwrap();
    let names: Vec<&str> = stages.iter().map(|s| s["name"].as_str().unwrap()).collect();
    for name in [
        "prepare",
        "patch_embed",
        "encoder0",
        "bottleneck",
        "decoder3",
        "heads",
        "detect",
    ] {
        assert!(names.contains(&name), "{name} in {names:?}");
    }
    assert!(stages.iter().all(|s| f(&s["median_ms"]) >= 0.0));
    let k = &v["kernels"];
    assert!(k["selected"].is_string());
    assert!(f(&k["portable_median_ms"]) > 0.0);
    assert!(f(&k["speedup_vs_portable"]) > 0.0);
    let sets = k["sets"].as_array().unwrap();
    assert_eq!(sets[0]["name"], "portable");
    assert_eq!(sets.last().unwrap()["name"], k["selected"]);
    let runs = v["runs_ms"].as_array().unwrap();
    assert_eq!(runs.len(), 3);
    assert!(runs.iter().all(|r| f(r) > 0.0));
}

#[test]
fn bench_selected_only_times_one_kernel_set() {
    let out = ok(run(&[
        "bench",
        "--model",
        s(depth_model()),
        "--runs",
        "2",
        "--warmup",
        "0",
        "--selected-only",
        "--json",
    ]));
    let v: Value = serde_json::from_str(stdout(&out).trim()).expect("bench json");
    let k = &v["kernels"];
    let sets = k["sets"].as_array().unwrap();
    assert_eq!(sets.len(), 1, "{v}");
    assert_eq!(sets[0]["name"], k["selected"]);
    assert_eq!(v["runs_ms"].as_array().unwrap().len(), 2);
    if k["selected"] != "portable" {
        assert!(k["portable_median_ms"].is_null() && k["speedup_vs_portable"].is_null());
    }
}

// ------------------------------------------------------------ bad input --

fn write_tiff_f32(path: &Path, width: u32, height: u32, data: &[f32]) {
    let file = std::fs::File::create(path).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(std::io::BufWriter::new(file)).unwrap();
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(width, height, data)
        .unwrap();
}

fn detect_depth_model(frame: &Path) -> Output {
    run(&["detect", "--model", s(depth_model()), s(frame)])
}

#[test]
fn bad_frames_exit_2_with_one_line() {
    let dir = scratch("bad");
    // Missing file.
    fails_with(
        detect_depth_model(&dir.join("missing.tiff")),
        "missing.tiff",
    );
    // Truncated TIFF.
    let bytes = std::fs::read(cornell("pcd0100d.tiff")).unwrap();
    let truncated = dir.join("truncated.tiff");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    fails_with(detect_depth_model(&truncated), "truncated.tiff");
    // 8-bit PNG as depth.
    let png8 = dir.join("eight.png");
    image::GrayImage::from_pixel(640, 480, image::Luma([100]))
        .save(&png8)
        .unwrap();
    fails_with(detect_depth_model(&png8), "eight.png");
    // Too small.
    let small = dir.join("small.tiff");
    write_tiff_f32(&small, 100, 100, &vec![0.5; 100 * 100]);
    fails_with(detect_depth_model(&small), "224");
    // All NaN.
    let nan = dir.join("nan.tiff");
    write_tiff_f32(&nan, 320, 240, &vec![f32::NAN; 320 * 240]);
    fails_with(detect_depth_model(&nan), "no valid depth");
    // Valid frame, but the crop window holds only holes.
    let mut holed = vec![0.6f32; 640 * 480];
    for row in 0..240 {
        for col in 0..240 {
            holed[row * 640 + col] = f32::NAN;
        }
    }
    let holed_path = dir.join("holed.tiff");
    write_tiff_f32(&holed_path, 640, 480, &holed);
    fails_with(
        run(&[
            "detect",
            "--model",
            s(depth_model()),
            s(&holed_path),
            "--crop",
            "112,112",
        ]),
        "no valid depth",
    );
    // Garbage model.
    let garbage = dir.join("garbage.tfg");
    std::fs::write(&garbage, b"not a model at all").unwrap();
    fails_with(
        run(&[
            "detect",
            "--model",
            s(&garbage),
            s(&cornell("pcd0100d.tiff")),
        ]),
        "model",
    );
    fails_with(
        run(&["bench", "--model", s(&dir.join("none.tfg")), "--runs", "1"]),
        "none.tfg",
    );
}

#[test]
fn channel_and_size_mismatches_exit_2() {
    let dir = scratch("mismatch");
    let depth = cornell("pcd0100d.tiff");
    let rgb = cornell("pcd0100r.png");
    // Depth-only model given RGB.
    fails_with(
        run(&[
            "detect",
            "--model",
            s(depth_model()),
            s(&depth),
            "--rgb",
            s(&rgb),
        ]),
        "depth only",
    );
    // RGB-D model without RGB.
    fails_with(
        run(&["detect", "--model", s(rgbd_model()), s(&depth)]),
        "--rgb",
    );
    // RGB of another size.
    let small_rgb = dir.join("small_rgb.png");
    image::RgbImage::from_pixel(320, 240, image::Rgb([10, 20, 30]))
        .save(&small_rgb)
        .unwrap();
    fails_with(
        run(&[
            "detect",
            "--model",
            s(rgbd_model()),
            s(&depth),
            "--rgb",
            s(&small_rgb),
        ]),
        "320x240",
    );
    // Named intrinsics on a frame of another size.
    let other = dir.join("other.tiff");
    write_tiff_f32(&other, 300, 300, &vec![0.5; 300 * 300]);
    fails_with(
        run(&[
            "detect",
            "--model",
            s(depth_model()),
            s(&other),
            "--camera",
            "d435",
        ]),
        "640x480",
    );
    // The simulator renders depth only.
    fails_with(
        run(&["sim", "--model", s(rgbd_model()), "--scenes", "1"]),
        "depth only",
    );
    // The firmware prepares depth frames only.
    let (blob, frame) = (dir.join("blob.img"), dir.join("frame.img"));
    fails_with(
        run(&[
            "firmware",
            "image",
            "--model",
            s(rgbd_model()),
            s(&depth),
            "--raw-depth",
            "--blob-out",
            s(&blob),
            "--frame-out",
            s(&frame),
        ]),
        "--raw-depth takes a depth model",
    );
}

#[test]
fn firmware_frame_images_hold_the_prepared_input_or_the_depth_frame() {
    let dir = scratch("firmware_image");
    let depth = cornell("pcd0121d.tiff");
    let field = |image: &[u8], i: usize| {
        u32::from_le_bytes(image[4 + 4 * i..8 + 4 * i].try_into().unwrap())
    };
    let image = |raw: bool| {
        let (blob, frame) = (dir.join("blob.img"), dir.join("frame.img"));
        let mut args = vec![
            "firmware",
            "image",
            "--model",
            s(depth_model_int8()),
            "--crop",
            "250,300",
            "--blob-out",
            s(&blob),
            "--frame-out",
            s(&frame),
            s(&depth),
        ];
        if raw {
            args.push("--raw-depth");
        }
        ok(run(&args));
        (std::fs::read(blob).unwrap(), std::fs::read(frame).unwrap())
    };
    let (blob, prepared) = image(false);
    assert_eq!(&blob[..4], b"TFGB");
    assert_eq!(field(&blob, 0) as usize, blob.len() - 64);
    // Version 1: the crop's corner (centre 250,300) and the 224x224 input.
    assert_eq!(&prepared[..4], b"TFGF");
    let corner = [field(&prepared, 1), field(&prepared, 2)];
    assert_eq!(corner, [138, 188]);
    assert_eq!([field(&prepared, 0), field(&prepared, 3)], [1, 224 * 224]);
    assert_eq!(prepared.len(), 64 + 4 * 224 * 224);
    // Version 2: the same corner, the frame's size and its depths in metres.
    let (_, raw) = image(true);
    assert_eq!([field(&raw, 1), field(&raw, 2)], corner);
    assert_eq!(
        [field(&raw, 0), field(&raw, 3), field(&raw, 4)],
        [2, 640, 480]
    );
    assert_eq!(raw.len(), 64 + 4 * 640 * 480);
    let metres: Vec<f32> = raw[64..]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect();
    let decoded = tfgrasp::frame::load_depth(&depth).unwrap();
    assert!(metres
        .iter()
        .zip(&decoded.metres)
        .all(|(a, b)| a.to_bits() == b.to_bits()));
}

/// Runs the binary with `args`, closing stdout after `lines` lines (`| head -n LINES`).
fn run_closing_stdout(args: &[&str], lines: usize) -> (Option<i32>, String) {
    tfgrasp_host::cli::run_closing_stdout(Command::new(BIN).args(args), lines).expect("run tfgrasp")
}

#[test]
fn closed_stdout_exits_quietly_in_every_subcommand() {
    let model = s(depth_model_int8());
    let frame = cornell("pcd0100d.tiff");
    let many: Vec<&str> = std::iter::repeat_n(s(&frame), 12).collect();
    let export = scratch("pipe-export");
    let cases: Vec<(Vec<&str>, usize)> = vec![
        // `tfgrasp detect <many frames> | head -1`: frames go on after the reader left.
        ([&["detect", "--model", model][..], &many].concat(), 1),
        (
            [&["detect", "--model", model, "--json"][..], &many].concat(),
            1,
        ),
        (vec!["sim", "--model", model, "--scenes", "2"], 0),
        (vec!["sim", "--model", model, "--scenes", "1", "--json"], 0),
        (
            vec!["sim", "--scenes", "1", "--export-dataset", s(&export)],
            0,
        ),
        (
            vec!["bench", "--model", model, "--runs", "1", "--warmup", "0"],
            0,
        ),
    ];
    for (args, lines) in &cases {
        let (code, err) = run_closing_stdout(args, *lines);
        assert_eq!(code, Some(141), "{args:?}: exit {code:?}, stderr {err}");
        assert!(
            err.is_empty(),
            "{args:?}: nothing on stderr expected: {err}"
        );
    }
    // Help text through a closed pipe: clap's printer, quiet too.
    let (code, err) = run_closing_stdout(&["detect", "--help"], 0);
    assert!(matches!(code, Some(0 | 141)), "exit {code:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn rgb_takes_one_value_per_flag() {
    let depth = cornell("pcd0100d.tiff");
    let rgb = cornell("pcd0100r.png");
    let (depth, rgb) = (s(&depth), s(&rgb));
    let detect = |args: &[&str]| run(&[&["detect", "--model", s(rgbd_model())], args].concat());
    // `--rgb a.png d.tiff` once swallowed the depth frame; now d.tiff is the frame.
    let lines = json_lines(&ok(detect(&["--rgb", rgb, depth, "--json"])));
    assert_eq!(lines.len(), 1);
    assert_eq!(lines[0]["frame"], depth);
    // Two frames, two --rgb flags.
    let two = ok(detect(&[
        "--rgb", rgb, "--rgb", rgb, depth, depth, "--json",
    ]));
    assert_eq!(json_lines(&two).len(), 2);
    // Two RGB frames for one depth frame: a clear count mismatch.
    fails_with(
        detect(&["--rgb", rgb, "--rgb", rgb, depth]),
        "2 RGB frame(s) for 1 depth frame(s)",
    );
}

/// Checks a command-line usage error: exit 2, clap's `error: ...` naming `needle`,
/// no panic.
fn usage_error(out: Output, needle: &str) {
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.starts_with("error: ") && !err.contains("panicked"),
        "{err}"
    );
    assert!(err.contains(needle), "{needle:?} not in {err}");
}

#[test]
fn empty_files_and_directories_exit_2_naming_the_path() {
    let dir = scratch("empty-dir-inputs");
    let empty = dir.join("empty.tiff");
    std::fs::write(&empty, b"").unwrap();
    let a_dir = dir.join("a-directory.png");
    std::fs::create_dir_all(&a_dir).unwrap();
    let model = s(depth_model());
    let frame = cornell("pcd0100d.tiff");
    // Depth frames.
    fails_with(run(&["detect", "--model", model, s(&empty)]), "empty.tiff");
    fails_with(
        run(&["detect", "--model", model, s(&a_dir)]),
        "a-directory.png",
    );
    // RGB frames.
    fails_with(
        run(&[
            "detect",
            "--model",
            s(rgbd_model()),
            "--rgb",
            s(&a_dir),
            s(&frame),
        ]),
        "a-directory.png",
    );
    // Models.
    let empty_model = dir.join("empty.tfg");
    std::fs::write(&empty_model, b"").unwrap();
    fails_with(
        run(&["detect", "--model", s(&empty_model), s(&frame)]),
        "model",
    );
    fails_with(
        run(&["detect", "--model", s(&a_dir), s(&frame)]),
        "a-directory.png",
    );
    // Scene files.
    let empty_scene = dir.join("empty.json");
    std::fs::write(&empty_scene, b"").unwrap();
    fails_with(
        run(&["sim", "--model", model, "--scene", s(&empty_scene)]),
        "empty.json",
    );
    fails_with(
        run(&["sim", "--model", model, "--scene", s(&a_dir)]),
        "a-directory.png",
    );
    // Outputs: a drawing into a missing directory, an export onto a file.
    fails_with(
        run(&[
            "detect",
            "--model",
            model,
            s(&frame),
            "--draw",
            s(&dir.join("no/such/out.png")),
        ]),
        "out.png",
    );
    fails_with(
        run(&["sim", "--scenes", "1", "--export-dataset", s(&empty)]),
        "empty.tiff",
    );
}

#[test]
fn scene_files_with_non_finite_or_oversized_values_exit_2() {
    let dir = scratch("bad-scenes");
    let model = s(depth_model());
    let write = |name: &str, text: &str| {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    };
    let ball = |radius: &str, x: &str| {
        format!(
            r#"{{"table_z": 0.0, "objects": [{{"shape": {{"kind": "sphere", "radius": {radius}}},
                "position": [{x}, 0.0, 0.0], "yaw": 0.0}}]}}"#
        )
    };
    // JSON has no NaN; 1e999 overflows to infinity in the parser.
    let inf = write("inf.json", &ball("0.03", "1e999"));
    fails_with(
        run(&["sim", "--model", model, "--scene", s(&inf)]),
        "inf.json",
    );
    let huge = write("huge.json", &ball("1000.0", "0.4"));
    fails_with(
        run(&["sim", "--model", model, "--scene", s(&huge)]),
        "huge.json",
    );
    let cut = write("cut.json", &ball("0.03", "0.4")[..40]);
    fails_with(
        run(&["sim", "--model", model, "--scene", s(&cut)]),
        "cut.json",
    );
}

#[test]
fn bad_command_line_values_exit_2() {
    let model = s(depth_model());
    let frame = cornell("pcd0100d.tiff");
    let detect = |extra: &[&str]| run(&[&["detect", "--model", model, s(&frame)], extra].concat());
    usage_error(detect(&["--crop", "a,b"]), "ROW,COL");
    usage_error(detect(&["--crop", "1"]), "ROW,COL");
    usage_error(detect(&["--crop", "automatic"]), "or auto");
    usage_error(detect(&["--intrinsics", "1,2,3"]), "FX,FY,CX,CY");
    usage_error(detect(&["--grasps", "0"]), "--grasps");
    usage_error(detect(&["--grasps", "65"]), "--grasps");
    // Values that parse but make no sense: typed errors from the pipeline.
    fails_with(
        detect(&["--intrinsics", "NaN,615,320,240"]),
        "focal lengths",
    );
    fails_with(
        detect(&["--intrinsics", "615,615,inf,240"]),
        "principal point",
    );
    usage_error(run(&["bench", "--model", model, "--runs", "0"]), "--runs");
    fails_with(
        run(&["sim", "--model", model, "--scenes", "2000000"]),
        "at most 1000000 scenes",
    );
    usage_error(run(&["sim", "--model", model, "--seed", "-1"]), "'-1'");
}
