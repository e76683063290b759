//! The HTML report of one or more evaluations (`clothcorr report`, `clothcorr eval --html`): one
//! self-contained page with
//!
//! - the summary of each run side by side (a column per run),
//! - the plots people look at: the distribution of each run's judged particle distance (box
//!   and strip plot) and the mean normalized improvement after action 1, 2, …, H per run,
//! - a row per case of every run (start with the actions drawn, goal, achieved, the episode as
//!   an animated GIF, the metrics), sortable by any column: click its header.
//!
//! Pictures are PNG and GIF data URIs, the sorting is a few lines of inline JavaScript and the
//! page's Content-Security-Policy forbids any fetch, so it can be mailed or archived as one
//! file. The page holds no timestamp: the same inputs give the same bytes.

use std::fmt::Write as _;

use base64::Engine as _;
use clothcorr_sim::{ClothMesh, ClothState, PickPlace};
use clothcorr_vision::{PickPlaceMark, PinholeCamera};

use crate::TaskError;
use crate::metrics::{EpisodeMetrics, JudgedOn, Stats};
use crate::policy::{CaseResult, Evaluation, Summary};

/// How long each frame of a case's episode GIF shows, ms.
pub const GIF_FRAME_MS: u32 = 700;

/// The most actions per episode a page plots (`clothcorr eval --horizon`'s limit): a results
/// file claiming more is refused rather than drawn as a million-column table.
pub const MAX_HORIZON: usize = 1000;

/// The width and height pictures are shown at in the case table, CSS pixels (the renders keep
/// the camera's resolution; the browser scales them).
const THUMB_PX: u32 = 128;

// Writing to a `String` cannot fail, so the `fmt::Result` is dropped.
macro_rules! w {
    ($out:expr, $($arg:tt)*) => {{
        let _ = write!($out, $($arg)*);
    }};
}

/// One case's pictures and per-action metrics, as the page shows them.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseMedia {
    /// PNG of the start with every action drawn (red: pick, green ring: place).
    pub start_png: Vec<u8>,
    /// PNG of the goal.
    pub goal_png: Vec<u8>,
    /// PNG of the achieved state.
    pub achieved_png: Vec<u8>,
    /// Animated GIF of the episode: the start and each state after an action, each with the
    /// action taken from it drawn.
    pub episode_gif: Vec<u8>,
    /// The metrics of the start and of the state after each action (`steps[k]`: after k
    /// actions), against the goal.
    pub steps: Vec<EpisodeMetrics>,
}

fn marks(action: &PickPlace) -> impl Iterator<Item = PickPlaceMark> + '_ {
    action.arms.iter().map(|arm| PickPlaceMark { pick: arm.pick, place: arm.place })
}

impl CaseMedia {
    /// Renders one episode seen by `camera`: `states` are the start and the state after each of
    /// `actions`, `steps` their metrics (one per state).
    pub fn render(
        camera: &PinholeCamera,
        mesh: &ClothMesh,
        goal: &ClothState,
        states: &[ClothState],
        actions: &[PickPlace],
        steps: Vec<EpisodeMetrics>,
    ) -> Result<Self, TaskError> {
        if states.len() != actions.len() + 1 || steps.len() != states.len() {
            return Err(TaskError::Report {
                problem: format!(
                    "an episode of {} actions needs {} states and their metrics, got {} states \
                     and {} metrics",
                    actions.len(),
                    actions.len() + 1,
                    states.len(),
                    steps.len()
                ),
            });
        }
        let renders = states
            .iter()
            .map(|s| clothcorr_vision::render_rgb(camera, mesh, s))
            .collect::<Result<Vec<_>, _>>()?;
        let (Some(first), Some(last)) = (renders.first(), renders.last()) else {
            return Err(TaskError::Report { problem: "an episode without states".to_owned() });
        };
        let mut start = first.clone();
        let all: Vec<PickPlaceMark> = actions.iter().flat_map(marks).collect();
        clothcorr_vision::draw_pick_place(&mut start, camera, &all);
        let achieved_png = clothcorr_vision::encode_png(last)?;
        let mut frames = renders;
        for (frame, action) in frames.iter_mut().zip(actions) {
            let m: Vec<PickPlaceMark> = marks(action).collect();
            clothcorr_vision::draw_pick_place(frame, camera, &m);
        }
        Ok(Self {
            start_png: clothcorr_vision::encode_png(&start)?,
            goal_png: clothcorr_vision::encode_png(&clothcorr_vision::render_rgb(
                camera, mesh, goal,
            )?)?,
            achieved_png,
            episode_gif: clothcorr_vision::encode_gif(&frames, GIF_FRAME_MS)?,
            steps,
        })
    }

    /// The metrics after `k` actions; an episode that stopped earlier stays where it ended.
    fn after(&self, k: usize) -> Option<&EpisodeMetrics> {
        self.steps.get(k.min(self.steps.len().saturating_sub(1)))
    }
}

