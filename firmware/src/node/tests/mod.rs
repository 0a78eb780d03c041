//! The node against in-memory links: routing and the paper's processes
//! (`hostile`: what bad input does to them; `mid_pixel`: routing mid-pixel).

extern crate std;
use super::*;
use core::cell::Cell;
use embedded_io::{Read, ReadReady, Write, WriteReady};
use heapless::Vec;
use protocol::{checksum, Camera, ErrorCode, Heard, HostEnd, Material, Pixels, Plane, Sphere, World};
use std::collections::VecDeque;
use std::vec::Vec as StdVec;

mod hostile;
mod mid_pixel;
mod pixel_core;

/// An in-memory UART with the other end's link layer: bytes in `rx` are
/// read by the node, bytes the node writes land in `tx`, and the other end
/// acknowledges them as a neighbour would.
#[derive(Default)]
struct Pipe {
    rx: VecDeque<u8>,
    tx: StdVec<u8>,
    peer: HostEnd,
    /// Nobody at the other end: what the node writes is read, never
    /// answered.
    absent: bool,
    inbox: StdVec<Message>,
}
impl Link for Pipe {}
impl embedded_io::ErrorType for Pipe {
    type Error = core::convert::Infallible;
}
impl ReadReady for Pipe {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(!self.rx.is_empty())
    }
}
impl Read for Pipe {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let n = buf.len().min(self.rx.len());
        for b in buf.iter_mut().take(n) {
            *b = self.rx.pop_front().unwrap();
        }
        Ok(n)
    }
}
impl WriteReady for Pipe {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(true)
    }
}
impl Write for Pipe {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        self.tx.extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}
impl Pipe {
    fn push(&mut self, m: &Message) {
        self.peer.send(m);
        self.exchange();
    }
    /// The other end reads what the node wrote and answers.
    fn exchange(&mut self) {
        for b in self.tx.drain(..) {
            if let Some(Heard::Message(m)) = self.peer.push(b) {
                self.inbox.push(m);
            }
        }
        let mut out = StdVec::new();
        self.peer.output(&mut out);
        if !self.absent {
            self.rx.extend(out);
        }
    }
    fn take(&mut self) -> StdVec<Message> {
        self.exchange();
        core::mem::take(&mut self.inbox)
    }
}

/// The rig's 1 MHz clock: it stands still but for pixels, each of which
/// takes the second field's ticks (a millisecond, as a costly pixel on a
/// board: then a poll renders one); with a second core, that traces them.
struct TestClock(Cell<u64>, u64, Option<pixel_core::TestCore>);
impl Clock for TestClock {
    fn now(&self) -> u64 {
        self.0.get()
    }
    fn measure(&self, _at: (u16, u16), pixel: impl FnOnce() -> [u8; 3]) -> ([u8; 3], u64) {
        self.0.set(self.0.get() + self.1);
        (pixel(), self.1)
    }
    fn pixel_core(&self) -> Option<&dyn PixelCore> {
        self.2.as_ref().map(|c| c as &dyn PixelCore)
    }
}

fn world() -> World {
    let mut w = World {
        number: NumberFormat::F32,
        width: 32,
        height: 32,
        camera: Camera {
            eye: [0.0, 0.0, -5.0],
            forward: [0.0, 0.0, 1.0],
            right: [0.5, 0.0, 0.0],
            up: [0.0, 0.5, 0.0],
        },
        samples: 1,
        adaptive: 0.0,
        max_depth: 6,
        epsilon: 1e-4,
        epsilon_rel: 0.0,
        background: [0.0, 0.0, 0.5],
        ambient: [0.1; 3],
        materials: Vec::new(),
        spheres: Vec::new(),
        planes: Vec::new(),
        lights: Vec::new(),
    };
    w.materials
        .push(Material {
            color: [1.0, 0.0, 0.0],
            diffuse: 0.8,
            specular: 0.0,
            shininess: 1,
            reflect: 0.0,
            transmit: 0.0,
            ior: 1.0,
            checker: None,
        })
        .unwrap();
    w.spheres
        .push(Sphere {
            center: [0.0; 3],
            radius: 1.0,
            material: 0,
        })
        .unwrap();
    // A wall behind, so every pixel traces its rays (a primary ray that
    // can meet nothing traces none, and a node routes between rays).
    w.planes
        .push(Plane {
            point: [0.0, 0.0, 10.0],
            normal: [0.0, 0.0, -1.0],
            material: 0,
        })
        .unwrap();
    w
}

struct Rig {
    node: Node,
    up: Pipe,
    down: Pipe,
    clock: TestClock,
}

