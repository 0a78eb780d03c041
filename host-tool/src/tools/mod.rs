//! Developer tools, not part of a render: benchmarks in virtual time, the
//! cost model's calibration, charts, firmware sizes, and the virtual chain
//! checked against the emulated Pico chain, and a render's timeline. `raychain bench …`, `raychain
//! chart` and `raychain sizes` run them.

pub mod bench;
pub mod calibrate;
pub mod chart;
pub mod host_link;
pub mod lockstep;
pub mod ratio;
pub mod sizes;
pub mod timeline;
