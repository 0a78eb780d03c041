//! The messages that travel the chain.
//!
//! Downstream (host to the far end): [`Message::Enumerate`], scene segments,
//! [`Message::Render`], [`Message::Report`]. Upstream (towards the host):
//! everything a node says. A node routes by kind alone, as in the paper: a
//! message is either taken locally or passed on.

use heapless::{String, Vec};
use serde::{Deserialize, Serialize};

/// Bumped on any change to [`Message`], [`crate::World`] or the framing.
pub const PROTOCOL_VERSION: u16 = 6;

/// Bytes of world model per [`Message::SceneSegment`].
pub const SEGMENT_BYTES: usize = 192;
/// Largest patch edge every result of which fits one frame: a 16×16
/// RGB888 patch fills it.
pub const FRAME_PATCH_EDGE: u8 = 16;
/// Most pixel bytes a result carries: a [`FRAME_PATCH_EDGE`] patch in RGB888.
pub const MAX_PIXEL_BYTES: usize = FRAME_PATCH_EDGE as usize * FRAME_PATCH_EDGE as usize * 3;
/// Largest patch edge a node takes. A patch bigger than [`FRAME_PATCH_EDGE`]
/// comes back only where its code fits [`MAX_PIXEL_BYTES`] (flat
/// background, in QOI, takes a few bytes a row); otherwise the node answers
/// [`ErrorCode::TooBig`] and the host sends its quarters.
pub const MAX_PATCH_EDGE: u8 = 32;
pub const MAX_PATCH_PIXELS: usize = MAX_PATCH_EDGE as usize * MAX_PATCH_EDGE as usize;
pub const BOARD_NAME_LEN: usize = 16;
/// Most patches a node holds at once (one rendering, the rest waiting):
/// enough to cover a long chain's round trip (the bandwidth-delay product).
pub const MAX_SLOTS: usize = 32;

/// Node id. The host is not a node; node 0 is the one wired to the host.
pub type NodeId = u16;

/// The id of a node not yet counted (just rebooted, say). Its upstream
/// neighbour, which knows who is below it, puts the real id in.
pub const UNCOUNTED: NodeId = NodeId::MAX;

/// A [`Patch`] for whichever node has room first.
pub const ANY_NODE: NodeId = NodeId::MAX;

/// Everything on the wire.
///
/// Variant order is part of the protocol. `NodeInfo` stays variant 1 and
/// starts with the protocol version in every version, so that a host can name
/// the version of a node it cannot otherwise understand.
// Pixels dwarfs the rest, by design: no_std without alloc cannot box it,
// and a node holds at most a few messages at a time.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// Down. The paper's count: each node takes `next_id` as its id and
    /// passes `next_id + 1` on. It also sets every node's link timing:
    /// a heartbeat goes out on a link quiet for `heartbeat_ms`, and a
    /// neighbour silent for `timeout_ms` is taken as failed. Each node
    /// takes up to `slots` patches at once (clamped to 1..=[`MAX_SLOTS`]):
    /// the paper's throughput buffer is `slots = 2`, none is 1.
    Enumerate {
        next_id: NodeId,
        protocol: u16,
        heartbeat_ms: u16,
        timeout_ms: u16,
        slots: u8,
    },
    /// Up. One node describing itself.
    NodeInfo(NodeInfo),
    /// Up. From the last node: the chain holds `nodes` nodes.
    EnumerateEnd { nodes: u16 },
    /// Down. A new world model of `len` bytes with CRC-32C `checksum`
    /// follows; the job's pixels come back in `encoding`.
    SceneBegin {
        job: u16,
        len: u32,
        checksum: u32,
        encoding: PixelEncoding,
    },
    /// Down. Bytes `offset..offset+data.len()` of the world model.
    SceneSegment {
        job: u16,
        offset: u32,
        data: Vec<u8, SEGMENT_BYTES>,
    },
    /// Up. The node holds the whole world model; `checksum` is what it computed.
    SceneAck { node: NodeId, job: u16, checksum: u32 },
    /// Down. One patch to render: the paper's "two words" of position, plus size.
    Render(Patch),
    /// Up. The rendered patch.
    Pixels(Pixels),
    /// Up. Something went wrong at `node`.
    Error { node: NodeId, code: ErrorCode },
    /// Down. Every node answers with its [`NodeStats`].
    Report,
    /// Up.
    NodeStats(NodeStats),
    /// Either way, between neighbours only: "I am alive". Never forwarded.
    Heartbeat,
    /// Up. `reporter` stopped hearing its downstream neighbour `node`.
    /// With `bypassed` it now reaches the node after `node` over its spare
    /// link; without, every node beyond `reporter` is cut off.
    NodeLost {
        reporter: NodeId,
        node: NodeId,
        bypassed: bool,
    },
    /// Down. Every node answers with [`Message::Holding`].
    Audit { seq: u16 },
    /// Up. The patches `node` holds (rendering and buffered) for audit `seq`.
    Holding {
        node: NodeId,
        seq: u16,
        patches: Vec<u32, MAX_SLOTS>,
    },
}

