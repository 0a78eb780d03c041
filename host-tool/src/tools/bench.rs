//! Benchmarks in virtual time: the host's own controller (enumeration,
//! scene load, `sendPatches` and `loadBalance`) driving
//! [`board_sim::VirtualChain`], whose boards cost what the calibrated model
//! says. Deterministic, so figures from one run compare exactly. Here the
//! virtual run and the scaling sweep; the ratio study is in
//! [`super::ratio`], the model's calibration in [`super::calibrate`].

use crate::control::{self, Credits, RenderJob, Schedule};
use crate::cost::CostModel;
use crate::link::Incoming;
use crate::scene::Scene;
use crate::transport::{LinkCounts, Steppable, Stepped, Transport};
use anyhow::{bail, Result};
use board_sim::{PixelModel, VirtualChain, VirtualConfig};
use protocol::{Message, NumberFormat};
use serde::Serialize;
use std::sync::Arc;
use std::time::Duration;

/// The RP2040's clock as the Pico runs it by default (and rp2040js counts it).
pub const RP2040_HZ: u32 = 125_000_000;

/// One virtual run's settings: the schedule any chain runs, and the
/// modelled chain.
#[derive(Debug, Clone)]
pub struct VirtualSettings {
    pub nodes: usize,
    pub baud: u32,
    pub schedule: Schedule,
    pub number: NumberFormat,
    pub cpu_hz: u32,
    pub poll_cycles: u64,
    pub frame_cycles: u64,
    pub byte_cycles: u64,
    /// The firmware's own cycles a pixel, besides the pixel's cost.
    pub pixel_cycles: u64,
    /// How long the host takes to answer a result (0: at once).
    pub host_latency: Duration,
    /// Each byte on every link is hit with this probability (`noise:P`).
    pub noise: f64,
    /// Links garbled for a while (`burst:A-B@T+D`), from the render's start.
    pub bursts: Vec<board_sim::Fault>,
    /// Core 1 traces while core 0 routes, as the Pico image does; false
    /// models the image before it, one core doing both.
    pub second_core: bool,
}

impl Default for VirtualSettings {
    fn default() -> Self {
        VirtualSettings {
            nodes: 1,
            baud: 1_000_000,
            schedule: Schedule::default(),
            number: NumberFormat::F32,
            cpu_hz: RP2040_HZ,
            // What the Pico image spends besides pixels: a poll of its four
            // links, routing a frame, each byte moved with its interrupt,
            // COBS and CRC, and its loop's own cycles a pixel. Fitted to the
            // emulated Pico chain (`raychain bench chain`, docs/emulation.md):
            // twenty-three renders of four scenes on 1 to 32 boards, rms
            // 1.9%, each within 4.3%. A busy node polls for whole frames, so
            // a poll's cost and a frame's are told apart only roughly, and
            // the fit is chaotic (a schedule flips with the costs); by
            // rp2040js's profile, the eight boards of one render spend 176
            // cycles besides pixels for each byte they move, frames included.
            poll_cycles: 500,
            frame_cycles: 5_000,
            byte_cycles: 100,
            pixel_cycles: 300,
            host_latency: Duration::ZERO,
            noise: 0.0,
            bursts: Vec::new(),
            second_core: true,
        }
    }
}

/// What one virtual run measured.
#[derive(Debug, Clone)]
pub struct VirtualRun {
    /// The picture, RGB888 row by row.
    pub rgb: Vec<u8>,
    pub nodes: usize,
    /// The rate of the nodes' clock, which their results' times count.
    pub tick_hz: u32,
    /// From the first request to the last pixel, in virtual seconds.
    pub virtual_s: f64,
    pub pixels: u64,
    pub patches: usize,
    /// Bytes the host received during the render, all framing included.
    pub return_bytes: u64,
    /// Of which pixel data.
    pub payload_bytes: u64,
    /// Bytes of the frames that carried the pixels, all framing included.
    pub pixel_frame_bytes: u64,
    /// Busy share of each node: cycles computing over the render's span.
    pub busy: Vec<f64>,
    pub records: Vec<control::PatchRecord>,
    /// What faults (noise) the render met and what they cost.
    pub faults: control::FaultFigures,
}

