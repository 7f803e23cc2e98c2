//! The `tfgrasp` runner: frame decoders, drawing, the simulated Panda wrist camera,
//! the glue between them and `tfgrasp-core`, and the host side of the
//! microcontroller firmware.

pub mod camera;
pub mod draw;
pub mod firmware;
pub mod focus;
pub mod frame;
pub mod pipeline;
pub mod profile;
pub mod sim;
