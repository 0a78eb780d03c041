//! Where a virtual render's time went: the host link's use over the span
//! and each stretch of the chain's work, beside what no schedule could
//! beat. `raychain bench timeline` prints it; the schedule's work on long
//! chains (docs/scaling.md, "Where it falls short") reads it.

use super::bench::VirtualRun;
use serde::Serialize;

/// One virtual run, taken apart.
#[derive(Debug, Clone, Serialize)]
pub struct Timeline {
    pub nodes: usize,
    /// From the first request to the last pixel, in virtual seconds.
    pub span_s: f64,
    /// Every node's compute spread evenly: no schedule is faster.
    pub compute_s: f64,
    /// This run's return bytes at the line rate: no schedule that sends
    /// them is faster.
    pub link_s: f64,
    /// The measured patches handed out costliest first to boards whose
    /// links take no time: what the schedule's order alone allows.
    pub free_links_s: f64,
    pub bucket_s: f64,
    /// Share of the host link's line rate carrying results, bucket by bucket.
    pub link_use: Vec<f64>,
    pub groups: Vec<NodeGroup>,
}

/// A stretch of neighbouring nodes.
#[derive(Debug, Clone, Serialize)]
pub struct NodeGroup {
    /// The first and last node of the stretch.
    pub from: u16,
    pub to: u16,
    pub patches: usize,
    /// Mean share of the span its nodes computed.
    pub busy: f64,
    /// Mean share of the span its nodes waited for a patch to come.
    pub idle: f64,
    /// Mean share of the span its nodes spent, patch under way, routing
    /// others' frames or waiting for room to queue the result.
    pub held: f64,
    /// When the host had the stretch's first and last result, if any.
    pub first_s: Option<f64>,
    pub last_s: Option<f64>,
}

/// Takes `run` apart into `groups` stretches of the chain and buckets of
/// `bucket_s`; `baud` is the links' rate.
pub fn timeline(run: &VirtualRun, baud: u32, bucket_s: f64, groups: usize) -> Timeline {
    let tick_hz = run.tick_hz.max(1) as f64;
    let n = run.nodes.max(1);
    let span = run.virtual_s.max(f64::MIN_POSITIVE);
    let byte_s = 10.0 / baud.max(1) as f64;
    let buckets = (span / bucket_s).ceil().max(1.0) as usize;
    let mut link_use = vec![0.0; buckets];
    for r in &run.records {
        let at = ((r.received.as_secs_f64() / bucket_s) as usize).min(buckets - 1);
        link_use[at] += r.frame_bytes as f64 * byte_s / bucket_s;
    }
    let mut ticks: Vec<f64> = run.records.iter().map(|r| r.ticks as f64 / tick_hz).collect();
    ticks.sort_by(|a, b| b.total_cmp(a));
    let mut boards = vec![0.0f64; n];
    for t in &ticks {
        if let Some(least) = boards.iter_mut().min_by(|a, b| a.total_cmp(b)) {
            *least += t;
        }
    }
    let groups = groups.clamp(1, n);
    let groups = (0..groups)
        .map(|g| {
            let (from, to) = (n * g / groups, n * (g + 1) / groups);
            let mine: Vec<_> = run
                .records
                .iter()
                .filter(|r| r.node.is_some_and(|m| (from..to).contains(&(m as usize))))
                .collect();
            let share = |f: fn(&crate::control::PatchRecord) -> u32| {
                mine.iter().map(|r| f(r) as f64).sum::<f64>() / tick_hz / span / (to - from) as f64
            };
            let received = mine.iter().map(|r| r.received.as_secs_f64());
            NodeGroup {
                from: from as u16,
                to: (to - 1) as u16,
                patches: mine.len(),
                busy: share(|r| r.ticks),
                idle: share(|r| r.idle),
                held: share(|r| r.elapsed.saturating_sub(r.ticks)),
                first_s: received.clone().reduce(f64::min),
                last_s: received.reduce(f64::max),
            }
        })
        .collect();
    Timeline {
        nodes: n,
        span_s: run.virtual_s,
        compute_s: ticks.iter().sum::<f64>() / n as f64,
        link_s: run.return_bytes as f64 * byte_s,
        free_links_s: boards.iter().copied().fold(0.0, f64::max),
        bucket_s,
        link_use,
        groups,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::PatchRecord;
    use std::time::Duration;

    fn record(node: u16, ticks: u32, idle: u32, frame_bytes: u32, received_ms: u64) -> PatchRecord {
        PatchRecord {
            patch: 0,
            node: Some(node),
            pixels: 1,
            idle,
            elapsed: ticks,
            ticks,
            data_bytes: frame_bytes,
            frame_bytes,
            received: Duration::from_millis(received_ms),
        }
    }

    fn run(nodes: usize, virtual_s: f64, records: Vec<PatchRecord>) -> VirtualRun {
        VirtualRun {
            rgb: Vec::new(),
            nodes,
            tick_hz: 1000,
            virtual_s,
            pixels: records.len() as u64,
            patches: records.len(),
            return_bytes: records.iter().map(|r| r.frame_bytes as u64).sum(),
            payload_bytes: 0,
            pixel_frame_bytes: 0,
            busy: vec![0.0; nodes],
            records,
            faults: Default::default(),
        }
    }

    #[test]
    fn the_link_use_counts_each_result_in_the_bucket_it_arrived_in() {
        // 1000 ticks a second; 1 000 baud is 100 bytes a second.
        let r = run(
            2,
            0.4,
            vec![
                record(0, 100, 0, 10, 50),
                record(1, 200, 50, 20, 150),
                record(1, 100, 0, 5, 399),
            ],
        );
        let t = timeline(&r, 1000, 0.1, 2);
        assert_eq!(t.link_use.len(), 4);
        let expect = [1.0, 2.0, 0.0, 0.5];
        for (got, want) in t.link_use.iter().zip(expect) {
            assert!((got - want).abs() < 1e-9, "{:?}", t.link_use);
        }
        assert!((t.link_s - 0.35).abs() < 1e-9);
        assert!((t.compute_s - 0.2).abs() < 1e-9);
        // Costliest first on two free boards: 0.2 on one, 0.1 + 0.1 on the other.
        assert!((t.free_links_s - 0.2).abs() < 1e-9);
        let (a, b) = (&t.groups[0], &t.groups[1]);
        assert_eq!((a.from, a.to, a.patches, b.from, b.to, b.patches), (0, 0, 1, 1, 1, 2));
        assert!((a.busy - 0.25).abs() < 1e-9 && (b.busy - 0.75).abs() < 1e-9);
        assert!((b.idle - 0.125).abs() < 1e-9 && a.idle == 0.0);
        assert!(a.held == 0.0 && b.held == 0.0, "elapsed is ticks here");
        assert_eq!((b.first_s, b.last_s), (Some(0.15), Some(0.399)));
    }

    #[test]
    fn a_stretch_that_got_no_work_says_so() {
        let mut slow = record(0, 100, 0, 10, 100);
        slow.elapsed = 150;
        let r = run(4, 0.2, vec![slow]);
        let t = timeline(&r, 1000, 0.05, 8);
        assert_eq!(t.groups.len(), 4, "no more stretches than nodes");
        assert_eq!((t.groups[3].patches, t.groups[3].first_s), (0, None));
        assert_eq!(t.groups[3].busy, 0.0);
        // 50 ticks of 1000 a second between its first pixel and its result, not computing.
        assert!((t.groups[0].held - 0.25).abs() < 1e-9, "{:?}", t.groups[0]);
    }
}