/// A scene's cost on the modelled board, pixel by pixel.
#[derive(Clone)]
pub struct SceneCost {
    pub model: PixelModel,
    /// Cycles of the whole image.
    pub cycles: u64,
}

/// Prices every pixel of `scene` in `s.number` with the calibrated model.
pub fn scene_cost(scene: &Scene, s: &VirtualSettings) -> Result<SceneCost> {
    price_pixels(scene, s.number, s.cpu_hz)
}

/// Every pixel of `scene` in `number`, priced by the calibrated model of an
/// RP2040 at `cpu_hz`: what a simulated board stands for.
pub fn price_pixels(scene: &Scene, number: NumberFormat, cpu_hz: u32) -> Result<SceneCost> {
    let world = scene.world(number)?;
    let width = world.width as usize;
    // The model counts what it was fitted to: an RP2040's cycles.
    let map: Vec<u64> = CostModel::calibrated()?.pixel_cost(&world)?;
    let cycles = map.iter().sum();
    let map = Arc::new(map);
    Ok(SceneCost {
        model: PixelModel {
            cycles: Arc::new(move |x, y| map.get(y as usize * width + x as usize).copied().unwrap_or(0)),
            cpu_hz,
        },
        cycles,
    })
}

/// Renders `scene` on a virtual chain whose boards cost `cost` (from
/// [`scene_cost`]), driven by the host's own enumeration, scene load and
/// render over a [`Stepped`] transport.
pub fn run_virtual(scene: &Scene, s: &VirtualSettings, cost: &SceneCost) -> Result<VirtualRun> {
    let world = scene.world(s.number)?;
    let config = VirtualConfig {
        nodes: s.nodes,
        baud: s.baud,
        pixel: cost.model.clone(),
        poll_cycles: s.poll_cycles,
        frame_cycles: s.frame_cycles,
        byte_cycles: s.byte_cycles,
        pixel_cycles: s.pixel_cycles,
        neighbour_timeout_ms: 50,
        noise: s.noise,
        second_core: s.second_core,
    };
    let mut host = Stepped::new(
        VirtualLink {
            chain: VirtualChain::new(config),
            latency_ns: 0,
        },
        s.bursts.clone(),
    );
    // Generous: a slow host (see `host_latency`) must not look like a
    // failure. On noisy links what is lost is found as on the Pico chain.
    let noisy = s.noise > 0.0 || !s.bursts.is_empty();
    let timing = if noisy {
        crate::rp2040::TIMING
    } else {
        control::LinkTiming {
            heartbeat: Duration::from_millis(100),
            timeout: Duration::from_secs(10).max(s.host_latency * 3),
        }
    };
    host.keep_alive(timing.heartbeat);
    let infos = control::enumerate(
        &mut host,
        timing,
        s.schedule.credits.asked_slots(s.schedule.slots),
        Duration::from_secs(5),
    )?;
    if infos.len() != s.nodes {
        bail!("the virtual chain counted {} of {} nodes", infos.len(), s.nodes);
    }
    let bytes = control::world_bytes(&world)?;
    let job = 1;
    control::load_scene(
        &mut host,
        s.nodes,
        job,
        &bytes,
        s.schedule.encoding,
        Duration::from_secs(30),
    )?;
    let render_job = RenderJob {
        job,
        world: &world,
        schedule: &s.schedule,
        baud: s.baud,
        timing,
        // Without noise nothing is lost in virtual time: no audits, and
        // silence for a virtual minute is a bug.
        patch_deadline: if noisy { timing.timeout * 2 } else { Duration::MAX },
        stall_timeout: Duration::from_secs(60) + s.host_latency * 2,
    };
    host.chain.latency_ns = s.host_latency.as_nanos() as u64;
    let up_before = host.counts().bytes_rx;
    host.arm();
    let outcome = control::render(&mut host, &infos, &render_job, |_, _, _| {})?;
    // Without noise nothing corrupts bytes in virtual time: a dropped frame is a bug.
    let dropped = host.frames_dropped();
    if dropped > 0 && !noisy {
        bail!("{dropped} frame(s) reached the host damaged in virtual time");
    }
    // A run the host finished alone measures nothing about the chain.
    if outcome.faults.rendered_by_host > 0 {
        bail!(
            "the virtual chain lost nodes {:?} and the host rendered {} patch(es) itself: \
             at this noise the links cannot carry the render without retransmission",
            outcome.faults.lost,
            outcome.faults.rendered_by_host
        );
    }
    let span = outcome.wall.as_secs_f64();
    // Ticks as the nodes count them (a Pico's timer), not cycles.
    let tick_hz = infos.first().map_or(s.cpu_hz, |n| n.tick_hz);
    let records = outcome.records;
    let busy = infos
        .iter()
        .map(|n| {
            let hz = n.tick_hz.max(1) as f64;
            // A fold from 0.0: an empty f64 sum is -0.0, printed "-0.000".
            let ticks = records
                .iter()
                .filter(|r| r.node == Some(n.id))
                .fold(0.0, |sum, r| sum + r.ticks as f64);
            ticks / hz / span
        })
        .collect();
    Ok(VirtualRun {
        nodes: s.nodes,
        tick_hz,
        virtual_s: span,
        pixels: records.iter().map(|r| r.pixels as u64).sum(),
        patches: records.len(),
        return_bytes: host.counts().bytes_rx - up_before,
        payload_bytes: records.iter().map(|r| r.data_bytes as u64).sum(),
        pixel_frame_bytes: records.iter().map(|r| r.frame_bytes as u64).sum(),
        busy,
        rgb: outcome.rgb,
        records,
        faults: control::FaultFigures {
            frames_dropped: dropped,
            ..outcome.faults
        },
    })
}

