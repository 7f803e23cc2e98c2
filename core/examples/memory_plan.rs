//! Prints the memory plan of every shipped configuration and precision:
//! `cargo run -p tfgrasp-core --example memory_plan`.

use tfgrasp_core::{plan::MemoryPlan, ModelConfig, Precision};

fn main() {
    for (name, cfg) in [
        ("depth, embed 48", ModelConfig::DEPTH_C48),
        ("depth, embed 24", ModelConfig::DEPTH_C24),
    ] {
        for precision in [Precision::Int8, Precision::F16, Precision::F32] {
            let plan = MemoryPlan::new(&cfg, precision);
            println!(
                "{name}, {precision:?}: {} bytes ({:.1} KiB) working memory",
                plan.working_bytes(),
                plan.working_bytes() as f64 / 1024.0
            );
            for (phase, buffer, bytes) in plan.breakdown() {
                println!("  {phase:<16} {buffer:<62} {bytes:>9}");
            }
        }
    }
}
