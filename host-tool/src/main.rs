//! `raychain`: render scenes on a chain of boards, real or simulated.
//!
//! This file lists the commands; each one's arguments and body are in a
//! module of `cli`.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "raychain",
    version,
    about = "The 1987 transputer ray tracer, on a chain of microcontrollers"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render a scene file to a PNG.
    Render(cli::render::RenderArgs),
    /// Count the chain and list its nodes.
    Scan(cli::chain::ChainArgs),
    /// Build the board firmware for every target and print its flash and RAM use.
    Sizes,
    /// Serve a simulated chain on a pseudo-terminal, to try the serial path:
    /// then `raychain render SCENE --port <printed path>` from another shell.
    Serve(cli::serve::ServeArgs),
    /// Render a scene on the host in f64, with no chain: the reference.
    Reference(cli::reference::ReferenceArgs),
    /// Compare a picture with a reference.
    Compare(cli::compare::CompareArgs),
    /// Chart accuracy (PSNR against f64) against cost (instructions per
    /// pixel under QEMU) for every method, scene and target.
    Chart(cli::chart::ChartArgs),
    /// Benchmarks in virtual time (deterministic): scaling with chain size.
    #[command(subcommand)]
    Bench(cli::bench::BenchCommand),
}

fn main() {
    let result = match Cli::parse().command {
        Command::Render(args) => cli::render::run(args),
        Command::Scan(args) => cli::scan::run(args),
        Command::Sizes => host_tool::sizes::print_table(),
        Command::Serve(args) => cli::serve::run(args),
        Command::Reference(args) => cli::reference::run(args),
        Command::Compare(args) => cli::compare::run(args),
        Command::Chart(args) => cli::chart::run(args),
        Command::Bench(command) => cli::bench::run(command),
    };
    if let Err(e) = result {
        eprintln!("raychain: {e:#}");
        std::process::exit(1);
    }
}