/// The virtual chain as the host's transport sees it.
pub struct VirtualLink {
    pub chain: VirtualChain,
    /// How long the host takes to answer (see [`VirtualSettings::host_latency`]).
    pub latency_ns: u64,
}

impl Steppable for VirtualLink {
    fn send(&mut self, msg: &Message) -> Result<()> {
        self.chain.send_after(msg, self.latency_ns);
        Ok(())
    }

    fn recv(&mut self, until_ns: u64) -> Option<Incoming> {
        self.chain.recv(until_ns).map(Incoming::Message)
    }

    fn advance_to(&mut self, t_ns: u64) {
        self.chain.advance_to(t_ns);
    }

    fn now_ns(&self) -> u64 {
        self.chain.now_ns()
    }

    fn garble(&mut self, a: usize, b: usize, until_ns: u64) -> bool {
        self.chain.garble(a, b, until_ns)
    }

    fn counts(&self) -> LinkCounts {
        let c = self.chain.counters();
        LinkCounts {
            bytes_tx: 0,
            bytes_rx: c.host_bytes_up,
            frames_dropped: c.host_frames_dropped,
            ..LinkCounts::default()
        }
    }
}

/// One run of a scaling sweep, as the JSON has it.
#[derive(Debug, Clone, Serialize)]
pub struct ScalingPoint {
    pub nodes: usize,
    pub virtual_s: f64,
    pub speedup: f64,
    pub efficiency: f64,
    pub buffered: bool,
    pub slots: u8,
    /// How the credits were given: a number of shared slots, or "round-trip".
    pub slot_policy: String,
    pub patch: u8,
    pub encoding: String,
    /// Return-link bytes per pixel, all framing included.
    pub bytes_per_pixel: f64,
    /// What framing and headers add to the pixel payload: the frames that
    /// carried pixels over the pixels they carried, less one.
    pub overhead: f64,
    /// The speedup the return link allows: one node's time over the link
    /// time of the picture in the lossless default code at whole 16×16
    /// patches (the least framing), the same for every run of a scene, so
    /// that a run cannot raise its own bound by sending more bytes.
    pub link_bound: f64,
    /// The speedup as a share of what the chain could reach: min(N, link bound).
    pub of_bound: f64,
    pub least_busy: f64,
    /// What the faults of a noisy run cost (all zero without).
    pub faults: control::FaultFigures,
    /// On noisy links: the same chain's time without faults, and whether
    /// its picture is the noisy run's, byte for byte.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault_free: Option<FaultFree>,
}

/// A noisy run's fault-free twin.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FaultFree {
    pub virtual_s: f64,
    /// The noisy run's time over this one's.
    pub cost: f64,
    pub same_picture: bool,
}

/// The schedule the link bound is measured at: whole 16×16 patches in the
/// lossless default code, none cut, the paper's credits.
pub fn least_link_schedule() -> Schedule {
    Schedule {
        patch: protocol::FRAME_PATCH_EDGE,
        encoding: protocol::PixelEncoding::Qoi,
        split_costly: false,
        shrink_tail: false,
        ..Schedule::paper()
    }
}