/// One results file's part of the page.
#[derive(Debug, Clone)]
pub struct ReportRun<'a> {
    /// Where the results came from, as the page names it (e.g. the JSON's path).
    pub source: String,
    /// The results.
    pub eval: &'a Evaluation,
    /// The pictures and per-action metrics of each case, in the order of `eval.cases`.
    pub cases: Vec<CaseMedia>,
}

/// A column of metrics: its key (the JSON's name), header, decimals and where it is found.
struct Metric {
    key: &'static str,
    header: &'static str,
    decimals: usize,
    value: fn(&CaseResult) -> f64,
    /// Its statistics in the summary (`None`: `eval` does not summarise it).
    stats: Option<fn(&Summary) -> &Stats>,
}

/// Every per-case metric, in the order of `clothcorr eval --verbose`.
const METRICS: [Metric; 10] = [
    Metric {
        key: "particle_distance_mm",
        header: "distance mm",
        decimals: 2,
        value: |c| c.particle_distance_mm as f64,
        stats: Some(|s| &s.particle_distance_mm),
    },
    Metric {
        key: "particle_distance_sym_mm",
        header: "sym mm",
        decimals: 2,
        value: |c| c.particle_distance_sym_mm as f64,
        stats: Some(|s| &s.particle_distance_sym_mm),
    },
    Metric {
        key: "particle_distance_aligned_mm",
        header: "aligned mm",
        decimals: 2,
        value: |c| c.particle_distance_aligned_mm as f64,
        stats: Some(|s| &s.particle_distance_aligned_mm),
    },
    Metric {
        key: "particle_distance_aligned_sym_mm",
        header: "aligned sym mm",
        decimals: 2,
        value: |c| c.particle_distance_aligned_sym_mm as f64,
        stats: Some(|s| &s.particle_distance_aligned_sym_mm),
    },
    Metric { key: "ni", header: "NI", decimals: 3, value: |c| c.ni as f64, stats: Some(|s| &s.ni) },
    Metric {
        key: "coverage",
        header: "coverage",
        decimals: 3,
        value: |c| c.coverage as f64,
        stats: Some(|s| &s.coverage),
    },
    Metric {
        key: "actions",
        header: "actions",
        decimals: 0,
        value: |c| c.actions as f64,
        stats: Some(|s| &s.actions),
    },
    Metric {
        key: "policy_ms",
        header: "policy ms",
        decimals: 1,
        value: |c| c.policy_ms,
        stats: Some(|s| &s.policy_ms),
    },
    Metric {
        key: "sim_ms",
        header: "sim ms",
        decimals: 1,
        value: |c| c.sim_ms,
        stats: Some(|s| &s.sim_ms),
    },
    Metric {
        key: "goal_rotation_deg",
        header: "goal turned °",
        decimals: 1,
        value: |c| c.goal_rotation_deg as f64,
        stats: None,
    },
];

/// Colours of the runs in the plots (Tableau 10), repeating after ten runs.
const PALETTE: [&str; 10] = [
    "#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
    "#9c755f", "#bab0ac",
];

fn colour(run: usize) -> &'static str {
    PALETTE[run % PALETTE.len()]
}

/// `s` made safe as HTML text and as a quoted attribute value.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

fn data_uri(mime: &str, bytes: &[u8]) -> String {
    format!("data:{mime};base64,{}", base64::engine::general_purpose::STANDARD.encode(bytes))
}

fn fixed(v: f64, decimals: usize) -> String {
    if v.is_finite() { format!("{v:.decimals$}") } else { "–".to_owned() }
}

fn judged_name(j: JudgedOn) -> &'static str {
    match j {
        JudgedOn::ParticleDistance => "particle distance",
        JudgedOn::Aligned => "aligned distance",
        JudgedOn::Symmetric => "symmetric distance",
    }
}

fn judged_value(c: &CaseResult, j: JudgedOn) -> f64 {
    (match j {
        JudgedOn::ParticleDistance => c.particle_distance_mm,
        JudgedOn::Aligned => c.particle_distance_aligned_mm,
        JudgedOn::Symmetric => c.particle_distance_sym_mm,
    }) as f64
}

