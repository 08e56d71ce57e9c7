//! The `rcs` command line.

use clap::Parser;
use std::process::ExitCode;

mod bench;
mod bench_record;
mod check;
mod flow;
mod flow_ae;
mod imo;
mod log;
mod replay;
mod run;
mod stabilize;
mod synth;

/// Run, check and inspect RCS hierarchies; run vision algorithms on image sequences.
#[derive(Parser, Debug)]
#[command(name = "rcs", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Print the library version.
    Version,
    /// Run a hierarchy file, simulated (--sim) or in real time.
    Run(run::Args),
    /// Validate a hierarchy file.
    Check(check::Args),
    /// Measure the runtime (`rcs bench core --json`).
    Bench(bench::Args),
    /// Optical flow of an image sequence (timing, evaluation, .flo and picture output).
    Flow(flow::Args),
    /// Accuracy-efficiency curves of the flow methods (the paper's Figure 10).
    FlowAe(flow_ae::Args),
    /// Stabilize an image sequence (feature registration, path smoothing, warp).
    Stabilize(stabilize::Args),
    /// Independent-motion detection (Nelson) on an image sequence.
    Imo(imo::Args),
    /// Write synthetic sequences with ground truth.
    Synth(synth::Args),
    /// Inspect, check, recover and compare MCAP logs.
    Log(log::Args),
    /// Replay a log's sensor channels through a hierarchy (simulated executor).
    Replay(replay::Args),
}

fn main() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Version => {
            println!("rcs {}", env!("CARGO_PKG_VERSION"));
            Ok(ExitCode::SUCCESS)
        }
        Command::Run(args) => run::run(args),
        Command::Check(args) => check::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Flow(args) => flow::run(args),
        Command::FlowAe(args) => {
            flow_ae::run(args)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Stabilize(args) => stabilize::run(args),
        Command::Imo(args) => imo::run(args),
        Command::Synth(args) => synth::run(args),
        Command::Log(args) => log::run(args),
        Command::Replay(args) => replay::run(args),
    }
}
