//! TF-Grasp on a Cortex-M: runs the model blob that lies in flash on the
//! frame that lies in the frame buffer (a depth frame it crops and prepares
//! itself, or an input the host prepared), and reports the grasps, the
//! instructions each step took and the memory it used over semihosting.
//!
//! The blob and the frame are not built into the image: the flasher writes
//! them at the fixed addresses of `memory.x` (`BLOB`, `FRAME`), each behind a
//! 64-byte header (see [`image`]), so one image serves any model and frame.
//! `qemu.sh` makes both with the host runner (`tfgrasp firmware image`), runs
//! QEMU with `-device loader` for each, and turns this program's output into
//! one JSON line (`tfgrasp firmware report`).
//!
//! # Output (one record a line, numbers in decimal, f32 as hex bits)
//!
//! ```text
//! calibration <ticks> <instructions of the calibration loop>
//! kernels <name>                   (arm-dsp, or portable with `portable-kernels`)
//! check quantize_row <values>      (see [`selfcheck`]; before the frame)
//! check map_encoding <values>      (likewise)
//! phase <name> <ticks>             (prepare or set_input, each forward phase, detect)
//! grasp <row> <col> <angle> <length> <jaw> <quality>   (frame pixels)
//! memory arena=<B> stack=<B> image=<B> blob=<B> ram=<B> frame=<B>
//! sample <pc>                      (`profile` feature: one per 400,000 instructions)
//! done
//! ```
//!
//! or `error <message>` and a failing exit status.
#![no_std]
#![no_main]

mod counter;
mod image;
mod selfcheck;
mod stack;

use core::fmt::Write;

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hio};
use tfgrasp_core::config::ModelConfig;
use tfgrasp_core::plan::{MemoryPlan, REGION_ALIGN};
use tfgrasp_core::points::{Observer, Phase};
use tfgrasp_core::postprocess::PostParams;
use tfgrasp_core::preprocess::{Crop, DepthFrame};
use tfgrasp_core::{Engine, Model, Precision};

/// Most grasps one frame can return (the host runner's `MAX_GRASPS`: the
/// runner asks for as many, then prints the first `--grasps`).
const MAX_GRASPS: usize = 64;

/// The plan of the embed-24 depth int8 model: the arena is sized for it.
const PLAN: MemoryPlan = MemoryPlan::new(&ModelConfig::DEPTH_C24, Precision::Int8);

/// The engine's working memory, aligned as the plan's regions.
#[repr(C, align(16))]
struct Arena([u8; PLAN.arena_bytes()]);

const _: () = assert!(core::mem::align_of::<Arena>() >= REGION_ALIGN);

static mut ARENA: Arena = Arena([0; PLAN.arena_bytes()]);

#[entry]
fn main() -> ! {
    // SAFETY: nothing has used the stack below this frame yet, and the
    // painted range (see `stack::paint`) lies between the static data and
    // the current stack pointer.
    unsafe { stack::paint() };
    let mut out = match hio::hstdout() {
        Ok(out) => out,
        Err(()) => exit(false),
    };
    let ok = match run(&mut out) {
        Ok(()) => true,
        Err(e) => {
            let _ = writeln!(out, "error {e}");
            false
        }
    };
    exit(ok)
}

fn exit(ok: bool) -> ! {
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::wfi();
    }
}

/// A failure, printed as `error <message>`.
enum Failure {
    Image(image::ImageError),
    Model(tfgrasp_core::BlobError),
    Engine(tfgrasp_core::EngineError),
    Check(selfcheck::Mismatch),
    Output,
}

impl core::fmt::Display for Failure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Image(e) => write!(f, "{e}"),
            Self::Model(e) => write!(f, "invalid model: {e}"),
            Self::Engine(e) => write!(f, "{e}"),
            Self::Check(m) => write!(
                f,
                "{}: {} where the definition gives {} (value bits {:08x}, scale bits {:08x})",
                m.check, m.assembly, m.definition, m.value, m.scale
            ),
            Self::Output => f.write_str("semihosting output failed"),
        }
    }
}

impl From<core::fmt::Error> for Failure {
    fn from(_: core::fmt::Error) -> Self {
        Self::Output
    }
}

/// Prints each forward phase's ticks as it ends.
struct PhaseTicks<'o, W: Write> {
    out: &'o mut W,
    last: u64,
    failed: bool,
}

