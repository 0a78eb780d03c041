//! What a render met along the way (failures, repeats, patches sent again)
//! and what they cost: the figures `raychain` prints and the tests read.

use std::time::Duration;

/// What failures the render met and what they cost.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FaultFigures {
    /// Nodes found failed (by a neighbour, or by the host for node 0).
    pub detected: u32,
    /// Patches handed out again because no live node held them.
    pub patches_reissued: u32,
    /// Results that came twice; the second is dropped by patch id.
    pub duplicates_dropped: u32,
    /// Results for no patch of the render, or whose pixels did not decode:
    /// dropped, their patches sent again.
    pub bad_results: u32,
    /// Copies of queued patches sent to idle nodes at the end.
    pub backups_sent: u32,
    /// Frames dropped on every link for a bad CRC or framing.
    pub frames_dropped: u64,
    /// Worst time from a fault striking to its detection, where the fault
    /// time is known (injected faults).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detect_ms: Option<f64>,
    /// Audits run: asking every node what it holds.
    pub audits: u32,
    /// Patches the host rendered itself because no node was left.
    pub rendered_by_host: u32,
    /// Patches whose pixels no code fitted in a frame, sent again as quarters.
    pub too_big: u32,
    /// Nodes lost, in the order found.
    pub lost: Vec<u16>,
    /// Boards that rebooted and came back, with when (seconds since the
    /// render started): counted again, sent the scene, given work.
    pub rejoined: Vec<(u16, f64)>,
    #[serde(skip)]
    /// Who was found failed, and when, since the render started.
    pub detections: Vec<(u16, Duration)>,
}
