//! How a patch's pixels travel: [`PixelEncoding`] both ways.
//!
//! The return link carries every pixel of the picture, so its bytes per
//! pixel set the chain's link bound. RGB565 cuts them to two; the run-length
//! form (PackBits over 16-bit pixels) cuts repeats further. A header byte
//! `h < 128` is followed by `h + 1` literal pixels, a header `h >= 128` by
//! one pixel that stands for `h - 126` (2 to 129) copies.
//!
//! QOI's operations ("The Quite OK Image Format", D. Szablewski, 2021) code
//! RGB888 losslessly: on the bundled scenes 0.17 to 1.0 bytes a pixel in
//! 8×8 and 16×16 patches, against 0.28 to 1.44 for PackBits over 24-bit
//! pixels. The `qoi` crate writes whole images: its 14-byte header and
//! 8-byte end marker would cost a 64-pixel patch a third of a byte a pixel,
//! so the operations are coded here, with the same state reset every patch.

use crate::{PixelEncoding, MAX_PIXEL_BYTES};
use heapless::Vec;

/// Why received pixel data does not make the patch it claims to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelsError {
    /// The data holds this many pixels, not the patch's.
    WrongCount { expected: usize, got: usize },
    /// A run-length header at byte `at` points past the end.
    Truncated { at: usize },
}

impl core::fmt::Display for PixelsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            PixelsError::WrongCount { expected, got } => write!(f, "{got} pixels of data for a patch of {expected}"),
            PixelsError::Truncated { at } => write!(f, "run-length data truncated at byte {at}"),
        }
    }
}

const LITERAL_MAX: usize = 128;
const RUN_MAX: usize = 129;

// QOI's operation tags (two high bits; 0xfe and 0xff are whole bytes).
const QOI_INDEX: u8 = 0x00;
const QOI_DIFF: u8 = 0x40;
const QOI_LUMA: u8 = 0x80;
const QOI_RUN: u8 = 0xc0;
const QOI_RGB: u8 = 0xfe;
const QOI_RUN_MAX: usize = 62;

fn qoi_hash([r, g, b]: [u8; 3]) -> usize {
    (r as usize * 3 + g as usize * 5 + b as usize * 7 + 255 * 11) % 64
}

/// QOI-codes `rgb`; `None` if that would not fit the buffer a patch's RGB888 does.
fn qoi_encode(rgb: &[u8]) -> Option<Vec<u8, MAX_PIXEL_BYTES>> {
    let mut out: Vec<u8, MAX_PIXEL_BYTES> = Vec::new();
    let mut index = [[0u8; 3]; 64];
    let mut prev = [0u8; 3];
    let mut run = 0usize;
    for c in rgb.chunks_exact(3) {
        let p = [c[0], c[1], c[2]];
        if p == prev {
            run += 1;
            if run == QOI_RUN_MAX {
                out.push(QOI_RUN | (run - 1) as u8).ok()?;
                run = 0;
            }
            continue;
        }
        if run > 0 {
            out.push(QOI_RUN | (run - 1) as u8).ok()?;
            run = 0;
        }
        let h = qoi_hash(p);
        if index[h] == p {
            out.push(QOI_INDEX | h as u8).ok()?;
        } else {
            index[h] = p;
            let d = |i: usize| p[i].wrapping_sub(prev[i]) as i8 as i16;
            let (dr, dg, db) = (d(0), d(1), d(2));
            let (dr_dg, db_dg) = (dr - dg, db - dg);
            if (-2..=1).contains(&dr) && (-2..=1).contains(&dg) && (-2..=1).contains(&db) {
                out.push(QOI_DIFF | ((dr + 2) << 4 | (dg + 2) << 2 | (db + 2)) as u8)
                    .ok()?;
            } else if (-32..=31).contains(&dg) && (-8..=7).contains(&dr_dg) && (-8..=7).contains(&db_dg) {
                out.push(QOI_LUMA | (dg + 32) as u8).ok()?;
                out.push(((dr_dg + 8) << 4 | (db_dg + 8)) as u8).ok()?;
            } else {
                out.extend_from_slice(&[QOI_RGB, p[0], p[1], p[2]]).ok()?;
            }
        }
        prev = p;
    }
    if run > 0 {
        out.push(QOI_RUN | (run - 1) as u8).ok()?;
    }
    Some(out)
}

