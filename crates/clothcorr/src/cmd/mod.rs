//! One module per subcommand group.
pub mod demo;
pub mod eval;
pub mod r#gen;
pub mod interrupt;
pub mod plan;
pub mod policy;
pub mod sim;
pub mod suite;
pub mod train;
pub mod train_hac;
pub mod vision;

/// A command-line number that must be finite: `NaN` and `inf` are refused while parsing, with
/// the flag named by clap, instead of surfacing later as bad coordinates or a NaN report.
pub fn finite_f32(s: &str) -> Result<f32, String> {
    finite_f64(s)
        .map(|v| v as f32)
        .and_then(|v| if v.is_finite() { Ok(v) } else { Err(format!("{s} is beyond f32's range")) })
}

/// [`finite_f32`] for `f64` flags.
pub fn finite_f64(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("{s} is not a finite number; pass a finite value")),
        Err(e) => Err(format!("{s}: {e}")),
    }
}
