//! `clothcorr report RESULTS.json… --out report.html`: evaluations as one self-contained HTML
//! page (docs/report.md). The results keep each case's actions, not its states: the cases come
//! from their suite and the episodes are replayed (the simulator is deterministic), and a
//! replay that does not end where the results say is refused.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use clothcorr_sim::ClothState;
use clothcorr_tasks::html_report::{CaseMedia, ReportRun, build_html, check_results};
use clothcorr_tasks::replay::{check_replay, replay, step_metrics};
use clothcorr_tasks::{Case, CaseResult, Episode, Evaluation, Suite};
use clothcorr_vision::PinholeCamera;
use rayon::prelude::*;

#[derive(Args)]
pub struct ReportArgs {
    /// Results files written by `clothcorr eval --json`, one run each (side by side on the page).
    #[arg(required = true, value_name = "RESULTS.json")]
    pub results: Vec<PathBuf>,
    /// Where the page goes (.html).
    #[arg(long)]
    pub out: PathBuf,
    /// Folder the suites are cached in (the results name their suite; a missing one is
    /// generated, as `eval` does).
    #[arg(long, default_value = "data/suites")]
    pub data: PathBuf,
}

/// Refuses an output that is not named as a page.
pub fn check_out(flag: &str, path: &Path) -> anyhow::Result<()> {
    let html = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("html") || e.eq_ignore_ascii_case("htm"));
    if !html {
        anyhow::bail!(
            "{flag} {}: the report is an HTML page; give a path ending in .html",
            path.display()
        );
    }
    Ok(())
}

pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    check_out("--out", &args.out)?;
    let evals = args.results.iter().map(|p| read_results(p)).collect::<anyhow::Result<Vec<_>>>()?;
    // Each suite once, however many runs name it; keyed by the goals folder the results give,
    // or else by the suite's name.
    let source = |e: &Evaluation| e.goals_dir.clone().unwrap_or_else(|| e.suite.clone());
    let mut suites: Vec<(String, Suite)> = Vec::new();
    for (eval, path) in evals.iter().zip(&args.results) {
        if !suites.iter().any(|(name, _)| *name == source(eval)) {
            suites.push((source(eval), load_cases(&args.data, eval, path)?));
        }
    }
    let mut runs = Vec::with_capacity(evals.len());
    for (eval, path) in evals.iter().zip(&args.results) {
        let Some((_, suite)) = suites.iter().find(|(name, _)| *name == source(eval)) else {
            anyhow::bail!("suite {} of {} was not loaded", eval.suite, path.display());
        };
        let run = replayed_run(path.display().to_string(), eval, suite)
            .with_context(|| format!("reporting on {}", path.display()))?;
        runs.push(run);
    }
    write_page(&args.out, &runs)
}

/// Reads an `eval --json` file, telling a missing file and a file of another kind apart.
fn read_results(path: &Path) -> anyhow::Result<Evaluation> {
    let bytes = std::fs::read(path).with_context(|| {
        format!(
            "reading {}; pass a results file written by `clothcorr eval --json`",
            path.display()
        )
    })?;
    let eval: Evaluation = serde_json::from_slice(&bytes).with_context(|| {
        format!(
            "{} is not a results file of `clothcorr eval --json`; make one with `clothcorr eval \
             --policy P --suite S --json {}`",
            path.display(),
            path.display()
        )
    })?;
    // Before the suite is loaded and anything replayed.
    check_results(&path.display().to_string(), &eval)?;
    Ok(eval)
}

/// The cases `eval` was run on. One function, so that results of other sources of cases than
/// the named suites have one place to be found.
fn load_cases(data: &Path, eval: &Evaluation, path: &Path) -> anyhow::Result<Suite> {
    if let Some(dir) = &eval.goals_dir {
        return clothcorr_tasks::load_goals_dir(Path::new(dir)).with_context(|| {
            format!(
                "{} comes from the goals folder {dir}, which cannot be read; run the report \
                 from the folder eval ran in",
                path.display()
            )
        });
    }
    super::suite::load(data, &eval.suite).with_context(|| {
        format!(
            "{} names suite `{}`, which cannot be loaded; pass --data with the folder its suite is \
             cached in (default data/suites), or results of a suite `clothcorr suite list` names",
            path.display(),
            eval.suite
        )
    })
}

