//! COBS (Cheshire and Baker, 1999), by runs: the `cobs` crate's encoder
//! and decoder move a byte a call through a state machine, which cost an
//! RP2040 more than the CRC; here each run up to a zero is copied whole.
//! The crate stays, as what these are checked against.

/// COBS-encodes the concatenation of `src` into `dst` without the trailing
/// delimiter, byte for byte as the COBS paper's encoder does: a block of
/// 254 non-zero bytes closes with code 0xFF and the next starts at once, so
/// data ending in a full block ends with an empty one (`0x01`), as the wire
/// always has (tests/frames.rs; the `cobs` crate stops after that block).
///
/// By runs: the crate's encoder moves a byte a call through a state
/// machine, which cost an RP2040 more than the CRC; here each run up to a
/// zero is copied whole.
pub fn encode(src: &[&[u8]], dst: &mut [u8]) -> Option<usize> {
    let total: usize = src.iter().map(|p| p.len()).sum();
    if dst.len() < total + total / 254 + 1 {
        return None;
    }
    // Where the open block's code goes, the next byte out, the block's length.
    let (mut code_at, mut n, mut block) = (0usize, 1usize, 0usize);
    for part in src {
        let mut rest: &[u8] = part;
        while !rest.is_empty() {
            let room = (254 - block).min(rest.len());
            let (run, zero) = match rest[..room].iter().position(|&b| b == 0) {
                Some(z) => (z, true),
                None => (room, false),
            };
            dst.get_mut(n..n + run)?.copy_from_slice(&rest[..run]);
            (n, block) = (n + run, block + run);
            rest = &rest[run + zero as usize..];
            if zero || block == 254 {
                *dst.get_mut(code_at)? = (block + 1) as u8;
                (code_at, n, block) = (n, n + 1, 0);
            }
        }
    }
    *dst.get_mut(code_at)? = (block + 1) as u8;
    Some(n)
}

/// Decodes COBS in place; returns the decoded length, or `None` if broken.
/// `buf` holds no zero: the decoder stops each frame at its delimiter.
/// Block by block, for the reason [`encode`] gives.
pub fn decode_in_place(buf: &mut [u8]) -> Option<usize> {
    let len = buf.len();
    if len == 0 {
        return None;
    }
    let (mut read, mut written) = (0usize, 0usize);
    while read < len {
        let code = buf[read] as usize;
        let end = read + code;
        if code == 0 || end > len {
            return None;
        }
        // The block's bytes move down over its code (and earlier codes).
        buf.copy_within(read + 1..end, written);
        written += code - 1;
        read = end;
        if code != 0xFF && read < len {
            buf[written] = 0;
            written += 1;
        }
    }
    Some(written)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use proptest::strategy::Strategy;

    proptest::proptest! {
        /// Runs of non-zero bytes between zeros, many of them a block long
        /// or one off, where COBS encoders can differ, given in parts.
        #[test]
        fn cobs_roundtrips(runs in proptest::collection::vec(proptest::prop_oneof![
            0usize..600,
            (1isize..=3, -1isize..=1).prop_map(|(k, d)| (k * 254 + d) as usize),
        ], 1..4), zero_last in proptest::bool::ANY, cuts in proptest::collection::vec(0usize..1200, 0..3)) {
            let mut data = std::vec::Vec::new();
            for (i, &run) in runs.iter().enumerate() {
                if i > 0 {
                    data.push(0);
                }
                data.extend((0..run).map(|j| (j % 255 + 1) as u8));
            }
            if zero_last || data.is_empty() {
                data.push(0);
            }
            let mut enc = std::vec![0u8; data.len() + data.len() / 254 + 2];
            // The data in parts, cut anywhere, as a frame's payload,
            // trailer and CRC come.
            let mut cuts: std::vec::Vec<usize> = cuts.iter().map(|&c| c.min(data.len())).collect();
            cuts.sort();
            let mut parts = std::vec::Vec::new();
            let mut from = 0;
            for &c in cuts.iter().chain([data.len()].iter()) {
                parts.push(&data[from..c]);
                from = c;
            }
            let n = encode(&parts, &mut enc).unwrap();
            proptest::prop_assert!(!enc[..n].contains(&0));
            proptest::prop_assert_eq!(&enc[..n], &paper_encode(&data)[..]);
            let n = decode_in_place(&mut enc[..n]).unwrap();
            proptest::prop_assert_eq!(&enc[..n], &data[..]);
        }

        /// Whatever comes between delimiters, sound or not, decodes as the
        /// `cobs` crate decodes it.
        #[test]
        fn cobs_decodes_as_the_crate_does(bytes in proptest::collection::vec(1u8..=255, 0..800)) {
            let mut ours = bytes.clone();
            let mut crate_s = bytes.clone();
            let n = decode_in_place(&mut ours);
            let m = cobs::decode_in_place(&mut crate_s).ok();
            proptest::prop_assert_eq!(n, m);
            if let Some(n) = n {
                proptest::prop_assert_eq!(&ours[..n], &crate_s[..n]);
            }
        }
    }

    /// The COBS paper's encoder (Cheshire and Baker, 1999), as the framing
    /// used before the crate: the reference for byte-identical frames.
    fn paper_encode(src: &[u8]) -> std::vec::Vec<u8> {
        let mut out = std::vec![0u8];
        let mut code_at = 0;
        for &b in src {
            if b != 0 {
                out.push(b);
            }
            if b == 0 || out.len() - code_at == 0xFF {
                out[code_at] = (out.len() - code_at) as u8;
                code_at = out.len();
                out.push(0);
            }
        }
        out[code_at] = (out.len() - code_at) as u8;
        out
    }
}