/// One scene swept over chain sizes: priced once, and rendered once on one
/// node with the base settings, the run every speedup is taken over.
pub struct Sweep<'a> {
    pub scene: &'a Scene,
    pub base: &'a VirtualSettings,
    /// The chain sizes.
    pub nodes: &'a [usize],
    pub cost: SceneCost,
    pub one: VirtualRun,
}

impl<'a> Sweep<'a> {
    pub fn new(scene: &'a Scene, base: &'a VirtualSettings, nodes: &'a [usize]) -> Result<Self> {
        let cost = scene_cost(scene, base)?;
        let one = run_virtual(
            scene,
            &VirtualSettings {
                nodes: 1,
                ..base.clone()
            },
            &cost,
        )?;
        Ok(Sweep {
            scene,
            base,
            nodes,
            cost,
            one,
        })
    }

    /// A run of the same scene at the same prices with other settings.
    pub fn run(&self, s: &VirtualSettings) -> Result<VirtualRun> {
        run_virtual(self.scene, s, &self.cost)
    }

    /// Bytes the picture takes coming back at whole 16×16 patches in QOI,
    /// each result's frame included: the least the link must carry. Not
    /// the run's other frames: a lone board's acknowledgements and
    /// heartbeats are the link's, not the picture's, and counting them
    /// would lower the bound a schedule is measured against.
    fn least_link_bytes(&self) -> Result<f64> {
        let s = VirtualSettings {
            nodes: 1,
            schedule: least_link_schedule(),
            ..self.base.clone()
        };
        Ok(self.run(&s)?.pixel_frame_bytes as f64)
    }

    /// Speedups over one node, for each chain size, with the base schedule
    /// (and also without the throughput buffer when `unbuffered`: one shared
    /// slot a node).
    pub fn scaling(&self, unbuffered: bool, mut progress: impl FnMut(&ScalingPoint)) -> Result<Vec<ScalingPoint>> {
        let base = self.base;
        let t1 = self.one.virtual_s;
        let link_bound = t1 / (self.least_link_bytes()? * 10.0 / base.baud as f64);
        let mut series = vec![(true, base.schedule.clone())];
        if unbuffered {
            let schedule = Schedule {
                slots: 1,
                credits: Credits::Shared,
                ..base.schedule.clone()
            };
            series.push((false, schedule));
        }
        let mut out = Vec::new();
        for (buffered, schedule) in series {
            for &n in self.nodes {
                let s = VirtualSettings {
                    nodes: n,
                    schedule: schedule.clone(),
                    ..base.clone()
                };
                let r = self.run(&s)?;
                let speedup = t1 / r.virtual_s;
                let fault_free = if s.noise > 0.0 || !s.bursts.is_empty() {
                    let clean = self.run(&VirtualSettings {
                        noise: 0.0,
                        bursts: Vec::new(),
                        ..s.clone()
                    })?;
                    Some(FaultFree {
                        virtual_s: clean.virtual_s,
                        cost: r.virtual_s / clean.virtual_s,
                        same_picture: clean.rgb == r.rgb,
                    })
                } else {
                    None
                };
                let p = ScalingPoint {
                    nodes: n,
                    virtual_s: r.virtual_s,
                    speedup,
                    efficiency: speedup / n as f64,
                    buffered,
                    slots: schedule.slots,
                    slot_policy: match schedule.credits {
                        Credits::Shared => schedule.slots.to_string(),
                        Credits::RoundTrip => "round-trip".into(),
                        Credits::Paper => "paper".into(),
                    },
                    patch: schedule.patch,
                    encoding: format!("{:?}", schedule.encoding),
                    bytes_per_pixel: r.return_bytes as f64 / r.pixels.max(1) as f64,
                    overhead: r.pixel_frame_bytes as f64 / r.payload_bytes.max(1) as f64 - 1.0,
                    link_bound,
                    of_bound: speedup / link_bound.min(n as f64),
                    least_busy: r.busy.iter().copied().fold(f64::MAX, f64::min),
                    faults: r.faults.clone(),
                    fault_free,
                };
                progress(&p);
                out.push(p);
            }
        }
        Ok(out)
    }
}