/// The first postcard byte of every [`Message::Render`] and
/// [`Message::Pixels`]: the variant's number (a varint, one byte below 128).
pub const RENDER_TAG: u8 = 6;
pub const PIXELS_TAG: u8 = 7;

impl Message {
    /// Whether `payload`, a message's postcard bytes, is a
    /// [`Message::Pixels`]: a node passes results up by this alone, unread.
    pub fn is_pixels(payload: &[u8]) -> bool {
        payload.first() == Some(&PIXELS_TAG)
    }

    /// Whether `payload` is a [`Message::Render`].
    pub fn is_render(payload: &[u8]) -> bool {
        payload.first() == Some(&RENDER_TAG)
    }

    /// The patch of a [`Message::Render`]'s postcard bytes, read alone: a
    /// node routes requests without building a whole `Message`, whose
    /// result-sized buffer an M0+ would copy about at every move.
    pub fn render_patch(payload: &[u8]) -> Option<Patch> {
        match payload.split_first() {
            Some((&RENDER_TAG, patch)) => postcard::from_bytes(patch).ok(),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeInfo {
    pub protocol: u16,
    pub id: NodeId,
    pub firmware: [u8; 3],
    pub board: String<BOARD_NAME_LEN>,
    pub capacity: SceneCapacity,
    /// The [`NumberFormat`](crate::NumberFormat)s this node renders, as a bit set of `1 << format`.
    pub formats: u8,
    /// Patches the node accepts at once, as granted from the host's request.
    pub slots: u8,
    /// f32 runs in hardware here; without, fixed point is the cheaper format.
    pub hard_float: bool,
    /// Rate of the clock behind [`Pixels::idle`], [`Pixels::elapsed`] and [`Pixels::ticks`].
    pub tick_hz: u32,
}

/// What a node can hold of a world model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SceneCapacity {
    pub bytes: u32,
    pub materials: u8,
    pub spheres: u8,
    pub planes: u8,
    pub lights: u8,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Patch {
    pub job: u16,
    pub patch: u32,
    /// The node this patch is for, or [`ANY_NODE`]: the first with room
    /// takes it (the paper's scheme).
    pub to: NodeId,
    pub x: u16,
    pub y: u16,
    pub w: u8,
    pub h: u8,
}

impl Patch {
    pub fn pixels(&self) -> usize {
        self.w as usize * self.h as usize
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PixelEncoding {
    /// Row-major, 3 bytes a pixel: exact.
    Rgb888,
    /// Row-major, 2 bytes a pixel, little-endian 5:6:5: two thirds of the
    /// link, at the cost of the low colour bits.
    Rgb565,
    /// [`PixelEncoding::Rgb565`] run-length coded (see [`crate::pixels`]):
    /// the same pixels, fewer bytes where neighbours repeat.
    Rgb565Rle,
    /// RGB888 losslessly coded by QOI's operations, per patch (see
    /// [`crate::pixels`]): runs, a 64-entry index of recent colours, small
    /// differences. A node falls back to [`PixelEncoding::Rgb888`] for a
    /// patch the code would make bigger.
    Qoi,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pixels {
    pub job: u16,
    pub patch: u32,
    pub node: NodeId,
    pub encoding: PixelEncoding,
    /// Ticks ([`NodeInfo::tick_hz`]) the node waited for this patch: from
    /// queuing its previous result (or from the job's first request) to
    /// this patch's first pixel. 0 while the buffer keeps it busy, so it
    /// costs one byte on the wire where a clock reading would cost five.
    pub idle: u32,
    /// Ticks from the first pixel until the result was queued: includes
    /// routing in between and any wait for room on the upstream link.
    pub elapsed: u32,
    /// Ticks spent computing pixels alone. Under QEMU `-icount` each tick
    /// is a fixed number of instructions, so this is the patch's cost.
    pub ticks: u32,
    pub data: Vec<u8, MAX_PIXEL_BYTES>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ErrorCode {
    /// The node speaks another protocol version and ignores this request.
    ProtocolMismatch,
    /// Render refused: no world model with this job id is loaded.
    NoScene,
    /// Render refused: the patch is empty, too big or outside the image.
    BadPatch,
    /// Render refused: every slot was full and there is nobody downstream.
    NoRoom { patch: u32 },
    /// The world model's checksum did not match.
    SceneChecksum,
    /// The world model decoded badly or exceeds this node's capacity.
    SceneInvalid,
    /// The world model asks for a number format this node lacks.
    FormatUnsupported,
    /// Rendered, but no pixel code fits the patch's pixels in one frame:
    /// a patch over [`FRAME_PATCH_EDGE`] with too much detail.
    TooBig { job: u16, patch: u32 },
}

/// Counters a node keeps for each of its two links.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkCounters {
    pub bytes_rx: u32,
    pub bytes_tx: u32,
    pub frames_dropped: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeStats {
    pub node: NodeId,
    pub up: LinkCounters,
    pub down: LinkCounters,
    pub patches: u32,
    /// Ticks spent computing pixels since the scene was loaded.
    pub busy_ticks: u64,
    /// Ticks since the first render request of the scene reached this node.
    pub elapsed_ticks: u64,
}