impl<W: Write> Observer for PhaseTicks<'_, W> {
    fn observes_values(&self) -> bool {
        false
    }

    fn stage_done(&mut self, phase: Phase) {
        let now = counter::ticks();
        let ticks = now - self.last;
        let r = match phase {
            Phase::PatchEmbed => writeln!(self.out, "phase patch_embed {ticks}"),
            Phase::Encoder(i) => writeln!(self.out, "phase encoder{i} {ticks}"),
            Phase::Bottleneck => writeln!(self.out, "phase bottleneck {ticks}"),
            Phase::Decoder(i) => writeln!(self.out, "phase decoder{i} {ticks}"),
            Phase::Heads => writeln!(self.out, "phase heads {ticks}"),
        };
        self.failed |= r.is_err();
        // Printing costs instructions too: start the next phase after it.
        self.last = counter::ticks();
    }
}

fn run(out: &mut impl Write) -> Result<(), Failure> {
    counter::start();
    writeln!(
        out,
        "calibration {} {}",
        counter::calibrate(),
        counter::CALIBRATION_INSTRUCTIONS
    )?;

    let checked = selfcheck::quantize_row_matches_quantize_i8().map_err(Failure::Check)?;
    writeln!(out, "check quantize_row {checked}")?;
    let checked = selfcheck::map_encoding_matches_its_definition().map_err(Failure::Check)?;
    writeln!(out, "check map_encoding {checked}")?;

    let blob = image::blob().map_err(Failure::Image)?;
    let frame = image::frame().map_err(Failure::Image)?;
    let model = Model::from_bytes(blob).map_err(Failure::Model)?;
    // SAFETY: `run` is called once, so this is the only reference to ARENA.
    let arena: &'static mut Arena = unsafe { &mut *core::ptr::addr_of_mut!(ARENA) };
    let mut engine = Engine::new(&model, &mut arena.0).map_err(Failure::Engine)?;
    // The baseline the DSP kernel is measured against.
    #[cfg(feature = "portable-kernels")]
    engine.set_kernels(tfgrasp_core::kernels::Kernels::PORTABLE);
    writeln!(out, "kernels {}", engine.kernels().name)?;

    let t = counter::ticks();
    let frame_bytes = match frame.pixels {
        image::Pixels::Prepared(values) => {
            engine.set_input(values).map_err(Failure::Engine)?;
            writeln!(out, "phase set_input {}", counter::ticks() - t)?;
            values.len() * 4
        }
        image::Pixels::Depth {
            metres,
            width,
            height,
        } => {
            let depth = DepthFrame::Metres {
                data: metres,
                width,
                height,
            };
            let crop = Crop {
                top: frame.top as usize,
                left: frame.left as usize,
            };
            engine
                .prepare_depth(&depth, crop)
                .map_err(Failure::Engine)?;
            writeln!(out, "phase prepare {}", counter::ticks() - t)?;
            metres.len() * 4
        }
    };

    let mut phases = PhaseTicks {
        out: &mut *out,
        last: counter::ticks(),
        failed: false,
    };
    engine
        .infer_observed(&mut phases)
        .map_err(Failure::Engine)?;
    if phases.failed {
        return Err(Failure::Output);
    }

    let t = counter::ticks();
    let grasps = engine
        .detect::<MAX_GRASPS>(&PostParams::default())
        .map_err(Failure::Engine)?;
    writeln!(out, "phase detect {}", counter::ticks() - t)?;

    // As the host runner: crop-window pixels plus the crop's corner.
    let (top, left) = (frame.top as f32, frame.left as f32);
    for g in &grasps {
        writeln!(
            out,
            "grasp {:08x} {:08x} {:08x} {:08x} {:08x} {:08x}",
            (g.row + top).to_bits(),
            (g.col + left).to_bits(),
            g.angle.to_bits(),
            g.length.to_bits(),
            g.jaw.to_bits(),
            g.quality.to_bits(),
        )?;
    }
    writeln!(
        out,
        "memory arena={} stack={} image={} blob={} ram={} frame={}",
        PLAN.arena_bytes(),
        stack::high_water(),
        image::flash_image_bytes(),
        blob.len(),
        image::static_ram_bytes(),
        frame_bytes,
    )?;
    #[cfg(feature = "profile")]
    for pc in counter::profile::samples() {
        writeln!(out, "sample {pc:08x}")?;
    }
    writeln!(out, "done")?;
    Ok(())
}

/// A panic is a bug (the core's contract is to return errors): report it like
/// an error and exit with failure.
#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    if let Ok(mut out) = hio::hstdout() {
        let _ = writeln!(out, "error panic: {info}");
    }
    exit(false)
}
