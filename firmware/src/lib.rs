//! The calculator node of the paper, portable to any board.
//!
//! - [`node`]: the paper's `throughput`, `render` and `feedback`, a file
//!   each, over one port per link; routing runs at high priority, `render`
//!   a pixel at a time below it.
//! - [`trace`]: the ray tracer (Whitted 1980), generic over [`scalar::Scalar`];
//!   [`screen`] bounds where each sphere can show, so that most primary rays
//!   test few.
//! - [`board`] and [`irq_link`]: what every board does alike: the main loop,
//!   the LED's meaning, the baud rate, and links whose receive side an
//!   interrupt fills.
//!
//! The node is generic over its links ([`node::Link`]: embedded-io's byte
//! traits, and whether a frame waits): a board supplies two and a clock and
//! calls [`node::Node::poll`] from its main loop.
#![no_std]
// Denied, not forbidden: the exceptions are the f32 square root's, the FPU
// instruction or the C symbol a board's HAL defines (scalar.rs), and a
// scene lent to a second core (node/render.rs).
#![deny(unsafe_code)]

#[macro_use]
mod fmt;
pub mod board;
pub mod irq_link;
pub mod node;
pub mod scalar;
pub mod screen;
pub mod trace;

pub use node::{Activity, Config, Node};

/// Firmware version reported at enumeration.
pub const FIRMWARE_VERSION: [u8; 3] = [0, 1, 0];
