//! Running executions: in this process ([`run_range`], panics caught) or in worker processes
//! under an address-space and a time limit ([`run_target`]), where an abort, an out-of-memory
//! or a hang is bisected to the execution that caused it.

use std::io::Read;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::FuzzError;
use crate::mutate::mutated;
use crate::targets::{Corpus, Target};

/// An execution longer than this counts as a hang even if it returns.
pub const SLOW_EXEC: Duration = Duration::from_secs(1);

/// What kind of failure a finding is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FindingKind {
    /// The reader panicked (caught).
    Panic,
    /// The worker died (an abort, e.g. a failed allocation under the memory limit, or a signal).
    Crash,
    /// An execution ran past [`SLOW_EXEC`], or the worker past its time limit.
    Hang,
}

/// One failing execution: rebuild its input with [`crate::mutate::mutated`]`(seed, index, …)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Finding {
    /// The execution.
    pub index: u64,
    /// What happened.
    pub kind: FindingKind,
    /// The panic message, the worker's exit status and last output, or the time taken.
    pub message: String,
}

/// What a range of executions did.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WorkerReport {
    /// Executions run.
    pub execs: u64,
    /// Mutated inputs the reader accepted (`Ok`); the rest it refused with an error.
    pub accepted: u64,
    /// Panics and slow executions.
    pub findings: Vec<Finding>,
    /// The slowest execution, ms, and its index.
    pub slowest_ms: f64,
    /// The index of the slowest execution.
    pub slowest_index: u64,
    /// The process's peak resident memory, MiB (Linux `VmHWM`; 0 where unknown).
    pub peak_rss_mib: f64,
}

/// Runs executions `from..to` of `seed` on `corpus` in this process, catching panics;
/// `progress` is called every 256 executions with how many ran since the last call.
pub fn run_range(
    corpus: &Corpus,
    seed: u64,
    from: u64,
    to: u64,
    progress: &dyn Fn(u64),
) -> Result<WorkerReport, FuzzError> {
    run_range_with(corpus, seed, from, to, &|_| corpus.read(), progress)
}

/// [`run_range`] with another reader in place of the corpus target's (`read` gets the
/// execution's index); the harness's own tests use it to check that it catches failures.
pub fn run_range_with(
    corpus: &Corpus,
    seed: u64,
    from: u64,
    to: u64,
    read: &dyn Fn(u64) -> Result<(), String>,
    progress: &dyn Fn(u64),
) -> Result<WorkerReport, FuzzError> {
    let pristine = corpus.pristine();
    let mut report = WorkerReport::default();
    // The default hook would print every caught panic; they are counted instead.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut since = 0;
    for index in from..to {
        let (which, bytes) = mutated(seed, index, &pristine);
        corpus.put(which, &bytes)?;
        let t = Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| read(index)));
        let took = t.elapsed();
        corpus.restore(which)?;
        report.execs += 1;
        match outcome {
            Ok(Ok(())) => report.accepted += 1,
            Ok(Err(_)) => {}
            Err(payload) => report.findings.push(Finding {
                index,
                kind: FindingKind::Panic,
                message: panic_message(&payload),
            }),
        }
        let ms = took.as_secs_f64() * 1e3;
        if ms > report.slowest_ms {
            report.slowest_ms = ms;
            report.slowest_index = index;
        }
        if took > SLOW_EXEC {
            report.findings.push(Finding {
                index,
                kind: FindingKind::Hang,
                message: format!("took {ms:.0} ms"),
            });
        }
        since += 1;
        if since == 256 {
            progress(since);
            since = 0;
        }
    }
    progress(since);
    std::panic::set_hook(hook);
    report.peak_rss_mib = peak_rss_mib();
    Ok(report)
}

fn panic_message(payload: &Box<dyn std::any::Any + Send>) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic with a non-text payload".to_owned())
}

/// This process's peak resident set, MiB, from `/proc/self/status` (0 where there is none).
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|kb| kb.parse::<f64>().ok()))
        })
        .map_or(0.0, |kb| kb / 1024.0)
}