fn qoi_decode(data: &[u8], pixels: usize, mut put: impl FnMut(usize, [u8; 3])) -> Result<(), PixelsError> {
    let mut index = [[0u8; 3]; 64];
    let mut prev = [0u8; 3];
    let (mut at, mut n) = (0, 0);
    while at < data.len() {
        let b = data[at];
        let (count, next) = if b == QOI_RGB {
            let Some(c) = data.get(at + 1..at + 4) else {
                return Err(PixelsError::Truncated { at });
            };
            prev = [c[0], c[1], c[2]];
            (1, at + 4)
        } else {
            match b & 0xc0 {
                QOI_INDEX => {
                    prev = index[b as usize];
                    (1, at + 1)
                }
                QOI_DIFF => {
                    let d = |shift: u8| ((b >> shift) & 3).wrapping_sub(2);
                    prev = [
                        prev[0].wrapping_add(d(4)),
                        prev[1].wrapping_add(d(2)),
                        prev[2].wrapping_add(d(0)),
                    ];
                    (1, at + 1)
                }
                QOI_LUMA => {
                    let Some(&c) = data.get(at + 1) else {
                        return Err(PixelsError::Truncated { at });
                    };
                    let dg = (b & 0x3f).wrapping_sub(32);
                    let dr = dg.wrapping_add(c >> 4).wrapping_sub(8);
                    let db = dg.wrapping_add(c & 0x0f).wrapping_sub(8);
                    prev = [
                        prev[0].wrapping_add(dr),
                        prev[1].wrapping_add(dg),
                        prev[2].wrapping_add(db),
                    ];
                    (1, at + 2)
                }
                // QOI_RUN: 0xff (QOI's RGBA) never comes from `qoi_encode`.
                _ if b == 0xff => return Err(PixelsError::Truncated { at }),
                _ => ((b & 0x3f) as usize + 1, at + 1),
            }
        };
        index[qoi_hash(prev)] = prev;
        if n + count > pixels {
            return Err(PixelsError::WrongCount {
                expected: pixels,
                got: n + count,
            });
        }
        for k in 0..count {
            put(n + k, prev);
        }
        n += count;
        at = next;
    }
    if n != pixels {
        return Err(PixelsError::WrongCount {
            expected: pixels,
            got: n,
        });
    }
    Ok(())
}

pub fn to_565([r, g, b]: [u8; 3]) -> u16 {
    (r as u16 >> 3) << 11 | (g as u16 >> 2) << 5 | b as u16 >> 3
}

/// Widens with the top bits repeated, so 0 and full scale survive the trip.
pub fn from_565(p: u16) -> [u8; 3] {
    let (r, g, b) = ((p >> 11) as u8 & 31, (p >> 5) as u8 & 63, p as u8 & 31);
    [r << 3 | r >> 2, g << 2 | g >> 4, b << 3 | b >> 2]
}

/// Encodes RGB888 `rgb` (3 bytes a pixel) as `encoding` asks, and says
/// which encoding it used: QOI falls back to RGB888 for a patch it would
/// make bigger. `None` when no code fits [`MAX_PIXEL_BYTES`], which every
/// patch of up to [`crate::FRAME_PATCH_EDGE`] squared pixels does.
pub fn encode(rgb: &[u8], encoding: PixelEncoding) -> Option<(PixelEncoding, Vec<u8, MAX_PIXEL_BYTES>)> {
    let raw = || Some((PixelEncoding::Rgb888, Vec::from_slice(rgb).ok()?));
    match encoding {
        PixelEncoding::Rgb888 => return raw(),
        PixelEncoding::Qoi => {
            return match qoi_encode(rgb) {
                Some(q) if q.len() < rgb.len() => Some((encoding, q)),
                _ => raw(),
            }
        }
        PixelEncoding::Rgb565 | PixelEncoding::Rgb565Rle => {}
    }
    let mut out = Vec::new();
    let px = rgb.chunks_exact(3).map(|c| to_565([c[0], c[1], c[2]]));
    match encoding {
        PixelEncoding::Rgb888 | PixelEncoding::Qoi => {}
        PixelEncoding::Rgb565 => {
            for p in px {
                out.extend_from_slice(&p.to_le_bytes()).ok()?;
            }
        }
        PixelEncoding::Rgb565Rle => {
            let mut literal_at: Option<usize> = None;
            let mut px = px.peekable();
            while let Some(p) = px.next() {
                let mut run = 1;
                while run < RUN_MAX && px.peek() == Some(&p) {
                    px.next();
                    run += 1;
                }
                if run >= 2 {
                    literal_at = None;
                    out.push((run + 126) as u8).ok()?;
                } else {
                    match literal_at {
                        Some(at) if (out[at] as usize) < LITERAL_MAX - 1 => out[at] += 1,
                        _ => {
                            literal_at = Some(out.len());
                            out.push(0).ok()?;
                        }
                    }
                }
                out.extend_from_slice(&p.to_le_bytes()).ok()?;
            }
        }
    }
    Some((encoding, out))
}

