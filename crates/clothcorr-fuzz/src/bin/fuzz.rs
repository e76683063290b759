//! `cargo run --release -p clothcorr-fuzz --bin fuzz -- run --execs 1000000`: fuzz every reader
//! (docs/reliability.md). `worker` is what `run` starts in each worker process.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use clothcorr_fuzz::driver::{Limits, run_range_with, save_findings};
use clothcorr_fuzz::targets::TARGETS;
use clothcorr_fuzz::{RunReport, Target, run_target};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Parser)]
#[command(about = "A seeded mutation fuzzer for clothcorr's file readers")]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// The harness's self-test: a worker aborts at this execution, as a reader that crashed
    /// the process would.
    #[arg(long, hide = true, global = true)]
    abort_at: Option<u64>,
}

#[derive(Subcommand)]
enum Command {
    /// Fuzz readers in worker processes; writes OUT/report.json and OUT/findings/.
    Run {
        /// Readers to fuzz (all when none is given).
        #[arg(long, value_enum)]
        target: Vec<Target>,
        /// Executions per reader.
        #[arg(long, default_value_t = 1_000_000)]
        execs: u64,
        /// Seed of the mutations (execution i of seed s is always the same input).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Worker processes at once.
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// Executions per worker process.
        #[arg(long, default_value_t = 50_000)]
        chunk: u64,
        /// Address-space limit of each worker, MiB: an allocation past it aborts the worker,
        /// which is reported as a crash.
        #[arg(long, default_value_t = 2048)]
        memory_mib: u64,
        /// Wall-clock limit of one worker process, s (a hang past it is reported).
        #[arg(long, default_value_t = 600)]
        timeout_s: u64,
        /// Output folder.
        #[arg(long, default_value = "out/fuzz")]
        out: PathBuf,
    },
    /// Run executions FROM..TO in this process and print a JSON report (used by `run`).
    Worker {
        #[arg(long, value_enum)]
        target: Target,
        #[arg(long)]
        seed: u64,
        #[arg(long)]
        from: u64,
        #[arg(long)]
        to: u64,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Worker { target, seed, from, to } => {
            let corpus = target.corpus()?;
            let read = |index| {
                if cli.abort_at == Some(index) {
                    std::process::abort();
                }
                corpus.read()
            };
            let report = run_range_with(&corpus, seed, from, to, &read, &|_| {})?;
            println!("{}", serde_json::to_string(&report)?);
            Ok(())
        }
        Command::Run { target, execs, seed, jobs, chunk, memory_mib, timeout_s, out } => {
            let targets = if target.is_empty() { TARGETS.to_vec() } else { target };
            let exe = std::env::current_exe().context("finding this executable")?;
            let limits = Limits {
                worker: (exe, Vec::new()),
                chunk: chunk.max(1),
                jobs,
                memory_mib,
                timeout: Duration::from_secs(timeout_s),
            };
            let mut reports: Vec<RunReport> = Vec::new();
            let report_path = out.join("report.json");
            println!(
                "| reader | executions | accepted | time (s) | exec/s | panics | crashes | hangs | slowest (ms) | peak RSS (MiB) |"
            );
            println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
            for t in targets {
                let corpus = t.corpus()?;
                let bar = ProgressBar::new(execs).with_style(
                    ProgressStyle::with_template(
                        "{prefix:>13} {bar:30} {pos}/{len} execs  {per_sec}  eta {eta}",
                    )
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
                );
                bar.set_prefix(t.name());
                let r = run_target(t, execs, seed, &limits, &|n| bar.inc(n));
                bar.finish_and_clear();
                save_findings(&out.join("findings"), &corpus, &r)?;
                println!(
                    "| `{}` | {} | {} | {:.0} | {:.0} | {} | {} | {} | {:.1} | {:.0} |",
                    r.target,
                    r.execs,
                    r.accepted,
                    r.wall_s,
                    r.execs_per_s,
                    r.panics,
                    r.crashes,
                    r.hangs,
                    r.slowest_ms,
                    r.peak_rss_mib
                );
                for f in r.findings.iter().take(5) {
                    eprintln!("  {:?} at {}: {}", f.kind, f.index, f.message);
                }
                reports.push(r);
                // Written after every reader, so a stopped run keeps what it measured.
                let text = serde_json::to_string_pretty(&reports)?;
                clothcorr_io::write_atomic(&report_path, |f| {
                    std::io::Write::write_all(f, text.as_bytes())
                })
                .with_context(|| format!("writing {}", report_path.display()))?;
            }
            let failures: usize = reports.iter().map(|r| r.panics + r.crashes + r.hangs).sum();
            if failures > 0 {
                anyhow::bail!("{failures} findings; inputs in {}", out.join("findings").display());
            }
            Ok(())
        }
    }
}
