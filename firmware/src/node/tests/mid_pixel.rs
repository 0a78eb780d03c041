//! Routing between a pixel's rays: what lands while a pixel is traced.

use super::*;

/// A link whose bytes the node cannot see before `clock` reaches `from`:
/// bytes that land while a pixel is being traced.
struct Arriving<'c> {
    pipe: Pipe,
    clock: &'c TestClock,
    from: u64,
}
impl Link for Arriving<'_> {}
impl embedded_io::ErrorType for Arriving<'_> {
    type Error = core::convert::Infallible;
}
impl ReadReady for Arriving<'_> {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(self.clock.now() >= self.from && !self.pipe.rx.is_empty())
    }
}
impl Read for Arriving<'_> {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        if self.clock.now() < self.from {
            return Ok(0);
        }
        self.pipe.read(buf)
    }
}
impl WriteReady for Arriving<'_> {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(true)
    }
}
impl Write for Arriving<'_> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        self.pipe.write(buf)
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// A node rendering job 1 of a scene of 16 samples a pixel (so 16 rays),
/// its first patch under way; and `msg` landing from above mid-pixel.
fn mid_pixel(msg: &Message) -> Rig {
    let mut r = Rig::new();
    let mut w = world();
    w.samples = 4;
    for m in scene_of(&w, 1, false) {
        r.up.push(&m);
    }
    r.poll();
    r.up.take();
    r.down.take();
    r.up.push(&render(1, 0));
    r.node.poll(&mut r.up, &mut r.down, &r.clock);
    assert!(r.node.rendering());
    r.down.take();
    r.up.push(msg);
    poll_landing(&mut r, 1);
    r
}

/// One poll, the bytes queued from above landing `after` ticks into it.
fn poll_landing(r: &mut Rig, after: u64) {
    let mut up = Arriving {
        pipe: core::mem::take(&mut r.up),
        clock: &r.clock,
        from: r.clock.now() + after,
    };
    r.node.poll(&mut up, &mut r.down, &r.clock);
    r.up = core::mem::take(&mut up.pipe);
}

#[test]
fn a_request_landing_mid_pixel_passes_on_before_the_pixel_ends() {
    let mut r = mid_pixel(&render_to(1, 1, 1));
    // One poll: routing, then a pixel, in which the request landed.
    assert_eq!(r.down.take(), [render_to(1, 1, 1)]);
    assert!(r.node.rendering());
}

#[test]
fn a_new_scene_landing_mid_pixel_drops_the_patch_under_way() {
    let begin = scene(2, false).remove(0);
    let mut r = mid_pixel(&begin);
    assert!(!r.node.rendering(), "the old job's pixel went into no patch");
    assert!(matches!(r.down.take()[..], [Message::SceneBegin { job: 2, .. }]));
    // The rest of the new scene loads, and its patches render.
    for m in scene(2, false).into_iter().skip(1) {
        r.up.push(&m);
    }
    r.poll();
    assert!(r
        .up
        .take()
        .iter()
        .any(|m| matches!(m, Message::SceneAck { job: 2, .. })));
    r.up.push(&render(2, 5));
    for _ in 0..20 {
        r.poll();
    }
    assert_eq!(patches(&r.up.take(), true), [5]);
}

#[test]
fn a_request_landing_while_a_poll_renders_on_passes_on_within_it() {
    let mut r = Rig::with_slots(2).loaded(1);
    let big = Patch {
        w: 16,
        h: 16,
        ..corner(1, 0)
    };
    r.up.push(&Message::Render(big));
    r.node.poll(&mut r.up, &mut r.down, &r.clock);
    let rendered = |r: &Rig| r.node.router.rendering.as_ref().map_or(0, |w| w.pixels.len() / 3);
    assert_eq!(rendered(&r), 13, "12.5 ms of 1 ms pixels (a heartbeat of 25 ms)");
    r.up.push(&render_to(1, 1, 1));
    poll_landing(&mut r, 2500);
    // Taken at a look between rays, a millisecond at most after it landed;
    // the poll then renders on for its route period.
    assert_eq!(r.down.take(), [render_to(1, 1, 1)]);
    assert_eq!(rendered(&r), 26);
}
