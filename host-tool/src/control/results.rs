//! What came back for a patch: its record, its frame's size on the wire,
//! and its pixels put into the picture.

use super::Rect;
use anyhow::{anyhow, Result};
use protocol::{Message, Pixels};
use std::time::Duration;

/// What came back for one patch.
#[derive(Debug, Clone)]
pub struct PatchRecord {
    pub patch: u32,
    /// `None` when the host rendered it itself, having no node left.
    pub node: Option<u16>,
    pub pixels: u32,
    /// Node ticks it waited for this patch ([`Pixels::idle`]).
    pub idle: u32,
    pub elapsed: u32,
    pub ticks: u32,
    /// Pixel bytes as sent, and the whole frame that carried them.
    pub data_bytes: u32,
    pub frame_bytes: u32,
    /// When the host had it, since the render started.
    pub received: Duration,
}

/// The bytes a result takes on the wire, framing included.
pub(super) fn frame_len(px: &Pixels) -> u32 {
    let mut frame = [0u8; protocol::MAX_FRAME];
    protocol::encode(&Message::Pixels(px.clone()), protocol::Trailer::default(), &mut frame).map_or(0, |n| n as u32)
}

/// Decodes a patch's pixels whole before touching the picture, so a bad
/// result leaves no half-written patch behind.
pub(super) fn place(rgb: &mut [u8], width: usize, px: &Pixels, rect: Rect) -> Result<()> {
    let (w, h) = (rect.w as usize, rect.h as usize);
    let mut patch = vec![0u8; w * h * 3];
    protocol::pixels::decode(&px.data, px.encoding, w * h, |i, p| {
        patch[i * 3..i * 3 + 3].copy_from_slice(&p)
    })
    .map_err(|e| anyhow!("{e} ({w}x{h}, {:?})", px.encoding))?;
    put(rgb, width, rect, &patch);
    Ok(())
}

/// Writes `patch`, `rect`'s pixels in RGB888 row by row, into the picture.
pub(super) fn put(rgb: &mut [u8], width: usize, rect: Rect, patch: &[u8]) {
    let w = rect.w as usize;
    for (r, src) in patch.chunks_exact(w * 3).enumerate() {
        let at = ((rect.y as usize + r) * width + rect.x as usize) * 3;
        rgb[at..at + w * 3].copy_from_slice(src);
    }
}