/// How [`run_target`] runs its workers.
#[derive(Debug, Clone)]
pub struct Limits {
    /// The worker executable (this binary) and the arguments before the worker's own.
    pub worker: (PathBuf, Vec<String>),
    /// Executions per worker process.
    pub chunk: u64,
    /// Worker processes at once.
    pub jobs: usize,
    /// Address-space limit of each worker, MiB (`ulimit -v`).
    pub memory_mib: u64,
    /// Wall-clock limit of one worker process.
    pub timeout: Duration,
}

/// The figures of one target's run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunReport {
    /// The target.
    pub target: String,
    /// The run's seed.
    pub seed: u64,
    /// Executions run.
    pub execs: u64,
    /// Inputs the reader accepted.
    pub accepted: u64,
    /// Wall-clock time, s.
    pub wall_s: f64,
    /// Executions per second.
    pub execs_per_s: f64,
    /// Caught panics.
    pub panics: usize,
    /// Worker deaths (aborts, out-of-memory).
    pub crashes: usize,
    /// Executions over [`SLOW_EXEC`] or past the worker limit.
    pub hangs: usize,
    /// The slowest execution, ms.
    pub slowest_ms: f64,
    /// The largest peak resident memory of a worker, MiB.
    pub peak_rss_mib: f64,
    /// The address-space limit each worker ran under, MiB.
    pub memory_limit_mib: u64,
    /// Every failing execution.
    pub findings: Vec<Finding>,
}

/// Runs one chunk in a worker process; `Err` with a description when the worker failed.
fn run_worker(
    limits: &Limits,
    target: Target,
    seed: u64,
    from: u64,
    to: u64,
) -> Result<WorkerReport, String> {
    let (exe, pre) = &limits.worker;
    // `ulimit -v` through the shell: the standard library has no setrlimit, and the limit must
    // bind the worker alone.
    let mut cmd = Command::new("sh");
    cmd.arg("-c")
        .arg(format!("ulimit -v {} && exec \"$0\" \"$@\"", limits.memory_mib * 1024))
        .arg(exe)
        .args(pre)
        .args(["worker", "--target", target.name(), "--seed", &seed.to_string()])
        .args(["--from", &from.to_string(), "--to", &to.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().map_err(|e| format!("cannot start a worker: {e}"))?;
    let start = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(status)) => break status,
            Ok(None) if start.elapsed() > limits.timeout => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!("hang: the worker ran past {:?}", limits.timeout));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(20)),
            Err(e) => return Err(format!("waiting for the worker: {e}")),
        }
    };
    let mut out = String::new();
    let mut err = String::new();
    if let Some(mut s) = child.stdout.take() {
        let _ = s.read_to_string(&mut out);
    }
    if let Some(mut s) = child.stderr.take() {
        let _ = s.read_to_string(&mut err);
    }
    if !status.success() {
        let tail: String =
            err.chars().rev().take(400).collect::<Vec<_>>().into_iter().rev().collect();
        return Err(format!("crash: the worker exited with {status}: {}", tail.trim()));
    }
    out.lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok())
        .ok_or_else(|| format!("crash: the worker printed no report ({})", err.trim()))
}

/// Runs a chunk; when its worker dies, bisects to the first execution that kills it, records
/// that, and goes on after it.
fn run_chunk(
    limits: &Limits,
    target: Target,
    seed: u64,
    from: u64,
    to: u64,
    found: &mut Vec<Finding>,
) -> WorkerReport {
    let mut total = WorkerReport::default();
    let mut start = from;
    while start < to {
        match run_worker(limits, target, seed, start, to) {
            Ok(r) => {
                merge(&mut total, r);
                break;
            }
            Err(why) => {
                // Bisect: the smallest end for which start..end fails.
                let (mut lo, mut hi) = (start, to);
                let mut last = why;
                while hi - lo > 1 {
                    let mid = lo + (hi - lo) / 2;
                    match run_worker(limits, target, seed, start, mid) {
                        Ok(_) => lo = mid,
                        Err(w) => {
                            hi = mid;
                            last = w;
                        }
                    }
                }
                let bad = hi - 1;
                if bad > start
                    && let Ok(r) = run_worker(limits, target, seed, start, bad)
                {
                    merge(&mut total, r);
                }
                let kind =
                    if last.starts_with("hang") { FindingKind::Hang } else { FindingKind::Crash };
                found.push(Finding { index: bad, kind, message: last });
                total.execs += 1;
                start = bad + 1;
            }
        }
    }
    total
}

