//! `clothcorr`: the one binary. Each subcommand group lives in its own module under `cmd/`.

use clap::{CommandFactory, Parser, Subcommand};

mod cli_doc;
mod cmd;

// Large tensor temporaries otherwise cost an mmap and page faults each (ARCHITECTURE.md §5:
// a FlowNet training step 305 → 205 ms).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "clothcorr",
    version,
    about = "Goal-conditioned cloth manipulation with point correspondences"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate: build scenes, run pick-and-place actions, benchmark the simulator.
    #[command(subcommand)]
    Sim(cmd::sim::SimCommand),
    /// Observe a state file with the depth camera: depth image, visible particles, point cloud.
    Observe(cmd::vision::ObserveArgs),
    /// Render state files to a PNG (side by side) or an animated GIF.
    Render(cmd::vision::RenderArgs),
    /// Covered area of a state file (SoftGym's), with normalized coverage and improvement.
    Coverage(cmd::vision::CoverageArgs),
    /// Benchmark suites: list them, show one's cases, render them, find their nearest training
    /// goals.
    #[command(subcommand)]
    Suite(cmd::suite::SuiteCommand),
    /// Evaluate a policy on a suite: metrics table, PNG grid, JSON.
    Eval(cmd::eval::EvalArgs),
    /// One action for a cloth a real camera saw (PLY, .npy, depth image) and a goal, from a
    /// policy that needs no simulator state: pick and place per arm, JSON.
    Plan(cmd::plan::PlanArgs),
    /// Generate a training dataset of (observation, goal, action) samples in .npz shards.
    Gen(cmd::r#gen::GenArgs),
    /// Train FFAN's networks (3DFlowNet, 3DPickNet1/2) from `gen` data; resumable.
    #[command(subcommand)]
    Train(cmd::train::TrainCommand),
    /// The main job: the best policy on a few folding and smoothing cases, pictures in out/demo/.
    Demo(cmd::demo::DemoArgs),
    /// Policy presets and configurations: list them, show one resolved.
    #[command(subcommand)]
    Policy(cmd::policy::PolicyCommand),
    /// Print docs/cli.md (this reference, generated from the definitions above).
    #[command(hide = true)]
    CliDoc,
}

fn main() -> anyhow::Result<()> {
    // First, so that a SIGINT during start-up is handled too (kept for a long job, which
    // then stops at its first unit boundary; any other command quits once it is known).
    cmd::interrupt::on_sigint();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    // The long jobs stop cleanly on SIGINT; what a rerun does is theirs to say.
    let resume = match &cli.command {
        Command::Gen(_) => Some(
            "every shard on disk is complete and nothing partial was written; rerun the same \
             command to resume (complete shards are skipped)",
        ),
        Command::Train(_) => Some(
            "the output folder holds the last checkpoint, whole; rerun the same command to \
             resume from it",
        ),
        Command::Eval(_) => Some(
            "nothing was written (eval writes its JSON and pictures at the end, atomically) and \
             eval does not resume: rerun the same command to evaluate again",
        ),
        _ => None,
    };
    cmd::interrupt::command_is(resume.is_some());
    let result = match cli.command {
        Command::Sim(c) => cmd::sim::run(c),
        Command::Observe(a) => cmd::vision::run_observe(a),
        Command::Render(a) => cmd::vision::run_render(a),
        Command::Coverage(a) => cmd::vision::run_coverage(a),
        Command::Suite(c) => cmd::suite::run(c),
        Command::Eval(a) => cmd::eval::run(a),
        Command::Plan(a) => cmd::plan::run(a),
        Command::Gen(a) => cmd::r#gen::run(a),
        Command::Demo(a) => cmd::demo::run(a),
        Command::Train(c) => cmd::train::run(c),
        Command::Policy(c) => cmd::policy::run(c),
        Command::CliDoc => {
            print!("{}", cli_doc::markdown(&Cli::command()));
            Ok(())
        }
    };
    if let (true, Some(resume)) = (cmd::interrupt::interrupted(), resume) {
        if result.is_ok() {
            // The request came after the last unit boundary: the job is done, not stopped.
            eprintln!("clothcorr: SIGINT came as the job finished; its outputs are complete.");
            return result;
        }
        if let Err(e) = &result {
            // The stop itself is not news; any other error on the way out is.
            let cancelled = e.chain().any(is_cancelled);
            if !cancelled {
                eprintln!("Error: {e:#}");
            }
        }
        eprintln!("clothcorr: interrupted by SIGINT; {resume}.");
        std::process::exit(cmd::interrupt::EXIT_INTERRUPTED);
    }
    result
}

/// Whether `e` is a library's "stopped on request" error (which `main` reports itself).
fn is_cancelled(e: &(dyn std::error::Error + 'static)) -> bool {
    e.is::<clothcorr_io::Cancelled>()
        || matches!(e.downcast_ref(), Some(clothcorr_tasks::TaskError::Cancelled(_)))
        || matches!(e.downcast_ref(), Some(clothcorr_train::TrainError::Cancelled(_)))
        || matches!(e.downcast_ref(), Some(clothcorr_rl::RlError::Cancelled(_)))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// docs/cli.md is what the definitions generate; rewrite it with
    /// `cargo run --release -- cli-doc > docs/cli.md`.
    #[test]
    fn cli_reference_is_current() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/cli.md");
        let on_disk = std::fs::read_to_string(path).unwrap_or_default();
        let generated = cli_doc::markdown(&Cli::command());
        assert!(
            on_disk == generated,
            "docs/cli.md is stale: run `cargo run --release -- cli-doc > docs/cli.md`"
        );
    }

    #[test]
    fn non_finite_numbers_are_refused_while_parsing() {
        for argv in [
            &["clothcorr", "sim", "scene", "flat", "--out", "s.npz", "--rotate", "NaN"][..],
            &["clothcorr", "sim", "scene", "flat", "--out", "s.npz", "--rotate", "inf"],
            &["clothcorr", "observe", "s.npz", "--out", "o.npz", "--spacing", "nan"],
            &["clothcorr", "gen", "--out", "d", "--rotate-fraction", "NaN"],
        ] {
            let e = Cli::try_parse_from(argv).err().map(|e| e.to_string()).unwrap_or_default();
            assert!(e.contains("not a finite number"), "{argv:?}: {e}");
        }
        assert!(
            Cli::try_parse_from([
                "clothcorr",
                "sim",
                "scene",
                "flat",
                "--out",
                "s",
                "--rotate",
                "-30"
            ])
            .is_ok()
        );
        assert_eq!(cmd::finite_f32("1e39").err().unwrap(), "1e39 is beyond f32's range");
    }

    #[test]
    fn the_definitions_are_consistent() {
        Cli::command().debug_assert();
    }
}
