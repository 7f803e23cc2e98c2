//! Writes a sample frame of the simulated Panda wrist camera (`tfgrasp sim`'s
//! defaults: ready pose, D435 intrinsics at 640x480, sensor noise on) as a 16-bit
//! PNG in millimetres, with the scene it came from:
//!
//! ```sh
//! cargo run --release -p tfgrasp --example sample_frame -- SEED DIR
//! ```
//!
//! writes `DIR/sim_depth.png` and `DIR/sim_scene.json`. The shipped sample in
//! `docs/sample/` is seed 2 (`runner/tests/sample.rs` checks that it still is);
//! `tfgrasp sim --scene DIR/sim_scene.json --seed SEED` simulates the same scene
//! and noise again, and scores the grasp.

use std::path::PathBuf;
use std::process::ExitCode;

use tfgrasp::sim::{SimConfig, Simulator};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [seed, dir] = args.as_slice() else {
        eprintln!("usage: sample_frame SEED DIR");
        return ExitCode::from(2);
    };
    let Ok(seed) = seed.parse::<u64>() else {
        eprintln!("error: SEED must be a whole number, not {seed:?}");
        return ExitCode::from(2);
    };
    match write_sample(seed, &PathBuf::from(dir)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn write_sample(seed: u64, dir: &std::path::Path) -> anyhow::Result<()> {
    let sim = Simulator::new(&SimConfig {
        seed,
        ..SimConfig::default()
    })?;
    let frame = sim.frame(0);
    std::fs::create_dir_all(dir)?;
    let png = dir.join("sim_depth.png");
    std::fs::write(&png, frame.depth.to_png16_bytes()?)?;
    frame.scene.save(&dir.join("sim_scene.json"))?;
    println!(
        "wrote {} ({} bytes, {} object(s) in the scene)",
        png.display(),
        std::fs::metadata(&png)?.len(),
        frame.scene.objects.len()
    );
    Ok(())
}
