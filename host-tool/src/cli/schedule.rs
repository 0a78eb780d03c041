//! The schedule flags `render` and the benchmarks share: none are needed,
//! each overrides one choice of the default (or of `--paper`).

use clap::Args;
use host_tool::control::{Credits, Order, Schedule};
use protocol::PixelEncoding;

#[derive(Args)]
pub struct ScheduleArgs {
    /// The paper's scheme: 8x8 patches, 2 credits a node shared, RGB888,
    /// nothing cut; the flags below override it.
    #[arg(long)]
    paper: bool,
    /// Patch edge in pixels (1 to 32; over 16, a detailed patch no frame
    /// holds is quartered, before the render by the host's estimate, or
    /// when the node finds it too big).
    #[arg(long, value_parser = super::patch_edge())]
    patch: Option<u8>,
    /// Patches each node holds at once (1 to 32), its credits shared: 2 is
    /// the paper's throughput buffer.
    #[arg(long, conflicts_with = "no_buffer")]
    slots: Option<u8>,
    /// No throughput buffer: one shared slot a node, the paper's slower variant.
    #[arg(long)]
    no_buffer: bool,
    /// shared: one credit per slot, to whoever has room; round-trip:
    /// credits per node sized to its round trip at the baud rate, requests
    /// addressed; paper: 2n requests, one for each node but the last and
    /// the rest at the last.
    #[arg(long, value_enum)]
    credits: Option<CreditMode>,
    /// How pixels come back: qoi (the default) and rgb888 are exact, qoi
    /// in a third of the bytes or less; rgb565 and rgb565-rle take fewer
    /// link bytes than rgb888 and drop the low colour bits.
    #[arg(long, value_enum)]
    encoding: Option<Encoding>,
    /// The order patches go out in.
    #[arg(long, value_enum)]
    order: Option<Order>,
    /// Seed of the random patch order.
    #[arg(long)]
    seed: Option<u64>,
    /// Cut patches the host estimates costly into smaller ones first.
    #[arg(long, conflicts_with = "no_split")]
    split_costly: bool,
    /// Cut no patch, whatever it costs.
    #[arg(long)]
    no_split: bool,
    /// Cut the last patches smaller, so no node holds up the end.
    #[arg(long)]
    shrink_tail: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum CreditMode {
    Shared,
    RoundTrip,
    Paper,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Encoding {
    Rgb888,
    Rgb565,
    Rgb565Rle,
    /// RGB888, losslessly coded by QOI's operations per patch.
    Qoi,
}

impl ScheduleArgs {
    /// The default schedule, or the paper's, with the flags given applied.
    pub fn schedule(&self) -> Schedule {
        let mut s = if self.paper {
            Schedule::paper()
        } else {
            Schedule::default()
        };
        if let Some(p) = self.patch {
            s.patch = p;
        }
        // A number of slots is the shared scheme's, unless told otherwise.
        if let Some(k) = self.slots.or(self.no_buffer.then_some(1)) {
            s.slots = k;
            s.credits = Credits::Shared;
        }
        if let Some(c) = self.credits {
            s.credits = match c {
                CreditMode::Shared => Credits::Shared,
                CreditMode::RoundTrip => Credits::RoundTrip,
                CreditMode::Paper => Credits::Paper,
            };
            // Shared credits without a number are the paper's two a node,
            // not the 32 a round-trip schedule asks for.
            if c == CreditMode::Shared && self.slots.is_none() && !self.no_buffer && !self.paper {
                s.slots = 2;
            }
        }
        if let Some(e) = self.encoding {
            s.encoding = match e {
                Encoding::Rgb888 => PixelEncoding::Rgb888,
                Encoding::Rgb565 => PixelEncoding::Rgb565,
                Encoding::Rgb565Rle => PixelEncoding::Rgb565Rle,
                Encoding::Qoi => PixelEncoding::Qoi,
            };
        }
        if let Some(o) = self.order {
            s.order = o;
        }
        if let Some(seed) = self.seed {
            s.seed = seed;
        }
        if self.split_costly {
            s.split_costly = true;
        }
        if self.no_split {
            s.split_costly = false;
        }
        s.shrink_tail |= self.shrink_tail;
        s
    }
}
