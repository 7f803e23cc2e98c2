//! The shipped sample in `docs/sample/` (the README's first command): it is the
//! simulator's frame for its seed, and `tfgrasp detect` finds and draws grasps in it
//! with the default model and nothing from `../shared`.

use std::path::{Path, PathBuf};
use std::process::Command;

use tfgrasp::frame::{load_depth, DepthImage};
use tfgrasp::sim::scene::Scene;
use tfgrasp::sim::{SimConfig, Simulator};

/// The seed `docs/sample/` was made with (`--example sample_frame -- 2 docs/sample`).
const SAMPLE_SEED: u64 = 2;

fn sample(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../docs/sample")
        .join(name)
}

#[test]
fn shipped_sample_is_the_simulators_frame() {
    let sim = Simulator::new(&SimConfig {
        seed: SAMPLE_SEED,
        ..SimConfig::default()
    })
    .unwrap();
    let frame = sim.frame(0);
    let shipped = load_depth(&sample("sim_depth.png")).unwrap();
    // The same millimetres as the frame encoded now.
    let fresh = DepthImage::from_png16_bytes(&frame.depth.to_png16_bytes().unwrap()).unwrap();
    assert_eq!((shipped.width, shipped.height), (640, 480));
    assert!(
        shipped
            .metres
            .iter()
            .zip(&fresh.metres)
            .all(|(a, b)| a == b || (a.is_nan() && b.is_nan())),
        "docs/sample/sim_depth.png is not seed {SAMPLE_SEED}'s frame: regenerate it"
    );
    let text = std::fs::read_to_string(sample("sim_scene.json")).unwrap();
    let reparsed = |json: &str| Scene::from_json(json).unwrap().to_json();
    assert_eq!(reparsed(&text), reparsed(&frame.scene.to_json()));
    // A few hundred KB at most.
    let bytes = std::fs::metadata(sample("sim_depth.png")).unwrap().len();
    assert!(bytes < 300_000, "{bytes} bytes");
}

#[test]
fn quick_start_runs_without_the_shared_data() {
    let out_png = std::env::temp_dir().join(format!("tfgrasp-quick-{}.png", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_tfgrasp"))
        .args(["detect", "--camera", "d435", "--draw"])
        .arg(&out_png)
        .arg(sample("sim_depth.png"))
        .env("TFGRASP_SHARED", "/nonexistent/tfgrasp-shared")
        .env_remove("TFGRASP_WEIGHTS")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("#1") && text.contains("camera x"), "{text}");
    let img = image::open(&out_png).unwrap().to_rgb8();
    std::fs::remove_file(&out_png).ok();
    assert_eq!(img.dimensions(), (640, 480));
    assert!(img.pixels().any(|p| p.0 == tfgrasp::draw::JAW_COLOUR));
}