impl Rig {
    fn new() -> Rig {
        let config = Config {
            board: "test",
            tick_hz: 1_000_000,
            hard_float: true,
            neighbour_timeout: 1000,
        };
        Rig {
            node: Node::new(config),
            up: Pipe::default(),
            down: Pipe::default(),
            clock: TestClock(Cell::new(0), 1000, None),
        }
    }
    /// Counted as node 0 with `slots` slots; the count goes on below.
    fn with_slots(slots: u8) -> Rig {
        let mut r = Rig::new();
        r.up.push(&enumerate(0, slots));
        r.poll();
        r.up.take();
        r.down.take();
        r
    }
    /// Counted as node `next_id` with nobody answering below yet: the
    /// count has gone down and the node waits to hear from below.
    fn probing(next_id: u16) -> Rig {
        let mut r = Rig::new();
        r.down.absent = true;
        r.up.push(&enumerate(next_id, 2));
        r.poll();
        r.up.take();
        r
    }
    /// Counted as node 0 with `slots` slots and, nobody answering below,
    /// the last.
    fn last_node(slots: u8) -> Rig {
        let mut r = Rig::new();
        r.down.absent = true;
        r.up.push(&enumerate(0, slots));
        r.poll();
        r.clock.0.set(1000);
        r.poll();
        r.up.take();
        r.down.take();
        r
    }
    fn poll(&mut self) {
        for _ in 0..4 {
            self.node.poll(&mut self.up, &mut self.down, &self.clock);
            self.up.exchange();
            self.down.exchange();
        }
    }
    fn load(&mut self, job: u16) {
        for m in scene(job, false) {
            self.up.push(&m);
        }
        self.poll();
    }
    /// With job `job`'s scene loaded and what that said taken off both links.
    fn loaded(mut self, job: u16) -> Rig {
        self.load(job);
        self.up.take();
        self.down.take();
        self
    }
}

/// The host's count as it reaches the node counted `next_id`.
fn enumerate(next_id: u16, slots: u8) -> Message {
    Message::Enumerate {
        next_id,
        protocol: PROTOCOL_VERSION,
        heartbeat_ms: 25,
        timeout_ms: 250,
        slots,
    }
}

/// The scene of [`world`] for `job`, as the host sends it; `corrupt` spoils its checksum.
fn scene(job: u16, corrupt: bool) -> StdVec<Message> {
    scene_of(&world(), job, corrupt)
}

/// [`scene`] of world `w`.
fn scene_of(w: &World, job: u16, corrupt: bool) -> StdVec<Message> {
    let mut buf = [0u8; MAX_WORLD_BYTES];
    let bytes = w.to_bytes(&mut buf).unwrap().to_vec();
    let mut out = std::vec![Message::SceneBegin {
        job,
        len: bytes.len() as u32,
        checksum: checksum(&bytes) ^ corrupt as u32,
        encoding: PixelEncoding::Rgb888,
    }];
    for (i, c) in bytes.chunks(protocol::SEGMENT_BYTES).enumerate() {
        out.push(Message::SceneSegment {
            job,
            offset: (i * protocol::SEGMENT_BYTES) as u32,
            data: Vec::from_slice(c).unwrap(),
        });
    }
    out
}

/// The patch numbers of the render requests (`Render`), or with `results`
/// of the results (`Pixels`), among `msgs`.
fn patches(msgs: &[Message], results: bool) -> StdVec<u32> {
    let number = |m: &Message| match m {
        Message::Render(p) if !results => Some(p.patch),
        Message::Pixels(p) if results => Some(p.patch),
        _ => None,
    };
    msgs.iter().filter_map(number).collect()
}

/// A 4×4 patch in the image's corner, for any node.
fn corner(job: u16, patch: u32) -> Patch {
    Patch {
        job,
        patch,
        to: protocol::ANY_NODE,
        x: 0,
        y: 0,
        w: 4,
        h: 4,
    }
}

fn render(job: u16, patch: u32) -> Message {
    Message::Render(corner(job, patch))
}

/// What a node without its id or the job's scene says.
fn no_scene() -> Message {
    Message::Error {
        node: protocol::UNCOUNTED,
        code: ErrorCode::NoScene,
    }
}

/// A request addressed to node `to`.
fn render_to(job: u16, patch: u32, to: u16) -> Message {
    Message::Render(Patch {
        to,
        ..corner(job, patch)
    })
}

