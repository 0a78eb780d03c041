//! How a render is handed out: the patches, their order, the credits and
//! the pixel code. One type, which every chain (and the virtual one) runs.

use super::{Credits, Order};
use protocol::PixelEncoding;

#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// Edge of the square patches the image is first cut into (1 to 32;
    /// over 16, a patch whose pixels do not fit a frame goes out again as
    /// quarters).
    pub patch: u8,
    pub order: Order,
    /// Seed of the random order.
    pub seed: u64,
    /// Patches each node is asked to hold at once: 2 is the paper's
    /// throughput buffer, 1 none; more covers a long chain's round trip.
    pub slots: u8,
    pub credits: Credits,
    /// How the pixels come back.
    pub encoding: PixelEncoding,
    /// Cut patches that the host estimates costly, before the render.
    pub split_costly: bool,
    /// Cut the last patches smaller, so no node holds up the end.
    pub shrink_tail: bool,
}

impl Schedule {
    /// Refuses sizes the boards cannot take, naming the flag.
    pub fn check(&self) -> anyhow::Result<()> {
        use protocol::{MAX_PATCH_EDGE, MAX_SLOTS};
        if self.patch == 0 || self.patch > MAX_PATCH_EDGE {
            anyhow::bail!("--patch must be 1 to {MAX_PATCH_EDGE}, got {}", self.patch);
        }
        if self.slots == 0 || self.slots as usize > MAX_SLOTS {
            anyhow::bail!("--slots must be 1 to {MAX_SLOTS}, got {}", self.slots);
        }
        // A code of so many bytes a pixel, whatever the pixels: a patch it
        // cannot fit in a frame would be rendered only to come back TooBig.
        let per_pixel = match self.encoding {
            PixelEncoding::Rgb888 => Some((3, "rgb888")),
            PixelEncoding::Rgb565 => Some((2, "rgb565")),
            PixelEncoding::Rgb565Rle | PixelEncoding::Qoi => None,
        };
        if let Some((b, code)) = per_pixel {
            let edge = self.patch as usize;
            let room = protocol::MAX_PIXEL_BYTES;
            if edge * edge * b > room {
                let most = (1..=edge).take_while(|e| e * e * b <= room).last().unwrap_or(1);
                anyhow::bail!(
                    "--patch {edge} with --encoding {code}: a patch's {} bytes do not fit a frame's {room}; at most --patch {most}",
                    edge * edge * b
                );
            }
        }
        Ok(())
    }

    /// A line for tables and charts: what was chosen.
    pub fn summary(&self) -> String {
        let credits = match self.credits {
            Credits::Shared => format!("{} shared slot(s) a node", self.slots),
            Credits::RoundTrip => "round-trip credits".into(),
            Credits::Paper => "the paper's 2n requests".into(),
        };
        let mut s = format!("patch {}, {credits}, {:?}", self.patch, self.encoding);
        if self.split_costly {
            s += ", costly patches cut";
        }
        if self.shrink_tail {
            s += ", shrunk tail";
        }
        s
    }

    /// The paper's scheme: 8×8 patches in random order, 2 credits a node
    /// shared, RGB888.
    pub fn paper() -> Schedule {
        Schedule {
            patch: 8,
            order: Order::Random,
            seed: 0x5eed,
            slots: 2,
            credits: Credits::Shared,
            encoding: PixelEncoding::Rgb888,
            split_costly: false,
            shrink_tail: false,
        }
    }
}

/// The measured best (`raychain bench scaling`, docs/scaling.md): the
/// largest patches, costly ones cut as far as the link allows and sent
/// costliest first, credits per node sized to its round trip, QOI.
impl Default for Schedule {
    fn default() -> Self {
        Schedule {
            patch: protocol::FRAME_PATCH_EDGE,
            order: Order::Costliest,
            seed: 0x5eed,
            slots: protocol::MAX_SLOTS as u8,
            credits: Credits::RoundTrip,
            encoding: PixelEncoding::Qoi,
            split_costly: true,
            shrink_tail: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_patch_no_frame_holds_in_its_code_is_refused_naming_the_largest() {
        let with = |patch, encoding| Schedule {
            patch,
            encoding,
            ..Schedule::default()
        };
        assert!(with(32, PixelEncoding::Qoi).check().is_ok());
        assert!(with(16, PixelEncoding::Rgb888).check().is_ok());
        let e = with(17, PixelEncoding::Rgb888).check().unwrap_err().to_string();
        assert!(
            e.contains("--patch 17") && e.contains("rgb888") && e.contains("at most --patch 16"),
            "{e}"
        );
        let e = with(20, PixelEncoding::Rgb565).check().unwrap_err().to_string();
        assert!(e.contains("at most --patch 19"), "{e}");
        assert!(with(33, PixelEncoding::Qoi).check().is_err());
    }
}
