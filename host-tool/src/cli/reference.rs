//! `raychain reference`: a scene traced on the host in f64, with no chain.

use super::{load_sized, parse_size};
use anyhow::Result;
use clap::Args;
use host_tool::out;
use host_tool::output::write_png;
use std::path::PathBuf;

#[derive(Args)]
pub struct ReferenceArgs {
    scene: PathBuf,
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u16, u16)>,
    /// Also write what each pixel's central ray hits first, as OUTPUT.ids.png.
    #[arg(long)]
    object_ids: bool,
}

pub fn run(args: ReferenceArgs) -> Result<()> {
    let mut outputs = super::Outputs::new().png(&args.output, "the output");
    if args.object_ids {
        outputs = outputs.png(&host_tool::quality::ids_path(&args.output), "the object ids");
    }
    outputs.reads([args.scene.as_path()], "the scene").check()?;
    let scene = load_sized(&args.scene, args.size)?;
    // The f32 world (placed as written, with its epsilons) traced in f64:
    // against it, a method's figures measure its arithmetic alone.
    let world = scene.world(protocol::NumberFormat::F32)?;
    let rgb = host_tool::quality::reference(&world)?;
    write_png(&args.output, world.width, world.height, &rgb)?;
    if args.object_ids {
        let ids = host_tool::quality::object_ids(&world, true)?;
        host_tool::output::write_gray_png(
            &host_tool::quality::ids_path(&args.output),
            world.width,
            world.height,
            &ids,
        )?;
    }
    out!("wrote the f64 reference {}", args.output.display());
    Ok(())
}
