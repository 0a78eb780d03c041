//! The paper's control/display transputer, on the PC: count the nodes, send
//! the world model, then `sendPatches` and `loadBalance` under the credit
//! scheme while the picture is assembled, regenerating whatever a failed
//! node or a damaged frame lost.
//!
//! One file a phase: [count](enumerate()) the chain, send the [world
//! model](load_scene()), cut the image into [patches](patches()), give out
//! [credits](Credits), keep the [balance](Balance) and drive the
//! [render](render()) over a [`Transport`](crate::transport::Transport).

mod balance;
#[cfg(test)]
mod balance_tests;
mod count;
mod credits;
mod faults;
mod patches;
mod pending;
mod queues;
mod rejoin;
mod render;
mod results;
mod schedule;
mod split;
mod world;

pub use balance::{Audit, Balance, FaultFigures};
pub use count::{enumerate, enumeration};
pub use credits::{first_credits, Credits};
pub use patches::{job_patches, patches, shrink_tail, Order, Rect};
pub use rejoin::{Rejoin, RejoinStep};
pub use render::{render, report, RenderJob, RenderOutcome};
pub use results::PatchRecord;
pub use schedule::Schedule;
pub use split::{price, split_costly, Priced, Split, SplitPlan};
pub use world::{load_scene, scene_messages, world_bytes};

use std::time::Duration;

/// Link timing for a run: heartbeats on quiet links, and how long a silent
/// neighbour is given before it is taken as failed.
#[derive(Debug, Clone, Copy)]
pub struct LinkTiming {
    pub heartbeat: Duration,
    pub timeout: Duration,
}

/// A chain of `n` nodes for the tests: 8 slots each and a 1 kHz clock.
#[cfg(test)]
fn test_chain(n: u16) -> Vec<protocol::NodeInfo> {
    (0..n)
        .map(|id| protocol::NodeInfo {
            protocol: protocol::PROTOCOL_VERSION,
            id,
            firmware: [0; 3],
            board: "test".try_into().unwrap(),
            capacity: protocol::SceneCapacity {
                bytes: 1,
                materials: 1,
                spheres: 1,
                planes: 1,
                lights: 1,
            },
            formats: 1,
            slots: 8,
            hard_float: false,
            tick_hz: 1000,
        })
        .collect()
}
