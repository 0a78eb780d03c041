//! The paper's `throughput`: each render request from above is kept, if
//! this node has a free slot and the request is for it, or passed on down.

use super::{Downstream, Loaded, Router, Work};
use protocol::{ErrorCode, Message, Patch, MAX_PATCH_EDGE, MAX_SLOTS, PROTOCOL_VERSION};

impl Router {
    /// Keep one patch rendering and `slots - 1` waiting, pass the rest on.
    /// A patch addressed to another node always passes on.
    pub(super) fn throughput(&mut self, patch: Patch, now: u64) {
        // A board that rebooted mid-job has lost its id as well as its
        // scene, so it would not know the requests addressed to it: it says
        // so at the first request of the job, whoever it is for.
        if self.id == protocol::UNCOUNTED && self.loaded.is_none_or(|l| l.job != patch.job) {
            return self.pass_on_without_scene(patch, now);
        }
        let held = self.rendering.is_some() as usize + self.waiting.len();
        let mine = patch.to == protocol::ANY_NODE || patch.to == self.id;
        // The last node keeps what nobody before it had room for, as the
        // paper's last transputer does (its channel blocks until render is
        // free), rather than bouncing it.
        let room = if self.downstream == Downstream::Absent {
            MAX_SLOTS
        } else {
            self.slots as usize
        };
        if mine && held < room {
            if self.host_protocol != PROTOCOL_VERSION {
                return self.error(ErrorCode::ProtocolMismatch, now);
            }
            let Some(Loaded { width, height, .. }) = self.loaded.filter(|l| l.job == patch.job) else {
                return self.pass_on_without_scene(patch, now);
            };
            let fits = patch.w > 0
                && patch.h > 0
                && patch.w <= MAX_PATCH_EDGE
                && patch.h <= MAX_PATCH_EDGE
                && patch.x as u32 + patch.w as u32 <= width as u32
                && patch.y as u32 + patch.h as u32 <= height as u32;
            if !fits {
                return self.error(ErrorCode::BadPatch, now);
            }
            if self.rendering.is_none() {
                self.rendering = Some(Work::new(patch));
            } else {
                let _ = self.waiting.push_back(patch);
            }
        } else {
            self.pass_on(patch, now);
        }
    }

    /// A node without the job's scene (say, rebooted mid-render) routes on:
    /// it says so once, so the host stops counting its slots, and passes
    /// the request to the nodes beyond, which still hold the scene.
    fn pass_on_without_scene(&mut self, patch: Patch, now: u64) {
        if self.reported_no_scene != Some(patch.job) {
            self.reported_no_scene = Some(patch.job);
            self.error(ErrorCode::NoScene, now);
        }
        self.pass_on(patch, now);
    }

    /// Down to the next node; the last node has nobody to pass to.
    fn pass_on(&mut self, patch: Patch, now: u64) {
        if self.downstream == Downstream::Absent {
            self.error(ErrorCode::NoRoom { patch: patch.patch }, now);
        } else {
            self.down().send(&Message::Render(patch), now);
        }
    }
}