/// Decodes `data` into exactly `pixels` RGB888 pixels, handed to `put` in
/// order. Malformed data is an error, never a panic.
pub fn decode(
    data: &[u8],
    encoding: PixelEncoding,
    pixels: usize,
    mut put: impl FnMut(usize, [u8; 3]),
) -> Result<(), PixelsError> {
    let wrong = |got| PixelsError::WrongCount { expected: pixels, got };
    match encoding {
        PixelEncoding::Rgb888 => {
            if data.len() != pixels * 3 {
                return Err(wrong(data.len() / 3));
            }
            for (i, c) in data.chunks_exact(3).enumerate() {
                put(i, [c[0], c[1], c[2]]);
            }
        }
        PixelEncoding::Rgb565 => {
            if data.len() != pixels * 2 {
                return Err(wrong(data.len() / 2));
            }
            for (i, c) in data.chunks_exact(2).enumerate() {
                put(i, from_565(u16::from_le_bytes([c[0], c[1]])));
            }
        }
        PixelEncoding::Qoi => qoi_decode(data, pixels, put)?,
        PixelEncoding::Rgb565Rle => {
            let (mut at, mut n) = (0, 0);
            while at < data.len() {
                let h = data[at] as usize;
                let (count, literal) = if h < LITERAL_MAX {
                    (h + 1, true)
                } else {
                    (h - 126, false)
                };
                let bytes = if literal { count * 2 } else { 2 };
                let Some(body) = data.get(at + 1..at + 1 + bytes) else {
                    return Err(PixelsError::Truncated { at });
                };
                if n + count > pixels {
                    return Err(wrong(n + count));
                }
                for k in 0..count {
                    let c = if literal { &body[k * 2..k * 2 + 2] } else { body };
                    put(n + k, from_565(u16::from_le_bytes([c[0], c[1]])));
                }
                n += count;
                at += 1 + bytes;
            }
            if n != pixels {
                return Err(wrong(n));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::{FRAME_PATCH_EDGE, MAX_PATCH_PIXELS};
    use std::vec::Vec as StdVec;

    /// Pixels of the largest patch every code fits in a frame.
    const FRAME_PIXELS: usize = FRAME_PATCH_EDGE as usize * FRAME_PATCH_EDGE as usize;

    fn round_trip(rgb: &[u8], e: PixelEncoding) -> StdVec<u8> {
        let (used, out) = encode(rgb, e).unwrap();
        let mut back = std::vec![0u8; rgb.len()];
        decode(&out, used, rgb.len() / 3, |i, p| {
            back[i * 3..i * 3 + 3].copy_from_slice(&p)
        })
        .unwrap();
        back
    }

    #[test]
    fn every_encoding_round_trips_what_it_keeps() {
        let rgb: StdVec<u8> = (0..FRAME_PIXELS * 3).map(|i| ((i * 37) % 256) as u8).collect();
        assert_eq!(round_trip(&rgb, PixelEncoding::Rgb888), rgb);
        let in565: StdVec<u8> = rgb
            .chunks(3)
            .flat_map(|c| from_565(to_565([c[0], c[1], c[2]])))
            .collect();
        assert_eq!(round_trip(&rgb, PixelEncoding::Rgb565), in565);
        assert_eq!(round_trip(&rgb, PixelEncoding::Rgb565Rle), in565);
    }

    #[test]
    fn runs_shrink_and_extremes_survive() {
        assert_eq!(from_565(to_565([255, 255, 255])), [255, 255, 255]);
        assert_eq!(from_565(to_565([0, 0, 0])), [0, 0, 0]);
        let flat = [9u8, 200, 31].repeat(FRAME_PIXELS);
        let (_, out) = encode(&flat, PixelEncoding::Rgb565Rle).unwrap();
        // 256 equal pixels: two runs of at most 129, 3 bytes each.
        assert_eq!(out.len(), 6);
        assert_eq!(
            round_trip(&flat, PixelEncoding::Rgb565Rle),
            round_trip(&flat, PixelEncoding::Rgb565)
        );
    }

    #[test]
    fn qoi_is_lossless_small_on_flat_patches_and_never_bigger_than_rgb888() {
        let flat = [9u8, 200, 31].repeat(FRAME_PIXELS);
        let (used, out) = encode(&flat, PixelEncoding::Qoi).unwrap();
        // The first pixel differs from QOI's black start (4 bytes), then 255
        // copies in runs of at most 62 (5 bytes).
        assert_eq!((used, out.len()), (PixelEncoding::Qoi, 4 + 5));
        assert_eq!(round_trip(&flat, PixelEncoding::Qoi), flat);
        // A gradient: small differences, a byte or two a pixel.
        let ramp: StdVec<u8> = (0..FRAME_PIXELS).flat_map(|i| [i as u8, (i / 2) as u8, 200]).collect();
        let (used, out) = encode(&ramp, PixelEncoding::Qoi).unwrap();
        assert!(
            used == PixelEncoding::Qoi && out.len() < ramp.len() / 2,
            "{}",
            out.len()
        );
        assert_eq!(round_trip(&ramp, PixelEncoding::Qoi), ramp);
        // Noise would cost 4 bytes a pixel: it goes as RGB888.
        let noise: StdVec<u8> = (0..FRAME_PIXELS * 3)
            .map(|i| ((i * 7919 + i * i * 31) % 251) as u8)
            .collect();
        let (used, out) = encode(&noise, PixelEncoding::Qoi).unwrap();
        assert_eq!((used, out.len()), (PixelEncoding::Rgb888, noise.len()));
        assert_eq!(round_trip(&noise, PixelEncoding::Qoi), noise);
    }

    #[test]
    fn a_patch_over_a_frame_comes_back_only_where_its_code_fits() {
        // Flat: a few bytes of QOI, whatever the size.
        let flat = [9u8, 200, 31].repeat(MAX_PATCH_PIXELS);
        let (used, out) = encode(&flat, PixelEncoding::Qoi).unwrap();
        assert!(used == PixelEncoding::Qoi && out.len() < 32, "{}", out.len());
        assert_eq!(round_trip(&flat, PixelEncoding::Qoi), flat);
        // Detail over a frame's worth, in any code, or RGB565 of any kind: none.
        let noise: StdVec<u8> = (0..MAX_PATCH_PIXELS * 3)
            .map(|i| ((i * 7919 + i * i * 31) % 251) as u8)
            .collect();
        for code in [
            PixelEncoding::Rgb888,
            PixelEncoding::Rgb565,
            PixelEncoding::Rgb565Rle,
            PixelEncoding::Qoi,
        ] {
            assert!(encode(&noise, code).is_none(), "{code:?}");
        }
        assert!(encode(&flat, PixelEncoding::Rgb565).is_none());
    }

    proptest::proptest! {
        #[test]
        fn qoi_round_trips_any_patch(px in proptest::collection::vec((0u8..6, proptest::num::u8::ANY), 1..=FRAME_PIXELS)) {
            // Repeats, near neighbours and far jumps, so every operation shows up.
            let rgb: StdVec<u8> = px.iter().flat_map(|&(v, w)| [v * 3, v.wrapping_mul(40).wrapping_add(w % 9), w]).collect();
            proptest::prop_assert_eq!(round_trip(&rgb, PixelEncoding::Qoi), rgb);
        }

        #[test]
        fn rle_round_trips_any_patch(px in proptest::collection::vec(0u8..4, 1..=FRAME_PIXELS)) {
            // Few distinct values, so runs and literals mix.
            let rgb: StdVec<u8> = px.iter().flat_map(|&v| [v * 60, 0, v * 8]).collect();
            proptest::prop_assert_eq!(round_trip(&rgb, PixelEncoding::Rgb565Rle), round_trip(&rgb, PixelEncoding::Rgb565));
        }

        #[test]
        fn garbage_decodes_to_an_error_or_the_right_count(data in proptest::collection::vec(proptest::num::u8::ANY, 0..600), pixels in 0usize..300) {
            for code in [PixelEncoding::Rgb888, PixelEncoding::Rgb565, PixelEncoding::Rgb565Rle, PixelEncoding::Qoi] {
                let mut n = 0;
                if decode(&data, code, pixels, |i, _| n = n.max(i + 1)).is_ok() {
                    proptest::prop_assert_eq!(n, pixels, "{:?}", code);
                }
                proptest::prop_assert!(n <= pixels, "{:?}", code);
            }
        }
    }
}
