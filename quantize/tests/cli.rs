//! The `tfgrasp-quantize` binary end to end: convert, eval (against the reference's
//! own evaluation of the same checkpoint), check, and the error paths.
//!
//! Needs the shared data (`TFGRASP_SHARED`, default `../../shared` from this crate):
//! a missing folder fails the tests rather than skipping them. Only the small trained
//! c24 model is run, to keep the time modest.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use serde_json::Value;
use tfgrasp_testdata::shared;

const BIN: &str = env!("CARGO_BIN_EXE_tfgrasp-quantize");
const C24: &str = "reference/trained_c24_d_cornell01";

fn c24_checkpoint() -> PathBuf {
    shared().join(C24).join("weights.pt")
}

fn cornell() -> String {
    format!("cornell:{}", shared().join("data/cornell").display())
}

/// A fresh directory for this test process.
fn tmp() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let root = Path::new(env!("CARGO_TARGET_TMPDIR"));
        // Leftovers of earlier runs whose process is gone.
        for entry in std::fs::read_dir(root).into_iter().flatten().flatten() {
            let name = entry.file_name();
            let pid = name.to_str().and_then(|n| n.strip_prefix("cli-"));
            if pid.is_some_and(|pid| !Path::new("/proc").join(pid).exists()) {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
        let dir = root.join(format!("cli-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    })
}

fn run(args: &[&str]) -> Output {
    let out = Command::new(BIN)
        .args(args)
        .output()
        .expect("cannot run the binary");
    eprintln!(
        "$ tfgrasp-quantize {}\n-> {:?}\n{}{}",
        args.join(" "),
        out.status.code(),
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .take(20)
            .collect::<Vec<_>>()
            .join("\n"),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Converts the c24 checkpoint once per test process (int8 calibrated on 4 images).
fn blob(precision: &str) -> PathBuf {
    static BLOBS: OnceLock<HashMap<&'static str, PathBuf>> = OnceLock::new();
    BLOBS.get_or_init(|| {
        let ck = c24_checkpoint();
        let ck = ck.to_str().unwrap();
        let mut blobs = HashMap::new();
        for p in ["f32", "f16", "int8"] {
            let path = tmp().join(format!("c24.{p}.tfg"));
            let path_s = path.to_str().unwrap();
            let cal = cornell();
            let mut args = vec!["convert", ck, "--precision", p, "--output", path_s];
            if p == "int8" {
                args.extend(["--calibrate", &cal, "--calibration-images", "4"]);
            }
            let out = run(&args);
            assert_eq!(out.status.code(), Some(0), "convert {p}: {}", stderr(&out));
            let text = stdout(&out);
            assert!(text.contains(&format!("{p} blob")), "{text}");
            assert!(text.contains("working memory"), "{text}");
            let bytes = std::fs::read(&path).unwrap();
            assert_eq!(&bytes[..4], b"TFG\0");
            blobs.insert(p, path);
        }
        blobs
    })[precision]
        .clone()
}

#[test]
fn random_checkpoints_convert_and_are_one_model_per_seed() {
    let file = |name: &str| tmp().join(name).to_str().unwrap().to_owned();
    for (name, seed) in [
        ("r7a.safetensors", "7"),
        ("r7b.safetensors", "7"),
        ("r8.safetensors", "8"),
    ] {
        let out = run(&["random-checkpoint", "--seed", seed, "-o", &file(name)]);
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
        assert!(
            stdout(&out).contains("random weights, seed"),
            "{}",
            stdout(&out)
        );
    }
    let bytes = |name: &str| std::fs::read(file(name)).unwrap();
    assert_eq!(bytes("r7a.safetensors"), bytes("r7b.safetensors"));
    assert_ne!(bytes("r7a.safetensors"), bytes("r8.safetensors"));
    let out = run(&[
        "convert",
        &file("r7a.safetensors"),
        "--precision",
        "f16",
        "-o",
        &file("r7a.f16.tfg"),
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stdout(&out).contains("f16 blob"), "{}", stdout(&out));
    assert_error(
        &run(&[
            "random-checkpoint",
            "--embed",
            "20",
            "-o",
            &file("bad.safetensors"),
        ]),
        "embed dim 20",
    );
    assert_error(
        &run(&[
            "random-checkpoint",
            "--in-chans",
            "2",
            "-o",
            &file("bad.safetensors"),
        ]),
        "2 input channels",
    );
}

#[test]
fn shuffle_random_checkpoints_convert_to_pixel_shuffle_blobs() {
    let file = |name: &str| tmp().join(name).to_str().unwrap().to_owned();
    let out = run(&[
        "random-checkpoint",
        "--seed",
        "7",
        "--shuffle",
        "-o",
        &file("s7.safetensors"),
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("pixel-shuffle PatchExpand"),
        "{}",
        stdout(&out)
    );
    let out = run(&[
        "convert",
        &file("s7.safetensors"),
        "--precision",
        "f32",
        "-o",
        &file("s7.f32.tfg"),
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("f32 blob, pixel-shuffle PatchExpand"),
        "{}",
        stdout(&out)
    );
    let blob =
        tfgrasp_host::blob::AlignedBlob::read(std::path::Path::new(&file("s7.f32.tfg"))).unwrap();
    let model = tfgrasp_core::Model::from_bytes(blob.as_bytes()).unwrap();
    assert_eq!(
        model.config().expand_layout,
        tfgrasp_core::ExpandLayout::PixelShuffle
    );
}

#[test]
fn convert_writes_all_precisions() {
    let sizes: Vec<u64> = ["f32", "f16", "int8"]
        .iter()
        .map(|p| std::fs::metadata(blob(p)).unwrap().len())
        .collect();
    println!("blob sizes f32/f16/int8: {sizes:?}");
    assert!(
        sizes[1] < sizes[0] * 6 / 10 && sizes[2] < sizes[1] * 6 / 10,
        "{sizes:?}"
    );
}

fn reference_eval(name: &str) -> HashMap<String, Value> {
    let text = std::fs::read_to_string(shared().join(C24).join(name)).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    v["per_image"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap().to_owned(), p.clone()))
        .collect()
}

fn json_of(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("stdout is not one JSON object ({e}): {}", stdout(out)))
}

#[test]
fn eval_json_agrees_with_the_reference() {
    let ck = c24_checkpoint();
    let out = run(&[
        "eval",
        ck.to_str().unwrap(),
        "--dataset",
        &cornell(),
        "--json",
        "--angle-average",
        "linear",
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v = json_of(&out);
    assert_eq!(v["angle_average"], "linear");
    for field in [
        "images",
        "correct",
        "accuracy",
        "grasps_considered",
        "per_image",
    ] {
        assert!(v.get(field).is_some(), "no `{field}` in {v}");
    }
    assert_eq!(v["grasps_considered"], 1);
    let per_image = v["per_image"].as_array().unwrap();
    assert_eq!(v["images"].as_u64().unwrap() as usize, per_image.len());
    let correct = per_image.iter().filter(|p| p["correct"] == true).count();
    assert_eq!(v["correct"].as_u64().unwrap() as usize, correct);
    let acc = v["accuracy"].as_f64().unwrap();
    assert!((acc - correct as f64 / per_image.len() as f64).abs() < 1e-12);

    let reference = reference_eval("cornell01_reference_eval.json");
    assert_eq!(per_image.len(), reference.len(), "image count");
    let (mut same_verdict, mut close_grasp) = (0, 0);
    for p in per_image {
        for field in ["id", "correct", "iou", "grasp"] {
            assert!(p.get(field).is_some(), "no `{field}` in {p}");
        }
        let id = p["id"].as_str().unwrap();
        let r = reference
            .get(id)
            .unwrap_or_else(|| panic!("{id} not in the reference"));
        if p["correct"] == r["top1_correct"] {
            same_verdict += 1;
        }
        let ours = &p["grasp"];
        let theirs = r["grasps"].as_array().and_then(|g| g.first());
        match (ours.is_null(), theirs) {
            (true, None) => close_grasp += 1,
            (false, Some(t)) => {
                for f in ["row", "col", "angle", "length", "width", "quality"] {
                    assert!(ours[f].is_number(), "grasp field `{f}` in {ours}");
                }
                let d = |f: &str| (ours[f].as_f64().unwrap() - t[f].as_f64().unwrap()).abs();
                if d("row").max(d("col")) <= 2.0 {
                    close_grasp += 1;
                }
            }
            _ => {}
        }
    }
    println!(
        "c24 cornell vs reference: same top-1 verdict on {same_verdict}/{n}, top-1 grasp within 2 px on {close_grasp}/{n}",
        n = per_image.len()
    );
    assert_eq!(per_image.len(), 80);
    assert!(same_verdict >= 78, "same verdict on only {same_verdict}/80");
    assert!(
        close_grasp >= 76,
        "top-1 within 2 px on only {close_grasp}/80"
    );
}

/// A Cornell dataset of three samples (symlinks to the shared files).
fn small_cornell() -> String {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    let dir = DIR.get_or_init(|| {
        let dir = tmp().join("cornell3");
        std::fs::create_dir_all(&dir).unwrap();
        let src = shared().join("data/cornell/01");
        for id in ["pcd0100", "pcd0121", "pcd0150"] {
            for suffix in ["cpos.txt", "d.tiff", "r.png"] {
                let name = format!("{id}{suffix}");
                if src.join(&name).exists() {
                    std::os::unix::fs::symlink(src.join(&name), dir.join(&name)).unwrap();
                }
            }
        }
        dir
    });
    format!("cornell:{}", dir.display())
}

#[test]
fn eval_top2_of_a_blob_in_text_and_json() {
    let f16 = blob("f16");
    let f16 = f16.to_str().unwrap();
    let ds = small_cornell();
    let out = run(&["eval", f16, "--dataset", &ds, "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(json_of(&out)["angle_average"], "axial", "the default");
    let out = run(&[
        "eval",
        f16,
        "--dataset",
        &ds,
        "--grasps",
        "2",
        "--json",
        "--angle-average",
        "linear",
    ]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v = json_of(&out);
    assert_eq!(v["grasps_considered"], 2);
    assert_eq!(v["images"], 3);
    assert_eq!(v["precision"], "f16");
    let reference = reference_eval("cornell01_reference_eval.json");
    for p in v["per_image"].as_array().unwrap() {
        let r = &reference[p["id"].as_str().unwrap()];
        assert_eq!(p["correct"], r["top2_correct"], "{p} vs {r}");
    }
    let out = run(&["eval", f16, "--dataset", &ds, "--iou", "exact"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("top-1 accuracy"), "{text}");
    assert!(text.contains("/3 images"), "{text}");
}

#[test]
fn check_int8_blob_prints_both_accuracies() {
    let ck = c24_checkpoint();
    let int8 = blob("int8");
    let out = run(&[
        "check",
        ck.to_str().unwrap(),
        int8.to_str().unwrap(),
        "--dataset",
        &cornell(),
    ]);
    let code = out.status.code();
    assert!(
        code == Some(0) || code == Some(1),
        "exit {code:?}: {}",
        stderr(&out)
    );
    let text = stdout(&out);
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("top-1 accuracy"))
        .collect();
    assert_eq!(lines.len(), 2, "{text}");
    assert!(
        lines[0].starts_with("checkpoint") && lines[1].starts_with("blob"),
        "{text}"
    );
    assert!(text.contains("tolerance 1.25 pp"), "{text}");
    println!("{text}");
}

#[test]
fn check_json_on_a_small_set() {
    let ck = c24_checkpoint();
    let f32_blob = blob("f32");
    let out = run(&[
        "check",
        ck.to_str().unwrap(),
        f32_blob.to_str().unwrap(),
        "--dataset",
        &small_cornell(),
        "--tolerance",
        "0",
        "--json",
    ]);
    // The f32 blob is the checkpoint's own conversion: identical verdicts.
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let v = json_of(&out);
    assert_eq!(v["within_tolerance"], true);
    assert_eq!(v["disagreements"].as_array().unwrap().len(), 0);
    assert_eq!(v["checkpoint"]["accuracy"], v["blob"]["accuracy"]);
}

fn assert_error(out: &Output, needle: &str) {
    assert_eq!(out.status.code(), Some(2), "{}", stderr(out));
    let err = stderr(out);
    assert!(err.starts_with("error: "), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(err.contains(needle), "`{needle}` not in {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn missing_files_exit_2() {
    let missing = tmp().join("no-such-model.pt");
    let missing = missing.to_str().unwrap();
    let out = run(&["eval", missing, "--dataset", &small_cornell()]);
    assert_error(&out, "no-such-model.pt");
    let out_path = tmp().join("never-written.tfg");
    let out = run(&[
        "convert",
        missing,
        "--precision",
        "f32",
        "-o",
        out_path.to_str().unwrap(),
    ]);
    assert_error(&out, "no-such-model.pt");
    let err = stderr(&out);
    assert_eq!(
        err.matches("os error 2").count(),
        1,
        "cause repeated: {err}"
    );
    let ck = c24_checkpoint();
    let out = run(&[
        "eval",
        ck.to_str().unwrap(),
        "--dataset",
        "cornell:/no/such/dir",
    ]);
    assert_error(&out, "/no/such/dir");
}

#[test]
fn truncated_blob_exits_2() {
    let bytes = std::fs::read(blob("f16")).unwrap();
    let ds = small_cornell();
    for (name, len) in [
        ("half", bytes.len() / 2),
        ("header", 10),
        ("minus1", bytes.len() - 1),
    ] {
        let path = tmp().join(format!("truncated-{name}.tfg"));
        std::fs::write(&path, &bytes[..len]).unwrap();
        let out = run(&["eval", path.to_str().unwrap(), "--dataset", &ds]);
        assert_error(&out, "invalid model blob");
    }
}

#[test]
fn int8_without_calibration_exits_2() {
    let ck = c24_checkpoint();
    let out_path = tmp().join("uncalibrated.tfg");
    let out = run(&[
        "convert",
        ck.to_str().unwrap(),
        "--precision",
        "int8",
        "-o",
        out_path.to_str().unwrap(),
    ]);
    assert_error(&out, "--calibrate");
    assert!(!out_path.exists());
}

#[test]
fn usage_errors_exit_2_in_one_line() {
    let ck = c24_checkpoint();
    let ck = ck.to_str().unwrap();
    let out = run(&["eval", ck, "--dataset", &small_cornell(), "--grasps", "0"]);
    assert_error(&out, "--grasps");
    let out = run(&["eval", ck, "--dataset", "graspnet:/x"]);
    assert_error(&out, "graspnet");
    let out = run(&["convert", ck, "--precision", "int4", "-o", "x.tfg"]);
    assert_error(&out, "int4");
    let out = run(&[
        "convert",
        ck,
        "--precision",
        "int8",
        "--method",
        "median",
        "-o",
        "x.tfg",
    ]);
    assert_error(&out, "median");
    let out = run(&["--help"]);
    assert_eq!(out.status.code(), Some(0));
}

#[test]
fn not_a_checkpoint_exits_2() {
    let path = tmp().join("garbage.pt");
    std::fs::write(&path, b"this is not a checkpoint").unwrap();
    let out_path = tmp().join("never-written.tfg");
    let out = run(&[
        "convert",
        path.to_str().unwrap(),
        "--precision",
        "f16",
        "-o",
        out_path.to_str().unwrap(),
    ]);
    assert_error(&out, "not a checkpoint");
    let out = run(&[
        "eval",
        path.to_str().unwrap(),
        "--dataset",
        &small_cornell(),
    ]);
    assert_error(&out, "not a checkpoint");
}

#[test]
fn check_with_an_image_count_tolerance_says_so() {
    let ck = c24_checkpoint();
    let f32_blob = blob("f32");
    let args = [
        "check",
        ck.to_str().unwrap(),
        f32_blob.to_str().unwrap(),
        "--dataset",
        &small_cornell(),
        "--tolerance-images",
        "1",
    ];
    let out = run(&args);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains("accuracy gap 0.00 pp (0 image(s)), tolerance 1 image(s) (--tolerance-images): within tolerance"),
        "{text}"
    );
    let out = run(&[&args[..], &["--json"]].concat());
    let v = json_of(&out);
    assert_eq!(v["tolerance_images"], 1);
    assert_eq!(v["accuracy_gap_images"], 0);
    assert!(v.get("tolerance_pp").is_none(), "{v}");
    // The two tolerances exclude each other.
    let out = run(&[&args[..], &["--tolerance", "2"]].concat());
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--tolerance"), "{}", stderr(&out));
}

#[test]
fn closed_stdout_exits_quietly_in_every_subcommand() {
    let ck = c24_checkpoint();
    let ck = ck.to_str().unwrap();
    let f32_blob = blob("f32");
    let ds = small_cornell();
    let output = tmp().join("pipe.f16.tfg");
    let random = tmp().join("pipe.safetensors");
    let cases: [&[&str]; 5] = [
        &["random-checkpoint", "--output", random.to_str().unwrap()],
        &[
            "convert",
            ck,
            "--precision",
            "f16",
            "--output",
            output.to_str().unwrap(),
        ],
        &["eval", f32_blob.to_str().unwrap(), "--dataset", &ds],
        &["check", ck, f32_blob.to_str().unwrap(), "--dataset", &ds],
        &[
            "check",
            ck,
            f32_blob.to_str().unwrap(),
            "--dataset",
            &ds,
            "--json",
        ],
    ];
    for args in cases {
        let (code, err) =
            tfgrasp_host::cli::run_closing_stdout(Command::new(BIN).args(args), 0).unwrap();
        assert_eq!(code, Some(141), "{args:?}: exit {code:?}, stderr {err}");
        assert!(
            err.is_empty(),
            "{args:?}: nothing on stderr expected: {err}"
        );
    }
}

#[test]
fn empty_files_and_directories_exit_2_naming_the_path() {
    let dir = tmp().join("empty-and-dirs");
    std::fs::create_dir_all(dir.join("a-directory.pt")).unwrap();
    std::fs::create_dir_all(dir.join("no-samples")).unwrap();
    let empty = dir.join("empty.pt");
    std::fs::write(&empty, b"").unwrap();
    let empty_st = dir.join("empty.safetensors");
    std::fs::write(&empty_st, b"").unwrap();
    let a_dir = dir.join("a-directory.pt");
    let out_path = dir.join("out.tfg");
    let (out_s, ds) = (out_path.to_str().unwrap(), small_cornell());
    for input in [&empty, &empty_st, &a_dir] {
        let name = input.file_name().unwrap().to_str().unwrap();
        let input = input.to_str().unwrap();
        let out = run(&["convert", input, "--precision", "f32", "-o", out_s]);
        assert_error(&out, name);
        assert_error(&run(&["eval", input, "--dataset", &ds]), name);
    }
    assert!(!out_path.exists());
    // A dataset directory without samples, and a file given as the dataset.
    let ck = c24_checkpoint();
    let ck = ck.to_str().unwrap();
    let no_samples = format!("cornell:{}", dir.join("no-samples").display());
    assert_error(&run(&["eval", ck, "--dataset", &no_samples]), "no-samples");
    let file_ds = format!("jacquard:{}", empty.display());
    assert_error(&run(&["eval", ck, "--dataset", &file_ds]), "empty.pt");
}

#[test]
fn bad_numbers_on_the_command_line_exit_2() {
    let ck = c24_checkpoint();
    let (ck, f32_blob, ds) = (ck.to_str().unwrap(), blob("f32"), small_cornell());
    let check = |extra: &[&str]| {
        run(&[
            &["check", ck, f32_blob.to_str().unwrap(), "--dataset", &ds],
            extra,
        ]
        .concat())
    };
    assert_error(&check(&["--tolerance", "NaN"]), "--tolerance");
    assert_error(&check(&["--tolerance=-1"]), "--tolerance");
    assert_error(&check(&["--tolerance-images=-1"]), "--tolerance-images");
    let out = run(&[
        "convert",
        ck,
        "--precision",
        "int8",
        "--calibrate",
        &ds,
        "--calibration-images",
        "0",
        "-o",
        tmp().join("zero-cal.tfg").to_str().unwrap(),
    ]);
    assert_error(&out, "--calibration-images");
    let out = run(&[
        "convert",
        ck,
        "--precision",
        "int8",
        "--method",
        "percentile:150",
        "-o",
        "x.tfg",
    ]);
    assert_error(&out, "percentile");
    assert_error(
        &run(&["eval", ck, "--dataset", &ds, "--jobs", "x"]),
        "--jobs",
    );
}