#[test]
fn last_node_turns_the_count_around() {
    let mut r = Rig::new();
    r.down.absent = true;
    r.up.push(&enumerate(3, 2));
    r.poll();
    assert_eq!(r.down.take(), [enumerate(4, 2)]);
    let up = r.up.take();
    assert!(matches!(&up[..], [Message::NodeInfo(i)] if i.id == 3 && i.slots == 2 && i.protocol == PROTOCOL_VERSION));
    // Silence from below until the timeout: this node is the last.
    r.clock.0.set(999);
    r.poll();
    assert!(r.up.take().is_empty());
    r.clock.0.set(1000);
    r.poll();
    assert_eq!(r.up.take(), [Message::EnumerateEnd { nodes: 4 }]);
}

#[test]
fn the_last_node_answers_reports_for_ever_and_passes_none_down() {
    let mut r = Rig::last_node(2);
    // Far more than a link's queue holds: queued for nobody below, they
    // would fill it and the node would refuse the host's requests.
    for k in 0..500 {
        r.up.push(&Message::Report);
        r.poll();
        let up = r.up.take();
        assert!(
            matches!(&up[..], [Message::NodeStats(s)] if s.node == 0),
            "report {k}: {up:?}"
        );
        assert!(r.down.take().is_empty());
    }
}

#[test]
fn a_node_that_hears_from_below_is_not_last() {
    let mut r = Rig::new();
    r.up.push(&enumerate(0, 2));
    r.poll();
    r.up.take();
    r.down.push(&Message::EnumerateEnd { nodes: 2 });
    r.clock.0.set(5000);
    r.poll();
    assert_eq!(
        r.up.take(),
        [Message::EnumerateEnd { nodes: 2 }],
        "passed up, and no second end of its own"
    );
}

/// Bytes from below that end no sound frame: what a line hitting a
/// frame leaves of it.
const DAMAGED: [u8; 6] = [0x05, 0x11, 0x22, 0x33, 0x44, 0x00];

#[test]
fn a_neighbour_whose_answer_the_line_damaged_is_waited_for() {
    let mut r = Rig::probing(0);
    // Its answer comes damaged; the neighbour timeout passes.
    r.down.rx.extend(DAMAGED);
    r.clock.0.set(1000);
    r.poll();
    assert!(r.up.take().is_empty(), "something is below: not the last yet");
    // The answer again at the neighbour's next heartbeat (25 ms), sound.
    r.down.absent = false;
    r.clock.0.set(25_000);
    r.down.push(&Message::EnumerateEnd { nodes: 2 });
    r.poll();
    assert_eq!(r.up.take(), [Message::EnumerateEnd { nodes: 2 }], "no end of its own");
}

#[test]
fn a_line_that_brings_only_damage_ends_the_count_by_the_link_timeout() {
    let mut r = Rig::probing(3);
    let mut ended = None;
    for ms in 1..=400u64 {
        r.down.rx.extend(DAMAGED);
        // The host keeps its own link alive, as it does while it counts.
        if ms % 20 == 0 {
            r.up.push(&Message::Heartbeat);
        }
        r.clock.0.set(ms * 1000);
        r.poll();
        if r.up.take().contains(&Message::EnumerateEnd { nodes: 4 }) {
            ended = Some(ms);
            break;
        }
    }
    // The link timeout is 250 ms; the last wait may start just before it
    // and lasts a heartbeat and a neighbour timeout.
    let ms = ended.expect("the count ended");
    assert!((250..=250 + 25 + 1).contains(&ms), "ended after {ms} ms");
}

#[test]
fn scene_is_stored_forwarded_and_acknowledged() {
    let mut r = Rig::new();
    r.load(9);
    let up = r.up.take();
    assert!(matches!(&up[..], [Message::SceneAck { job: 9, .. }]), "{up:?}");
    let down = r.down.take();
    assert!(matches!(down[0], Message::SceneBegin { job: 9, .. }) && down.len() >= 2);
}

#[test]
fn throughput_keeps_its_slots_and_forwards_the_rest() {
    for kept in [1, 2, 5] {
        let mut r = Rig::with_slots(kept as u8).loaded(1);
        for p in 0..6 {
            r.up.push(&render(1, p));
        }
        r.node.poll(&mut r.up, &mut r.down, &r.clock);
        assert_eq!(
            patches(&r.down.take(), false),
            (kept..6).collect::<StdVec<_>>(),
            "slots={kept}"
        );
        // The kept patches come back, in order, from this node.
        for _ in 0..600 {
            r.node.poll(&mut r.up, &mut r.down, &r.clock);
        }
        assert_eq!(patches(&r.up.take(), true), (0..kept).collect::<StdVec<_>>());
    }
}

