//! The `tfgrasp` runner: frame decoders, drawing, the simulated Panda wrist camera,
//! and the glue between them and `tfgrasp-core`.

pub mod camera;
pub mod draw;
pub mod frame;
pub mod pipeline;
pub mod sim;