/// `eval`'s cases replayed on `suite`, each checked against its recorded distance, and drawn.
fn replayed_run<'a>(
    source: String,
    eval: &'a Evaluation,
    suite: &Suite,
) -> anyhow::Result<ReportRun<'a>> {
    let cases = eval
        .cases
        .par_iter()
        .map(|result| {
            let case = find_case(suite, result)?;
            let states = replay(suite, case, &result.action_list, &eval.policy)?;
            media(suite, case, result, &states, true)
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(ReportRun { source, eval, cases })
}

fn find_case<'s>(suite: &'s Suite, result: &CaseResult) -> anyhow::Result<&'s Case> {
    suite.cases.iter().find(|c| c.id == result.id).with_context(|| {
        format!(
            "case {} is not in suite {} ({} cases): the suite has changed since the evaluation; \
             rerun `clothcorr eval` to report on it",
            result.id,
            suite.spec.name,
            suite.cases.len()
        )
    })
}

/// The pictures and per-action metrics of one case from its states (`check`: refuse states
/// that do not end where `result` says).
fn media(
    suite: &Suite,
    case: &Case,
    result: &CaseResult,
    states: &[ClothState],
    check: bool,
) -> anyhow::Result<CaseMedia> {
    let steps = step_metrics(suite, case, states)?;
    if check && let Some(end) = steps.last() {
        check_replay(result, end)?;
    }
    let camera = PinholeCamera::fabricflownet();
    Ok(CaseMedia::render(&camera, &suite.mesh, &case.goal, states, &result.action_list, steps)?)
}

/// `eval --html`: the report of the run just made. Its episodes' states are used where they
/// were kept, else the actions are replayed.
pub fn write_for_eval(
    path: &Path,
    suite: &Suite,
    eval: &Evaluation,
    json: Option<&Path>,
) -> anyhow::Result<()> {
    check_out("--html", path)?;
    let source = json
        .map_or_else(|| format!("clothcorr eval on {}", eval.suite), |p| p.display().to_string());
    let cases = eval
        .cases
        .par_iter()
        .zip(eval.episodes.par_iter())
        .map(|(result, episode): (&CaseResult, &Episode)| {
            let case = find_case(suite, result)?;
            if episode.states.len() == result.action_list.len() + 1 {
                media(suite, case, result, &episode.states, false)
            } else {
                let states = replay(suite, case, &result.action_list, &eval.policy)?;
                media(suite, case, result, &states, true)
            }
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    write_page(path, &[ReportRun { source, eval, cases }])
}

fn write_page(path: &Path, runs: &[ReportRun<'_>]) -> anyhow::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    super::interrupt::clean_stale_temps(&dir);
    let html = build_html(runs)?;
    clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, html.as_bytes()))
        .with_context(|| format!("writing {}", path.display()))?;
    let cases: usize = runs.iter().map(|r| r.cases.len()).sum();
    println!(
        "wrote {} ({} runs, {cases} cases, {:.1} MB)",
        path.display(),
        runs.len(),
        html.len() as f64 / 1e6
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_must_be_named_as_one() {
        assert!(check_out("--out", Path::new("r.html")).is_ok());
        assert!(check_out("--out", Path::new("r.HTM")).is_ok());
        let err = check_out("--out", Path::new("r.png")).unwrap_err().to_string();
        assert!(err.contains(".html"), "{err}");
    }

    #[test]
    fn results_of_another_kind_are_named_as_such() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.json");
        let err = format!("{:#}", read_results(&missing).unwrap_err());
        assert!(err.contains("missing.json") && err.contains("eval --json"), "{err}");
        let other = dir.path().join("other.json");
        std::fs::write(&other, br#"{"suite": "fold-aligned", "cases": 3}"#).unwrap();
        let err = format!("{:#}", read_results(&other).unwrap_err());
        assert!(err.contains("is not a results file"), "{err}");
        std::fs::write(&other, b"{ not json").unwrap();
        assert!(format!("{:#}", read_results(&other).unwrap_err()).contains("not a results file"));
    }
}
