//! `clothcorr`: the one binary. Each subcommand group lives in its own module under `cmd/`.

use clap::{Parser, Subcommand};

mod cmd;

#[derive(Parser)]
#[command(name = "clothcorr", version, about = "Goal-conditioned cloth manipulation with point correspondences")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate: build scenes, run pick-and-place actions, benchmark the simulator.
    #[command(subcommand)]
    Sim(cmd::sim::SimCommand),
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Sim(c) => cmd::sim::run(c),
    }
}