fn merge(total: &mut WorkerReport, r: WorkerReport) {
    total.execs += r.execs;
    total.accepted += r.accepted;
    if r.slowest_ms > total.slowest_ms {
        total.slowest_ms = r.slowest_ms;
        total.slowest_index = r.slowest_index;
    }
    total.peak_rss_mib = total.peak_rss_mib.max(r.peak_rss_mib);
    total.findings.extend(r.findings);
}

/// Runs executions `0..execs` of `seed` on `target` in worker processes, `limits.jobs` at a
/// time; `progress` gets the executions finished as chunks end.
pub fn run_target(
    target: Target,
    execs: u64,
    seed: u64,
    limits: &Limits,
    progress: &(dyn Fn(u64) + Sync),
) -> RunReport {
    let t = Instant::now();
    let chunks: Vec<(u64, u64)> = (0..execs.div_ceil(limits.chunk))
        .map(|k| (k * limits.chunk, ((k + 1) * limits.chunk).min(execs)))
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..limits.jobs.max(1) {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&(from, to)) = chunks.get(k) else { break };
                    let mut found = Vec::new();
                    let mut r = run_chunk(limits, target, seed, from, to, &mut found);
                    r.findings.extend(found);
                    progress(to - from);
                    if let Ok(mut v) = results.lock() {
                        v.push(r);
                    }
                }
            });
        }
    });
    let mut total = WorkerReport::default();
    for r in results.into_inner().unwrap_or_default() {
        merge(&mut total, r);
    }
    total.findings.sort_by_key(|f| f.index);
    let count = |k: FindingKind| total.findings.iter().filter(|f| f.kind == k).count();
    let wall_s = t.elapsed().as_secs_f64();
    RunReport {
        target: target.name().to_owned(),
        seed,
        execs: total.execs,
        accepted: total.accepted,
        wall_s,
        execs_per_s: total.execs as f64 / wall_s.max(1e-9),
        panics: count(FindingKind::Panic),
        crashes: count(FindingKind::Crash),
        hangs: count(FindingKind::Hang),
        slowest_ms: total.slowest_ms,
        peak_rss_mib: total.peak_rss_mib,
        memory_limit_mib: limits.memory_mib,
        findings: total.findings,
    }
}

/// Writes the input of each finding as `dir/TARGET-INDEX.bin` (with the file it replaced named
/// in `TARGET-INDEX.txt`), so a crash can be replayed and turned into a regression test.
pub fn save_findings(dir: &Path, corpus: &Corpus, report: &RunReport) -> Result<(), FuzzError> {
    let pristine = corpus.pristine();
    for f in &report.findings {
        let (which, bytes) = mutated(report.seed, f.index, &pristine);
        let stem = dir.join(format!("{}-{}", report.target, f.index));
        let io = |path: &Path| {
            let path = path.to_owned();
            move |source| FuzzError::Io { action: "write", path, source }
        };
        let bin = stem.with_extension("bin");
        clothcorr_io::write_atomic(&bin, |file| std::io::Write::write_all(file, &bytes))
            .map_err(io(&bin))?;
        let name = corpus.files[which].0.file_name().map(|n| n.to_string_lossy().into_owned());
        let txt = stem.with_extension("txt");
        let text = format!(
            "{:?} at execution {} (seed {}): replaces {}\n{}\n",
            f.kind,
            f.index,
            report.seed,
            name.unwrap_or_default(),
            f.message
        );
        clothcorr_io::write_atomic(&txt, |file| std::io::Write::write_all(file, text.as_bytes()))
            .map_err(io(&txt))?;
    }
    Ok(())
}
