//! The raychain wire, shared by the firmware and the host the way an
//! "icd" crate is shared in postcard-rpc: this is the only place the wire is
//! defined.
//!
//! A link carries frames. A frame is `COBS(postcard(Message) ++ trailer ++
//! CRC-32C)` followed by a single `0x00`; the trailer is the link layer's
//! ([`arq`]: sequence numbers, acknowledgements, repeats). Every buffer is fixed in size, so the crate
//! is `no_std` without `alloc` and decoding never allocates or panics.
#![no_std]
#![forbid(unsafe_code)]
#[cfg(feature = "std")]
extern crate std;

pub mod arq;
mod cobs;
pub mod frame;
pub mod message;
pub mod pixels;
pub mod ring;
pub mod world;

pub use arq::{Arq, ArqStats, Heard, Passing};
#[cfg(feature = "std")]
pub use arq::{HostEnd, HOST_QUEUE};
pub use frame::{
    checksum, encode, encode_payload, frame_len_bound, pixels_frame_bound, serialize, Decoder, DecoderStats,
    DropReason, EncodeError, Event, Trailer, MAX_FRAME, MAX_PAYLOAD, MAX_REPLY_PAYLOAD, PIXELS_HEADER_MAX, REPLY_ROOM,
};
pub use message::*;
pub use world::*;