#[test]
fn a_poll_renders_on_for_half_a_heartbeat_while_no_link_wants_the_node() {
    let mut r = Rig::with_slots(2).loaded(1);
    r.up.push(&render(1, 0));
    r.up.push(&render(1, 1));
    r.node.poll(&mut r.up, &mut r.down, &r.clock);
    let rendered = |r: &Rig| r.node.router.rendering.as_ref().map_or(0, |w| w.pixels.len() / 3);
    assert_eq!(rendered(&r), 13, "12.5 ms of 1 ms pixels (a heartbeat of 25 ms)");
    r.node.poll(&mut r.up, &mut r.down, &r.clock);
    assert_eq!(rendered(&r), 16, "the rest of the 4x4 patch, and no further");
    assert!(r.up.take().is_empty(), "the result waits for the next poll");
    r.node.poll(&mut r.up, &mut r.down, &r.clock);
    assert_eq!(patches(&r.up.take(), true), [0]);
    // The result went up before the next patch's pixels.
    assert_eq!(rendered(&r), 13);
}

#[test]
fn a_patch_for_another_node_passes_on_even_with_room() {
    let mut r = Rig::with_slots(2).loaded(1);
    let to = |patch, to| Message::Render(Patch { to, ..corner(1, patch) });
    r.up.push(&to(0, 1));
    r.up.push(&to(1, 0));
    r.node.poll(&mut r.up, &mut r.down, &r.clock);
    assert_eq!(patches(&r.down.take(), false), [0], "node 0 keeps only its own");
}

#[test]
fn routing_does_not_wait_for_a_patch_in_progress() {
    let mut r = Rig::new().loaded(1);
    r.up.push(&render(1, 0));
    r.up.push(&render(1, 1));
    r.node.poll(&mut r.up, &mut r.down, &r.clock);
    // Rendering has begun; a third request and a result from below pass at once.
    r.up.push(&render(1, 2));
    let mut px = Vec::new();
    px.extend_from_slice(&[1, 2, 3]).unwrap();
    let from_below = Message::Pixels(Pixels {
        job: 1,
        patch: 7,
        node: 1,
        encoding: PixelEncoding::Rgb888,
        idle: 0,
        elapsed: 0,
        ticks: 0,
        data: px,
    });
    r.down.push(&from_below);
    r.node.poll(&mut r.up, &mut r.down, &r.clock);
    assert_eq!(r.down.take(), [render(1, 2)]);
    assert_eq!(r.up.take(), [from_below]);
}

#[test]
fn last_node_keeps_the_surplus_and_refuses_only_past_its_limit() {
    let mut r = Rig::last_node(1);
    r.load(1);
    r.up.take();
    for p in 0..=MAX_SLOTS as u32 {
        r.up.push(&render(1, p));
    }
    r.poll();
    let errors: StdVec<Message> =
        r.up.take()
            .into_iter()
            .filter(|m| matches!(m, Message::Error { .. }))
            .collect();
    assert_eq!(
        errors,
        [Message::Error {
            node: 0,
            code: ErrorCode::NoRoom {
                patch: MAX_SLOTS as u32
            }
        }]
    );
}

#[test]
fn the_jobs_scene_sent_again_keeps_the_work_under_way() {
    let mut r = Rig::with_slots(2).loaded(1);
    // Pixels longer than a route period: one a poll.
    r.clock.1 = 20_000;
    r.up.push(&render(1, 0));
    r.poll();
    assert!(r.node.rendering());
    // For a board that rejoins, the host sends the job's scene again.
    for m in scene(1, false) {
        r.up.push(&m);
    }
    r.poll();
    assert!(r.node.rendering(), "the patch under way was dropped");
    assert!(
        r.down.take().iter().any(|m| matches!(m, Message::SceneBegin { .. })),
        "passed on"
    );
    // Acknowledged again, so the host knows this node still holds it.
    let up = r.up.take();
    assert!(
        up.iter()
            .any(|m| matches!(m, Message::SceneAck { node: 0, job: 1, .. })),
        "{up:?}"
    );
    assert!(!up.iter().any(|m| matches!(m, Message::Error { .. })), "{up:?}");
}

#[test]
fn a_board_without_its_id_says_it_has_no_scene_whoever_a_request_is_for() {
    let mut r = Rig::new();
    r.up.push(&render_to(1, 0, 3));
    r.poll();
    assert_eq!(r.up.take(), [no_scene()]);
    assert_eq!(r.down.take(), [render_to(1, 0, 3)], "and passes it on");
}
