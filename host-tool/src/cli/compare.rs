//! `raychain compare`: a picture judged against a reference.

use super::write_json;
use anyhow::{bail, Result};
use clap::Args;
use host_tool::out;
use std::path::PathBuf;

#[derive(Args)]
pub struct CompareArgs {
    /// The reference picture.
    reference: PathBuf,
    /// The picture to judge.
    other: PathBuf,
    /// Also write the figures as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

pub fn run(args: CompareArgs) -> Result<()> {
    super::Outputs::new()
        .json(args.json.as_deref(), "--json")
        .reads([args.reference.as_path(), args.other.as_path()], "the picture")
        .check()?;
    let (w1, h1, a) = host_tool::output::read_png(&args.reference)?;
    let (w2, h2, b) = host_tool::output::read_png(&args.other)?;
    if (w1, h1) != (w2, h2) {
        bail!(
            "{} is {w1}x{h1} but {} is {w2}x{h2}",
            args.reference.display(),
            args.other.display()
        );
    }
    let (ia, ib) = (
        host_tool::quality::ids_path(&args.reference),
        host_tool::quality::ids_path(&args.other),
    );
    let ids = match (ia.exists(), ib.exists()) {
        (true, true) => Some((
            host_tool::output::read_gray_png(&ia)?,
            host_tool::output::read_gray_png(&ib)?,
        )),
        _ => None,
    };
    let c =
        host_tool::quality::compare_with_flip(&a, &b, w1, h1, ids.as_ref().map(|(x, y)| (x.as_slice(), y.as_slice())))?;
    out!(
        "PSNR {:.2} dB, max abs {}, mean abs {:.4}, {:.3}% of pixels off by more than 2",
        c.psnr_db,
        c.max_abs,
        c.mean_abs,
        c.off_by_more_than_2 * 100.0
    );
    out!(
        "FLIP mean {:.6}, 99th percentile {:.6}",
        c.flip_mean.unwrap_or(0.0),
        c.flip_p99.unwrap_or(0.0)
    );
    match c.wrong_object {
        Some(w) => out!("{:.3}% of pixels see another object first", w * 100.0),
        None => out!("wrong object: unknown (render both with --object-ids)"),
    }
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&c)?)?;
    }
    Ok(())
}
