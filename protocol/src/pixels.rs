//! How a patch's pixels travel: [`PixelEncoding`] both ways.
//!
//! The return link carries every pixel of the picture, so its bytes per
//! pixel set the chain's link bound. RGB565 cuts them to two; the run-length
//! form (PackBits over 16-bit pixels) cuts repeats further. A header byte
//! `h < 128` is followed by `h + 1` literal pixels, a header `h >= 128` by
//! one pixel that stands for `h - 126` (2 to 129) copies.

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

pub fn to_565([r, g, b]: [u8; 3]) -> u16 {
    (r as u16 >> 3) << 11 | (g as u16 >> 2) << 5 | b as u16 >> 3
}

/// Widens with the top bits repeated, so 0 and full scale survive the trip.
pub fn from_565(p: u16) -> [u8; 3] {
    let (r, g, b) = ((p >> 11) as u8 & 31, (p >> 5) as u8 & 63, p as u8 & 31);
    [r << 3 | r >> 2, g << 2 | g >> 4, b << 3 | b >> 2]
}

/// Encodes RGB888 `rgb` (3 bytes a pixel). RGB888 is handed back as it
/// is, so the common case needs no second patch-sized buffer (on a node's
/// stack, that matters). Every encoding of a patch of at most
/// `MAX_PATCH_PIXELS` fits.
pub fn encode(rgb: Vec<u8, MAX_PIXEL_BYTES>, encoding: PixelEncoding) -> Vec<u8, MAX_PIXEL_BYTES> {
    if encoding == PixelEncoding::Rgb888 {
        return rgb;
    }
    let mut out = Vec::new();
    let px = rgb.chunks_exact(3).map(|c| to_565([c[0], c[1], c[2]]));
    match encoding {
        PixelEncoding::Rgb888 => {}
        PixelEncoding::Rgb565 => {
            for p in px {
                let _ = out.extend_from_slice(&p.to_le_bytes());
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
                    let _ = out.push((run + 126) as u8);
                } else {
                    match literal_at {
                        Some(at) if (out[at] as usize) < LITERAL_MAX - 1 => out[at] += 1,
                        _ => {
                            literal_at = Some(out.len());
                            let _ = out.push(0);
                        }
                    }
                }
                let _ = out.extend_from_slice(&p.to_le_bytes());
            }
        }
    }
    out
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
    use crate::MAX_PATCH_PIXELS;
    use std::vec::Vec as StdVec;

    fn round_trip(rgb: &[u8], e: PixelEncoding) -> StdVec<u8> {
        let out = encode(Vec::from_slice(rgb).unwrap(), e);
        let mut back = std::vec![0u8; rgb.len()];
        decode(&out, e, rgb.len() / 3, |i, p| {
            back[i * 3..i * 3 + 3].copy_from_slice(&p)
        })
        .unwrap();
        back
    }

    #[test]
    fn every_encoding_round_trips_what_it_keeps() {
        let rgb: StdVec<u8> = (0..MAX_PATCH_PIXELS * 3).map(|i| ((i * 37) % 256) as u8).collect();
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
        let flat = [9u8, 200, 31].repeat(MAX_PATCH_PIXELS);
        let out = encode(Vec::from_slice(&flat).unwrap(), PixelEncoding::Rgb565Rle);
        // 256 equal pixels: two runs of at most 129, 3 bytes each.
        assert_eq!(out.len(), 6);
        assert_eq!(
            round_trip(&flat, PixelEncoding::Rgb565Rle),
            round_trip(&flat, PixelEncoding::Rgb565)
        );
    }

    proptest::proptest! {
        #[test]
        fn rle_round_trips_any_patch(px in proptest::collection::vec(0u8..4, 1..=MAX_PATCH_PIXELS)) {
            // Few distinct values, so runs and literals mix.
            let rgb: StdVec<u8> = px.iter().flat_map(|&v| [v * 60, 0, v * 8]).collect();
            proptest::prop_assert_eq!(round_trip(&rgb, PixelEncoding::Rgb565Rle), round_trip(&rgb, PixelEncoding::Rgb565));
        }

        #[test]
        fn garbage_decodes_to_an_error_or_the_right_count(data in proptest::collection::vec(proptest::num::u8::ANY, 0..600), pixels in 0usize..300) {
            let mut n = 0;
            if decode(&data, PixelEncoding::Rgb565Rle, pixels, |i, _| n = n.max(i + 1)).is_ok() {
                proptest::prop_assert_eq!(n, pixels);
            }
            proptest::prop_assert!(n <= pixels);
        }
    }
}