/// Each run's name on the page: `policy on suite`, with the source added where two runs would
/// otherwise share a name.
fn run_labels(runs: &[ReportRun<'_>]) -> Vec<String> {
    let base: Vec<String> =
        runs.iter().map(|r| format!("{} on {}", r.eval.policy, r.eval.suite)).collect();
    base.iter()
        .zip(runs)
        .map(|(b, r)| {
            if base.iter().filter(|x| *x == b).count() > 1 {
                format!("{b} ({})", r.source)
            } else {
                b.clone()
            }
        })
        .collect()
}

/// Refuses results a page cannot show: no cases, a horizon outside 1 to [`MAX_HORIZON`], a case
/// with more actions than the horizon or an action list of another length than its count.
/// `source` names the file in the error.
pub fn check_results(source: &str, eval: &Evaluation) -> Result<(), TaskError> {
    let problem = |problem: String| Err(TaskError::Report { problem });
    if eval.cases.is_empty() {
        return problem(format!("{source} holds no cases; evaluate at least one case"));
    }
    if !(1..=MAX_HORIZON).contains(&eval.horizon) {
        return problem(format!(
            "{source} has horizon {}; a run has 1 to {MAX_HORIZON} actions per episode",
            eval.horizon
        ));
    }
    let bad = |c: &&CaseResult| c.actions > eval.horizon || c.action_list.len() != c.actions;
    if let Some(c) = eval.cases.iter().find(bad) {
        return problem(format!(
            "{source} case {}: {} actions, {} in its list, in an episode of at most {}; the file \
             is not as `clothcorr eval` wrote it",
            c.id,
            c.actions,
            c.action_list.len(),
            eval.horizon
        ));
    }
    Ok(())
}

fn check(runs: &[ReportRun<'_>]) -> Result<(), TaskError> {
    if runs.is_empty() {
        return Err(TaskError::Report {
            problem: "no results were given; pass one or more files written by `clothcorr eval \
                      --json`"
                .to_owned(),
        });
    }
    for r in runs {
        check_results(&r.source, r.eval)?;
        if r.cases.len() != r.eval.cases.len() {
            return Err(TaskError::Report {
                problem: format!(
                    "{} has {} cases but {} sets of pictures; render one per case",
                    r.source,
                    r.eval.cases.len(),
                    r.cases.len()
                ),
            });
        }
    }
    Ok(())
}

const STYLE: &str = "body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#222}\
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em}\
table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 6px;vertical-align:middle}\
th{background:#f2f2f2}tbody th{text-align:left;font-weight:600}td.run{min-width:11em}td.n{text-align:right;font-variant-numeric:tabular-nums}\
table.sortable th[data-key]{cursor:pointer;user-select:none}\
table.sortable th[data-key]:hover{background:#e4e4e4}\
th[aria-sort=ascending]::after{content:' \\25b2'}th[aria-sort=descending]::after{content:' \\25bc'}\
td img{display:block;image-rendering:auto}.swatch{display:inline-block;width:.8em;height:.8em;\
margin-right:.3em;border-radius:2px}svg text{font:12px system-ui,sans-serif}\
.note{color:#555}";

/// Sorts a `table.sortable`'s body by a clicked header's column: numbers by `data-v`, text by
/// `data-v` too; ties keep the page's order; a second click reverses.
const SCRIPT: &str = r#"(function () {
  document.querySelectorAll('table.sortable').forEach(function (table) {
    var headers = table.querySelectorAll('th[data-key]');
    headers.forEach(function (th) {
      th.addEventListener('click', function () {
        var col = Array.prototype.indexOf.call(th.parentNode.children, th);
        var numeric = th.getAttribute('data-type') === 'num';
        var ascending = th.getAttribute('aria-sort') !== 'ascending';
        headers.forEach(function (h) { h.removeAttribute('aria-sort'); });
        th.setAttribute('aria-sort', ascending ? 'ascending' : 'descending');
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        var key = function (row) { return row.cells[col].getAttribute('data-v'); };
        rows.sort(function (a, b) {
          var x = key(a), y = key(b), c;
          if (numeric) {
            var p = parseFloat(x), q = parseFloat(y);
            // Numbers that are not (a NaN metric) go last either way.
            if (isNaN(p) || isNaN(q)) { c = (isNaN(p) ? 1 : 0) - (isNaN(q) ? 1 : 0); }
            else { c = ascending ? p - q : q - p; }
          } else {
            c = x < y ? -1 : x > y ? 1 : 0;
            if (!ascending) { c = -c; }
          }
          return c !== 0 ? c : parseInt(a.getAttribute('data-i'), 10) - parseInt(b.getAttribute('data-i'), 10);
        });
        rows.forEach(function (row) { body.appendChild(row); });
      });
    });
  });
})();"#;

