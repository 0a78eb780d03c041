//! Faults to inject into a simulated chain, as written on the command line
//! (`--fault kill:K@T` and the rest).

use std::fmt;
use std::str::FromStr;

/// When a fault strikes: seconds after the render starts, or once this
/// share of all patches has come back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum When {
    Seconds(f64),
    Share(f64),
}

/// A fault to inject, as written on the command line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// `kill:K@T`: node K dies.
    Kill { node: usize, at: When },
    /// `cut:A-B@T`: the link between nodes A and B stops carrying bytes.
    Cut { a: usize, b: usize, at: When },
    /// `noise:P`: every byte on every link is flipped or lost with probability P.
    Noise { p: f64 },
    /// `stall:K@T+D`: node K freezes for D seconds.
    Stall { node: usize, at: When, secs: f64 },
    /// `reboot:K@T`: node K restarts, forgetting its id and its scene.
    Reboot { node: usize, at: When },
    /// `burst:A-B@T+D`: the link between nodes A and B garbles every byte
    /// for D seconds, both ways, then carries them again.
    Burst { a: usize, b: usize, at: When, secs: f64 },
}

/// The chance a byte is hit during a burst: every one.
pub const BURST_NOISE: f64 = 1.0;

/// The latest a fault may strike, and the longest it may last, in seconds
/// (a million: eleven days, beyond any render; a clock takes no more).
pub const MAX_FAULT_SECS: f64 = 1e6;

/// Seconds no later and no longer than [`MAX_FAULT_SECS`].
fn seconds(s: &str) -> Option<f64> {
    s.parse::<f64>().ok().filter(|v| (0.0..=MAX_FAULT_SECS).contains(v))
}

impl Fault {
    /// The highest node the fault names, if it names any.
    pub fn highest_node(&self) -> Option<usize> {
        match *self {
            Fault::Kill { node, .. } | Fault::Stall { node, .. } | Fault::Reboot { node, .. } => Some(node),
            Fault::Cut { b, .. } | Fault::Burst { b, .. } => Some(b),
            Fault::Noise { .. } => None,
        }
    }
}

impl fmt::Display for When {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            When::Seconds(s) => write!(f, "{s}"),
            When::Share(s) => write!(f, "{}%", s * 100.0),
        }
    }
}

impl FromStr for When {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!("bad time {s:?}: give seconds (1.5, at most {MAX_FAULT_SECS}) or a share of patches returned (40%)")
        };
        match s.strip_suffix('%') {
            Some(p) => p
                .parse::<f64>()
                .ok()
                .filter(|v| (0.0..=100.0).contains(v))
                .map(|v| When::Share(v / 100.0))
                .ok_or_else(bad),
            None => seconds(s).map(When::Seconds).ok_or_else(bad),
        }
    }
}

impl FromStr for Fault {
    type Err = String;
    fn from_str(spec: &str) -> Result<Self, String> {
        let node = |s: &str| {
            s.parse::<usize>()
                .map_err(|_| format!("bad node {s:?} in fault {spec:?}"))
        };
        let (kind, rest) = spec.split_once(':').ok_or_else(|| {
            format!("fault {spec:?}: expected kill:K@T, cut:A-B@T, noise:P, burst:A-B@T+D, stall:K@T+D or reboot:K@T")
        })?;
        fn at<'a>(spec: &str, s: &'a str) -> Result<(&'a str, &'a str), String> {
            s.split_once('@').ok_or_else(|| format!("fault {spec:?} needs @TIME"))
        }
        // T+D: a start and a duration in seconds.
        let span = |t: &str, form: &str| -> Result<(When, f64), String> {
            let (t, d) = t
                .split_once('+')
                .ok_or_else(|| format!("fault {spec:?}: expected {form}"))?;
            let secs = seconds(d)
                .ok_or_else(|| format!("fault {spec:?}: bad duration {d:?} (0 to {MAX_FAULT_SECS} seconds)"))?;
            Ok((t.parse()?, secs))
        };
        let neighbours = |ab: &str, form: &str| -> Result<(usize, usize), String> {
            let (a, b) = ab
                .split_once('-')
                .ok_or_else(|| format!("fault {spec:?}: expected {form}"))?;
            let (a, b) = (node(a)?, node(b)?);
            if a.abs_diff(b) != 1 {
                return Err(format!("fault {spec:?}: nodes {a} and {b} are not neighbours"));
            }
            Ok((a.min(b), a.max(b)))
        };
        match kind {
            "kill" => {
                let (k, t) = at(spec, rest)?;
                Ok(Fault::Kill {
                    node: node(k)?,
                    at: t.parse()?,
                })
            }
            "reboot" => {
                let (k, t) = at(spec, rest)?;
                Ok(Fault::Reboot {
                    node: node(k)?,
                    at: t.parse()?,
                })
            }
            "cut" => {
                let (ab, t) = at(spec, rest)?;
                let (a, b) = neighbours(ab, "cut:A-B@T")?;
                Ok(Fault::Cut { a, b, at: t.parse()? })
            }
            "burst" => {
                let (ab, t) = at(spec, rest)?;
                let (a, b) = neighbours(ab, "burst:A-B@T+D")?;
                let (at, secs) = span(t, "burst:A-B@T+D")?;
                Ok(Fault::Burst { a, b, at, secs })
            }
            "noise" => {
                let p: f64 = rest.parse().map_err(|_| format!("fault {spec:?}: bad probability"))?;
                if !(0.0..=1.0).contains(&p) {
                    return Err(format!("fault {spec:?}: probability must be 0 to 1"));
                }
                Ok(Fault::Noise { p })
            }
            "stall" => {
                let (k, t) = at(spec, rest)?;
                let (at, secs) = span(t, "stall:K@T+D")?;
                Ok(Fault::Stall {
                    node: node(k)?,
                    at,
                    secs,
                })
            }
            other => Err(format!("unknown fault kind {other:?} in {spec:?}")),
        }
    }
}
