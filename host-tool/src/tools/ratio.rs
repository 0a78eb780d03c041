//! The paper's speed law for the unbuffered chain, (N+1)/2, checked in
//! virtual time: the host's replies are delayed until a patch's compute
//! time stands in a given ratio to the wait for the next request.

use super::bench::{Sweep, VirtualRun, VirtualSettings};
use crate::control::{Credits, PatchRecord, Schedule};
use anyhow::Result;
use serde::Serialize;
use std::time::Duration;

/// One unbuffered run of the ratio study.
#[derive(Debug, Clone, Serialize)]
pub struct RatioPoint {
    /// The host's reply latency.
    pub latency_ms: f64,
    pub nodes: usize,
    /// Steady speed ([`steady_rate`]) over one buffered node's.
    pub speedup: f64,
    /// The paper's unbuffered law, (N+1)/2, and how far the run is from it.
    pub paper: f64,
    pub deviation: f64,
    /// A patch's compute time over the round trip for its next request:
    /// mean patch ticks over the mean gap before a node's next patch.
    pub compute_over_round_trip: f64,
    /// The mechanism's prediction, 1 + (N-1)·r/(1+r): the last node never
    /// waits, the others wait one round trip a patch.
    pub model: f64,
}

/// Pixels a second between the return of the first and the last tenth of
/// the patches: the chain's speed once started and before its tail, as the
/// paper's speed law describes it.
pub fn steady_rate(run: &VirtualRun) -> f64 {
    let mut recs: Vec<&PatchRecord> = run.records.iter().collect();
    recs.sort_by_key(|r| r.received);
    let (a, b) = (recs.len() / 10, recs.len() * 9 / 10);
    if b <= a + 1 {
        return run.pixels as f64 / run.virtual_s;
    }
    let pixels: u64 = recs[a + 1..=b].iter().map(|r| r.pixels as u64).sum();
    pixels as f64 / (recs[b].received - recs[a].received).as_secs_f64()
}

/// Mean compute time of a patch over the mean wait for the next one, over
/// the nodes before the last (which hold one patch, so that wait is the
/// whole round trip); infinite with no such node.
pub fn compute_over_round_trip(run: &VirtualRun, hz: f64) -> f64 {
    let (mut compute, mut gaps, mut n_gaps, mut patches) = (0.0, 0.0, 0usize, 0usize);
    for node in 0..run.busy.len().saturating_sub(1) as u16 {
        let recs: Vec<&PatchRecord> = run.records.iter().filter(|p| p.node == Some(node)).collect();
        compute += recs.iter().map(|p| p.ticks as f64 / hz).sum::<f64>();
        patches += recs.len();
        for p in recs.iter().skip(1) {
            gaps += p.idle as f64 / hz;
            n_gaps += 1;
        }
    }
    if gaps <= 0.0 || patches == 0 {
        return f64::INFINITY;
    }
    (compute / patches as f64) / (gaps / n_gaps.max(1) as f64)
}

impl Sweep<'_> {
    /// The paper's unbuffered chain (one slot a node, 2n requests out, the
    /// surplus held by the last node), made to wait: for each chain size the
    /// host's reply latency is searched (bisection) until a patch's compute
    /// time is `target` times the wait for the next request (1: equal; one
    /// node is simply given a latency of a patch time over `target`). Speedup is steady speed over
    /// one buffered node's, against (N+1)/2.
    pub fn unbuffered_ratio(&self, target: f64, mut progress: impl FnMut(&RatioPoint)) -> Result<Vec<RatioPoint>> {
        let (base, one) = (self.base, &self.one);
        let patch_s = one.virtual_s / one.patches.max(1) as f64;
        let rate1 = one.pixels as f64 / one.virtual_s;
        let run = |n: usize, latency_s: f64| -> Result<(VirtualRun, f64)> {
            let s = VirtualSettings {
                nodes: n,
                schedule: Schedule {
                    slots: 1,
                    credits: Credits::Paper,
                    ..base.schedule.clone()
                },
                host_latency: Duration::from_secs_f64(latency_s),
                ..base.clone()
            };
            let r = self.run(&s)?;
            let ratio = compute_over_round_trip(&r, r.tick_hz as f64);
            Ok((r, ratio))
        };
        let mut out = Vec::new();
        for &n in self.nodes {
            let (lo, hi) = (0.0, 8.0 * patch_s);
            let latency = if n == 1 {
                patch_s / target
            } else {
                let (mut lo, mut hi) = (lo, hi);
                for _ in 0..14 {
                    let mid = (lo + hi) / 2.0;
                    if run(n, mid)?.1 > target {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                (lo + hi) / 2.0
            };
            let (r, ratio) = run(n, latency)?;
            let speedup = steady_rate(&r) / rate1;
            let paper = (n as f64 + 1.0) / 2.0;
            let e = ratio.min(1e9) / (1.0 + ratio.min(1e9));
            let model = 1.0 + (n as f64 - 1.0) * e;
            let p = RatioPoint {
                latency_ms: latency * 1e3,
                nodes: n,
                speedup,
                paper,
                deviation: speedup / paper - 1.0,
                compute_over_round_trip: ratio,
                model,
            };
            progress(&p);
            out.push(p);
        }
        Ok(out)
    }
}