/// The page: see the module's documentation. Refuses no runs, a run without cases and a run
/// whose media do not match its cases.
pub fn build_html(runs: &[ReportRun<'_>]) -> Result<String, TaskError> {
    check(runs)?;
    let labels = run_labels(runs);
    let mut out = String::new();
    let title = format!("clothcorr report: {}", labels.join(", "));
    w!(
        out,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; img-src data:; \
         style-src 'unsafe-inline'; script-src 'unsafe-inline'\">\n\
         <link rel=\"icon\" href=\"data:,\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n\
         <body>\n<h1>clothcorr report</h1>\n",
        escape(&title)
    );
    w!(out, "<p>");
    for (i, (label, r)) in labels.iter().zip(runs).enumerate() {
        w!(
            out,
            "{}<span class=\"swatch\" style=\"background:{}\"></span>{} <span class=\"note\">({})</span>",
            if i > 0 { "<br>\n" } else { "" },
            colour(i),
            escape(label),
            escape(&r.source)
        );
    }
    w!(out, "</p>\n");
    summary_table(&mut out, runs, &labels);
    w!(out, "<h2>Distance to the goal</h2>\n");
    w!(
        out,
        "<p class=\"note\">Each run's judged distance per case (dots), with its quartiles \
         (box), median (bar) and range (whiskers).</p>\n"
    );
    distance_plot(&mut out, runs, &labels);
    w!(out, "<h2>Normalized improvement per horizon</h2>\n");
    w!(
        out,
        "<p class=\"note\">Mean NI of the cloth after action 1, 2, … of each run; an episode \
         that stopped earlier counts with the state it stopped in.</p>\n"
    );
    ni_plot(&mut out, runs, &labels);
    ni_table(&mut out, runs, &labels);
    case_table(&mut out, runs, &labels);
    w!(out, "<script>{SCRIPT}</script>\n</body>\n</html>\n");
    Ok(out)
}

fn summary_table(out: &mut String, runs: &[ReportRun<'_>], labels: &[String]) {
    w!(out, "<h2>Summary</h2>\n<table id=\"summary\">\n<thead><tr><th></th>");
    for label in labels {
        w!(out, "<th>{}</th>", escape(label));
    }
    w!(out, "</tr></thead>\n<tbody>\n");
    let mut row = |name: &str, cell: &dyn Fn(&ReportRun<'_>) -> String| {
        w!(out, "<tr><th>{}</th>", escape(name));
        for r in runs {
            w!(out, "<td>{}</td>", cell(r));
        }
        w!(out, "</tr>\n");
    };
    row("policy", &|r| format!("<code>{}</code>", escape(&r.eval.policy)));
    row("suite", &|r| escape(&r.eval.suite));
    row("results file", &|r| escape(&r.source));
    row("cases", &|r| r.eval.cases.len().to_string());
    row("horizon", &|r| r.eval.horizon.to_string());
    row("privileged information", &|r| {
        let p: Vec<&str> = r.eval.privileged_info.iter().map(|p| p.describe()).collect();
        escape(&if p.is_empty() { "none".to_owned() } else { p.join(", ") })
    });
    for (m, stats) in METRICS.iter().filter_map(|m| Some((m, m.stats?))) {
        row(&format!("{} (mean ± std, median)", m.key), &|r| {
            let s = stats(&r.eval.summary);
            let d = m.decimals.max(1);
            format!("{} ± {}, {}", fixed(s.mean, d), fixed(s.std, d), fixed(s.median, d))
        });
    }
    row("success at 5 / 10 / 20 mm", &|r| {
        let s = &r.eval.summary.success;
        format!(
            "{:.0} % / {:.0} % / {:.0} % <span class=\"note\">({})</span>",
            100.0 * s.at_5mm,
            100.0 * s.at_10mm,
            100.0 * s.at_20mm,
            judged_name(s.judged_on)
        )
    });
    row("wall time", &|r| format!("{:.1} s", r.eval.wall_s));
    w!(out, "</tbody>\n</table>\n");
}

/// Rounded axis limits and step covering `lo..=hi` with about `n` ticks.
fn nice_axis(lo: f64, hi: f64, n: usize) -> (f64, f64, f64) {
    let span = (hi - lo).max(1e-9);
    let raw = span / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|f| f * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    ((lo / step).floor() * step, (hi / step).ceil() * step, step)
}

fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let n = ((hi - lo) / step).round() as usize;
    (0..=n).map(|k| lo + k as f64 * step).collect()
}

/// The `q`-quantile of sorted `v` (linear between order statistics).
fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let x = q * (v.len() - 1) as f64;
    let (i, f) = (x.floor() as usize, x - x.floor());
    let j = (i + 1).min(v.len() - 1);
    v[i] + f * (v[j] - v[i])
}

fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 { 0 } else { (-step.log10().floor()) as usize + 1 };
    format!("{v:.decimals$}")
}

