//! board-sim: the firmware core on simulated boards.
//!
//! Each node runs [`firmware::Node`] in its own thread. Neighbours are joined
//! by [`uart`] pairs that deliver each byte only after its ten bit times at
//! the link's baud rate, so link cost is real time, as on hardware.

pub mod chain;
pub mod fault;
pub mod pty;
pub mod uart;
pub mod virtual_time;

pub use chain::{Chain, ChainConfig, HostLinks};
pub use fault::{Fault, When, BURST_NOISE};
pub use uart::{HostReader, HostWriter, Uart};
pub use virtual_time::{PixelModel, VirtualChain, VirtualConfig, VirtualCounters};
