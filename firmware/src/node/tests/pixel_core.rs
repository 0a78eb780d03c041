//! A node whose board traces on a second core ([`PixelCore`]): the same
//! pixels as one core's, and no pixel of an old scene in a new job.

use super::*;
use std::cell::RefCell;

/// An image pixel's column and row.
type Pixel = (u16, u16);

/// A second core that traces each pixel when it is handed over and gives
/// it back once the test lets it (`finish`), in order, as the Pico's core 1
/// does.
#[derive(Default)]
pub(super) struct TestCore {
    /// Where and what colour, in the order handed over.
    traced: RefCell<VecDeque<(Pixel, [u8; 3])>>,
    /// Pixels done, ready to be taken.
    done: Cell<usize>,
    /// Pixels handed over, all told.
    handed: Cell<usize>,
}

impl TestCore {
    fn finish(&self, n: usize) {
        self.done.set((self.done.get() + n).min(self.traced.borrow().len()));
    }
}

impl PixelCore for TestCore {
    #[allow(unsafe_code)]
    unsafe fn start(&self, scene: &Scene, (px, py): (u16, u16)) -> bool {
        let mut traced = self.traced.borrow_mut();
        if traced.len() >= PIXELS_IN_FLIGHT {
            return false;
        }
        traced.push_back(((px, py), scene.pixel(px, py)));
        self.handed.set(self.handed.get() + 1);
        true
    }
    fn take(&self) -> Option<((u16, u16), [u8; 3], u32)> {
        if self.done.get() == 0 {
            return None;
        }
        self.done.set(self.done.get() - 1);
        let (at, rgb) = self.traced.borrow_mut().pop_front()?;
        Some((at, rgb, 7))
    }
    fn idle(&self) -> bool {
        self.traced.borrow().is_empty()
    }
}

/// Counted, with job 1's scene, its board tracing on a second core or not.
fn rig(second_core: bool) -> Rig {
    let mut r = Rig::with_slots(2);
    r.clock.2 = second_core.then(TestCore::default);
    r.loaded(1)
}

/// [`world`] in green: every pixel of the red one's differs.
fn green() -> World {
    let mut w = world();
    w.materials[0].color = [0.0, 1.0, 0.0];
    w
}

fn core(r: &Rig) -> &TestCore {
    r.clock.2.as_ref().unwrap()
}

/// Polls, letting a second core finish a pixel each time, until `r` sends a result up.
fn result(r: &mut Rig) -> Pixels {
    for _ in 0..200 {
        if let Some(c) = &r.clock.2 {
            c.finish(1);
        }
        r.poll();
        if let Some(Message::Pixels(p)) = r.up.take().into_iter().find(|m| matches!(m, Message::Pixels(_))) {
            return p;
        }
    }
    panic!("no result in 200 polls");
}

#[test]
fn a_patch_traced_on_a_second_core_is_the_patch_one_core_traces() {
    let mut one = rig(false);
    one.up.push(&render(1, 5));
    let alone = result(&mut one);
    let mut two = rig(true);
    two.up.push(&render(1, 5));
    let split = result(&mut two);
    assert_eq!((split.patch, &split.data), (alone.patch, &alone.data));
    // The core's own ticks, 7 a pixel, are the patch's cost.
    assert_eq!(split.ticks, 7 * 16);
    assert!(core(&two).idle());
}

#[test]
fn the_node_hands_a_second_core_no_more_pixels_than_it_holds() {
    let mut r = rig(true);
    r.up.push(&render(1, 5));
    r.poll();
    assert_eq!(core(&r).handed.get(), PIXELS_IN_FLIGHT);
    r.poll();
    assert_eq!(
        core(&r).handed.get(),
        PIXELS_IN_FLIGHT,
        "nothing came back, so nothing more went"
    );
    core(&r).finish(1);
    r.poll();
    assert_eq!(core(&r).handed.get(), PIXELS_IN_FLIGHT + 1);
}

#[test]
fn a_new_scene_waits_for_the_second_core_and_no_old_pixel_enters_the_new_job() {
    // What job 2's patch is, traced by one core.
    let mut one = rig(false);
    for m in scene_of(&green(), 2, false) {
        one.up.push(&m);
    }
    one.poll();
    one.up.push(&render(2, 9));
    let want = result(&mut one);

    let mut r = rig(true);
    r.up.push(&render(1, 5));
    r.poll();
    // Job 2's scene comes while two red pixels of job 1 are out.
    for m in scene_of(&green(), 2, false) {
        r.up.push(&m);
    }
    r.poll();
    let acked = |msgs: &[Message]| msgs.iter().any(|m| matches!(m, Message::SceneAck { job: 2, .. }));
    assert!(
        !acked(&r.up.take()),
        "the scene is not taken while the core may still read the old one"
    );
    core(&r).finish(PIXELS_IN_FLIGHT);
    r.poll();
    assert!(acked(&r.up.take()), "taken once the core is through with the old one");
    r.up.push(&render(2, 9));
    let got = result(&mut r);
    assert_eq!((got.job, got.patch), (2, 9));
    assert_eq!(
        got.data, want.data,
        "every pixel green, none of the red ones that were out"
    );
    assert_eq!(
        core(&r).handed.get(),
        PIXELS_IN_FLIGHT + 16,
        "two of job 1's, then job 2's sixteen"
    );
}