fn distance_plot(out: &mut String, runs: &[ReportRun<'_>], labels: &[String]) {
    let (width, left, right, top, row_h, bottom) = (760.0, 300.0, 20.0, 10.0, 44.0, 44.0);
    let height = top + row_h * runs.len() as f64 + bottom;
    let values: Vec<Vec<f64>> = runs
        .iter()
        .map(|r| {
            let j = r.eval.summary.success.judged_on;
            r.eval.cases.iter().map(|c| judged_value(c, j)).collect()
        })
        .collect();
    let max = values.iter().flatten().copied().filter(|v| v.is_finite()).fold(0.0, f64::max);
    let (_, hi, step) = nice_axis(0.0, max.max(1.0), 6);
    let x = |v: f64| left + v.clamp(0.0, hi) / hi * (width - left - right);
    w!(
        out,
        "<svg id=\"distance-plot\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" \
         height=\"{height}\" viewBox=\"0 0 {width} {height}\" role=\"img\" \
         aria-label=\"distribution of the judged particle distance per run\">\n"
    );
    let axis_y = top + row_h * runs.len() as f64;
    for t in ticks(0.0, hi, step) {
        w!(
            out,
            "<line x1=\"{0:.1}\" x2=\"{0:.1}\" y1=\"{top}\" y2=\"{axis_y}\" stroke=\"#e6e6e6\"/>\
             <text x=\"{0:.1}\" y=\"{1}\" text-anchor=\"middle\">{2}</text>\n",
            x(t),
            axis_y + 16.0,
            tick_label(t, step)
        );
    }
    w!(
        out,
        "<line x1=\"{left}\" x2=\"{}\" y1=\"{axis_y}\" y2=\"{axis_y}\" stroke=\"#444\"/>\n\
         <text x=\"{}\" y=\"{}\" text-anchor=\"middle\">judged particle distance to the goal, mm</text>\n",
        width - right,
        (left + width - right) / 2.0,
        axis_y + 36.0
    );
    for (i, ((r, label), v)) in runs.iter().zip(labels).zip(&values).enumerate() {
        let cy = top + row_h * i as f64 + row_h / 2.0;
        let c = colour(i);
        let judged = judged_name(r.eval.summary.success.judged_on);
        w!(
            out,
            "<text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>\
             <text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\" fill=\"#777\">{}</text>\n",
            left - 8.0,
            cy - 2.0,
            escape(&truncate(label, 44)),
            left - 8.0,
            cy + 12.0,
            judged
        );
        let mut sorted: Vec<f64> = v.iter().copied().filter(|v| v.is_finite()).collect();
        sorted.sort_by(f64::total_cmp);
        if let (Some(&lo), Some(&hi_v)) = (sorted.first(), sorted.last()) {
            let (q1, q2, q3) =
                (quantile(&sorted, 0.25), quantile(&sorted, 0.5), quantile(&sorted, 0.75));
            w!(
                out,
                "<line x1=\"{lo:.1}\" x2=\"{hi:.1}\" y1=\"{cy:.1}\" y2=\"{cy:.1}\" \
                 stroke=\"{c}\"/><rect x=\"{q1:.1}\" y=\"{top:.1}\" width=\"{w:.1}\" \
                 height=\"18\" fill=\"{c}\" fill-opacity=\"0.25\" stroke=\"{c}\"/>\
                 <line x1=\"{q2:.1}\" x2=\"{q2:.1}\" y1=\"{y1:.1}\" y2=\"{y2:.1}\" \
                 stroke=\"{c}\" stroke-width=\"3\"/>\n",
                lo = x(lo),
                hi = x(hi_v),
                q1 = x(q1),
                top = cy - 9.0,
                w = (x(q3) - x(q1)).max(1.0),
                q2 = x(q2),
                y1 = cy - 11.0,
                y2 = cy + 11.0,
            );
        }
        for (k, (value, case)) in v.iter().zip(&r.eval.cases).enumerate() {
            // A fixed jitter per case, so the dots of equal values stay apart and the page
            // stays the same bytes.
            let dy = ((k * 7) % 9) as f64 * 2.0 - 8.0;
            w!(
                out,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"{c}\" fill-opacity=\"0.8\">\
                 <title>{}: {:.2} mm</title></circle>\n",
                x(*value),
                cy + dy,
                escape(&case.id),
                value
            );
        }
    }
    w!(out, "</svg>\n");
}

fn truncate(s: &str, n: usize) -> String {
    if s.chars().count() <= n {
        s.to_owned()
    } else {
        format!("{}…", s.chars().take(n - 1).collect::<String>())
    }
}

/// Mean NI after 1, 2, …, the run's horizon actions (`[k - 1]`: after k). Not after 0: the
/// start's NI is no improvement but an artefact of the formula (1 for a flat start).
fn ni_series(r: &ReportRun<'_>) -> Vec<f64> {
    (1..=r.eval.horizon)
        .map(|k| {
            let v: Vec<f64> =
                r.cases.iter().filter_map(|c| c.after(k)).map(|m| m.ni as f64).collect();
            v.iter().sum::<f64>() / v.len().max(1) as f64
        })
        .collect()
}

fn ni_plot(out: &mut String, runs: &[ReportRun<'_>], labels: &[String]) {
    let (width, height, left, right, top, bottom) = (760.0, 320.0, 56.0, 230.0, 14.0, 46.0);
    let series: Vec<Vec<f64>> = runs.iter().map(ni_series).collect();
    let horizon = runs.iter().map(|r| r.eval.horizon).max().unwrap_or(1).max(1);
    let finite = || series.iter().flatten().copied().filter(|v| v.is_finite());
    let (lo, hi) = (finite().fold(0.0, f64::min), finite().fold(0.0, f64::max));
    let (lo, hi, step) = nice_axis(lo, hi.max(lo + 0.1), 5);
    // Action k at k; the half-step margins keep the first and last points off the frame.
    let x = |k: f64| left + (k - 0.5) / horizon as f64 * (width - left - right);
    let y = |v: f64| top + (hi - v.clamp(lo, hi)) / (hi - lo) * (height - top - bottom);
    w!(
        out,
        "<svg id=\"ni-plot\" xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" \
         height=\"{height}\" viewBox=\"0 0 {width} {height}\" role=\"img\" \
         aria-label=\"mean normalized improvement after each action per run\">\n"
    );
    for t in ticks(lo, hi, step) {
        w!(
            out,
            "<line x1=\"{left}\" x2=\"{:.1}\" y1=\"{1:.1}\" y2=\"{1:.1}\" stroke=\"{2}\"/>\
             <text x=\"{3}\" y=\"{4:.1}\" text-anchor=\"end\">{5}</text>\n",
            width - right,
            y(t),
            if t.abs() < step * 1e-6 { "#999" } else { "#e6e6e6" },
            left - 6.0,
            y(t) + 4.0,
            tick_label(t, step)
        );
    }
    let (_, _, xstep) = nice_axis(0.0, horizon as f64, horizon.min(10));
    let xstep = xstep.max(1.0);
    for t in ticks(0.0, horizon as f64, xstep).into_iter().filter(|t| *t >= 1.0) {
        w!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\n",
            x(t),
            height - bottom + 16.0,
            t as usize
        );
    }
    w!(
        out,
        "<line x1=\"{left}\" x2=\"{0:.1}\" y1=\"{1:.1}\" y2=\"{1:.1}\" stroke=\"#444\"/>\
         <text x=\"{2:.1}\" y=\"{3:.1}\" text-anchor=\"middle\">actions taken</text>\
         <text transform=\"translate(14 {4:.1}) rotate(-90)\" text-anchor=\"middle\">mean NI</text>\n",
        width - right,
        height - bottom,
        (left + width - right) / 2.0,
        height - 10.0,
        (top + height - bottom) / 2.0
    );
    for (i, (s, label)) in series.iter().zip(labels).enumerate() {
        let c = colour(i);
        let points: Vec<String> = s
            .iter()
            .enumerate()
            .map(|(k, v)| format!("{:.1},{:.1}", x((k + 1) as f64), y(*v)))
            .collect();
        w!(
            out,
            "<polyline fill=\"none\" stroke=\"{c}\" stroke-width=\"2\" points=\"{}\"/>\n",
            points.join(" ")
        );
        for (k, v) in (1..).zip(s) {
            w!(
                out,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3.5\" fill=\"{c}\"><title>{}: mean NI {:.3} \
                 after {k} actions</title></circle>\n",
                x(k as f64),
                y(*v),
                escape(label),
                v
            );
        }
        let ly = top + 8.0 + 20.0 * i as f64;
        w!(
            out,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"12\" height=\"12\" fill=\"{c}\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\">{}</text>\n",
            width - right + 12.0,
            ly - 10.0,
            width - right + 30.0,
            ly,
            escape(&truncate(label, 30))
        );
    }
    w!(out, "</svg>\n");
}

fn ni_table(out: &mut String, runs: &[ReportRun<'_>], labels: &[String]) {
    let horizon = runs.iter().map(|r| r.eval.horizon).max().unwrap_or(0);
    w!(out, "<table id=\"ni-per-horizon\">\n<thead><tr><th>mean NI after action</th>");
    for k in 1..=horizon {
        w!(out, "<th>{k}</th>");
    }
    w!(out, "</tr></thead>\n<tbody>\n");
    for (r, label) in runs.iter().zip(labels) {
        w!(out, "<tr><th>{}</th>", escape(label));
        let s = ni_series(r);
        for k in 1..=horizon {
            match s.get(k - 1) {
                Some(v) => w!(out, "<td class=\"n\">{}</td>", fixed(*v, 3)),
                None => w!(out, "<td></td>"),
            }
        }
        w!(out, "</tr>\n");
    }
    w!(out, "</tbody>\n</table>\n");
}

fn case_table(out: &mut String, runs: &[ReportRun<'_>], labels: &[String]) {
    w!(
        out,
        "<h2>Cases</h2>\n<p class=\"note\">One row per case of each run. Start: the actions \
         drawn (red dot: pick, green ring: place). Episode: the start and the state after each \
         action, looping. Click a column's header to sort by it; click again to reverse.</p>\n"
    );
    w!(
        out,
        "<table id=\"cases\" class=\"sortable\">\n<thead><tr>\
         <th data-key=\"run\" data-type=\"num\">run</th>\
         <th data-key=\"id\" data-type=\"text\">case</th>\
         <th>start + actions</th><th>goal</th><th>achieved</th><th>episode</th>"
    );
    for m in &METRICS {
        w!(out, "<th data-key=\"{0}\" data-type=\"num\" title=\"{0}\">{1}</th>", m.key, m.header);
    }
    w!(out, "</tr></thead>\n<tbody>\n");
    let mut row_index = 0;
    for (i, (r, label)) in runs.iter().zip(labels).enumerate() {
        for (c, media) in r.eval.cases.iter().zip(&r.cases) {
            let id = escape(&c.id);
            w!(
                out,
                "<tr data-i=\"{row_index}\"><td class=\"run\" data-v=\"{i}\"><span class=\"swatch\" \
                 style=\"background:{}\"></span>{}</td><td data-v=\"{id}\">{id}</td>",
                colour(i),
                escape(label)
            );
            for (what, mime, bytes) in [
                ("start", "image/png", &media.start_png),
                ("goal", "image/png", &media.goal_png),
                ("achieved", "image/png", &media.achieved_png),
                ("episode", "image/gif", &media.episode_gif),
            ] {
                w!(
                    out,
                    "<td><img src=\"{}\" alt=\"{what} of case {id}\" width=\"{THUMB_PX}\" \
                     height=\"{THUMB_PX}\"></td>",
                    data_uri(mime, bytes)
                );
            }
            for m in &METRICS {
                let v = (m.value)(c);
                w!(out, "<td class=\"n\" data-v=\"{v}\">{}</td>", fixed(v, m.decimals));
            }
            w!(out, "</tr>\n");
            row_index += 1;
        }
    }
    w!(out, "</tbody>\n</table>\n");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::JudgedOn;
    use crate::policy::Privilege;

    fn case(id: &str, mm: f32) -> CaseResult {
        CaseResult {
            id: id.to_owned(),
            particle_distance_mm: mm,
            particle_distance_sym_mm: mm,
            particle_distance_aligned_mm: mm,
            particle_distance_aligned_sym_mm: mm,
            ni: 0.5,
            coverage: 0.6,
            actions: 0,
            policy_ms: 1.0,
            sim_ms: 2.0,
            covered_area_m2: 0.05,
            goal_rotation_deg: 0.0,
            action_list: Vec::new(),
            subgoals: 0,
        }
    }

    fn metrics(ni: f32) -> EpisodeMetrics {
        EpisodeMetrics {
            particle_distance_mm: 1.0,
            particle_distance_sym_mm: 1.0,
            particle_distance_aligned_mm: 1.0,
            particle_distance_aligned_sym_mm: 1.0,
            covered_area_m2: 0.05,
            ni,
            coverage: 0.5,
        }
    }

    /// The results of `policy` on cases `ids` (id, distance mm).
    fn eval(policy: &str, ids: &[(&str, f32)]) -> Evaluation {
        let cases: Vec<CaseResult> = ids.iter().map(|(id, mm)| case(id, *mm)).collect();
        let summary = Summary::of(&cases, JudgedOn::ParticleDistance);
        Evaluation {
            suite: "fold-aligned".to_owned(),
            goals_dir: None,
            policy: policy.to_owned(),
            privileged: true,
            privileged_info: vec![Privilege::FullState],
            policy_config: None,
            horizon: 2,
            cases,
            summary,
            wall_s: 1.5,
            episodes: Vec::new(),
        }
    }

    /// `eval` with tiny stand-in pictures per case (the builder only embeds the bytes).
    fn run(eval: &Evaluation) -> ReportRun<'_> {
        let media = CaseMedia {
            start_png: b"start".to_vec(),
            goal_png: b"goal".to_vec(),
            achieved_png: b"achieved".to_vec(),
            episode_gif: b"gif".to_vec(),
            steps: vec![metrics(0.0), metrics(0.5)],
        };
        ReportRun {
            source: format!("{}.json", eval.policy),
            eval,
            cases: vec![media; eval.cases.len()],
        }
    }

    #[test]
    fn an_episode_is_drawn_as_pictures_that_decode() {
        use clothcorr_sim::{Arm, ClothMesh};
        use nalgebra::Point3;
        let mesh = ClothMesh::grid(8, 8, 0.02).unwrap();
        let flat = ClothState::flat(&mesh, 0.005);
        let action = PickPlace {
            arms: vec![Arm {
                pick: Point3::new(0.0, 0.0, 0.005),
                place: Point3::new(0.05, 0.0, 0.0),
            }],
        };
        let camera = PinholeCamera::fabricflownet();
        let states = [flat.clone(), flat.clone()];
        let steps = vec![metrics(0.0), metrics(0.1)];
        let media =
            CaseMedia::render(&camera, &mesh, &flat, &states, std::slice::from_ref(&action), steps)
                .unwrap();
        for png in [&media.start_png, &media.goal_png, &media.achieved_png] {
            let img = image::load_from_memory(png).unwrap();
            assert_eq!((img.width(), img.height()), (200, 200));
        }
        assert!(media.episode_gif.starts_with(b"GIF89a"));
        assert_ne!(media.start_png, media.achieved_png, "the start has the action drawn");
        let err = CaseMedia::render(&camera, &mesh, &flat, &states[..1], &[action], vec![])
            .unwrap_err()
            .to_string();
        assert!(err.contains("needs 2 states"), "{err}");
    }

    #[test]
    fn escapes_what_would_be_markup() {
        assert_eq!(
            escape(r#"<a href="x">Tom & 'Jerry'</a>"#),
            "&lt;a href=&quot;x&quot;&gt;Tom &amp; &#39;Jerry&#39;&lt;/a&gt;"
        );
        let html =
            build_html(&[run(&eval("<script>alert(1)</script>", &[("a&b\"", 3.0)]))]).unwrap();
        assert!(!html.contains("<script>alert"), "a label is escaped");
        assert!(html.contains("&lt;script&gt;alert(1)&lt;/script&gt;"));
        assert!(html.contains("data-v=\"a&amp;b&quot;\""), "a case id is escaped in attributes");
        assert!(!html.contains("a&b\""));
    }

    #[test]
    fn one_row_per_case_and_a_sortable_header_per_metric() {
        let (a, b) =
            (eval("random", &[("000", 3.0), ("001", 9.0)]), eval("oracle-replay", &[("000", 0.0)]));
        let html = build_html(&[run(&a), run(&b)]).unwrap();
        let body = &html[html.find("<table id=\"cases\"").unwrap()..];
        let body = &body[..body.find("</table>").unwrap()];
        assert_eq!(body.matches("<tr data-i=").count(), 3);
        for m in &METRICS {
            assert!(
                body.contains(&format!("<th data-key=\"{}\" data-type=\"num\"", m.key)),
                "{}",
                m.key
            );
        }
        assert!(body.contains("<th data-key=\"id\" data-type=\"text\""));
        assert!(html.contains("class=\"sortable\"") && html.contains("addEventListener('click'"));
        // Both runs in the summary, side by side; both plots.
        assert!(
            html.contains("<th>random on fold-aligned</th><th>oracle-replay on fold-aligned</th>")
        );
        assert!(html.contains("id=\"distance-plot\"") && html.contains("id=\"ni-plot\""));
    }

    #[test]
    fn pictures_are_data_uris_and_nothing_is_fetched() {
        let html = build_html(&[run(&eval("random", &[("000", 3.0)]))]).unwrap();
        let b64 = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
        assert!(html.contains(&format!("src=\"data:image/png;base64,{}\"", b64(b"start"))));
        assert!(html.contains(&format!("src=\"data:image/gif;base64,{}\"", b64(b"gif"))));
        assert_eq!(html.matches("<img ").count(), 4);
        assert_eq!(html.matches("src=\"data:").count(), 4);
        // The only URLs are the SVG namespace's, which is a name, not a fetch.
        assert_eq!(html.matches("://").count(), html.matches("http://www.w3.org/2000/svg").count());
        assert!(html.contains("default-src 'none'"));
    }

    #[test]
    fn ni_per_horizon_holds_a_stopped_episode_where_it_ended() {
        let mut e = eval("random", &[("000", 3.0), ("001", 3.0)]);
        e.horizon = 3;
        let mut r = run(&e);
        r.cases[0].steps = vec![metrics(0.0), metrics(0.2), metrics(0.4), metrics(0.6)];
        r.cases[1].steps = vec![metrics(0.0), metrics(1.0)];
        let s = ni_series(&r);
        assert_eq!(s.len(), 3);
        assert!((s[0] - 0.6).abs() < 1e-6 && (s[2] - 0.8).abs() < 1e-6, "{s:?}");
        let html = build_html(&[r]).unwrap();
        assert!(html.contains("<td class=\"n\">0.800</td></tr>"), "the table's last column");
    }

    #[test]
    fn refuses_no_runs_no_cases_a_wild_horizon_and_missing_pictures() {
        let err = build_html(&[]).unwrap_err().to_string();
        assert!(err.contains("clothcorr eval --json"), "{err}");
        let empty = eval("random", &[]);
        assert!(build_html(&[run(&empty)]).unwrap_err().to_string().contains("holds no cases"));
        let mut long = eval("random", &[("000", 1.0)]);
        long.horizon = MAX_HORIZON + 1;
        assert!(build_html(&[run(&long)]).unwrap_err().to_string().contains("horizon 1001"));
        long.horizon = 0;
        assert!(build_html(&[run(&long)]).unwrap_err().to_string().contains("1 to 1000"));
        let mut miscounted = eval("random", &[("000", 1.0)]);
        miscounted.cases[0].actions = 1;
        let err = build_html(&[run(&miscounted)]).unwrap_err().to_string();
        assert!(err.contains("1 actions, 0 in its list"), "{err}");
        let two = eval("random", &[("000", 1.0), ("001", 2.0)]);
        let mut short = run(&two);
        short.cases.pop();
        assert!(build_html(&[short]).unwrap_err().to_string().contains("sets of pictures"));
    }

    #[test]
    fn same_inputs_same_bytes_and_duplicate_runs_are_told_apart() {
        let (a, b) = (eval("random", &[("000", 3.0)]), eval("random", &[("000", 4.0)]));
        let runs = [run(&a), run(&b)];
        assert_eq!(build_html(&runs).unwrap(), build_html(&runs).unwrap());
        let labels = run_labels(&runs);
        assert_eq!(labels[0], "random on fold-aligned (random.json)");
    }

    #[test]
    fn axes_are_rounded() {
        assert_eq!(nice_axis(0.0, 87.0, 6), (0.0, 100.0, 20.0));
        let (lo, hi, step) = nice_axis(-0.72, 0.0, 5);
        assert!(lo <= -0.72 && hi >= 0.0 && step > 0.0, "{lo} {hi} {step}");
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.5), 2.5);
    }
}
