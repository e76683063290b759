//! A run's files: weights, the state a resume starts from, the loss curve as CSV and PNG.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{TrainConfig, TrainError, write_err, write_loss_png};

/// One row of a loss curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossRow {
    /// Steps done when the row was written.
    pub step: usize,
    /// Mean training loss over the steps since the previous row.
    pub train: f64,
    /// Validation loss (the same loss, unweighted for the flow net).
    pub val: f64,
    /// Validation score in words of the task: mean flow end-point error, mm (flow net), or
    /// mean distance of the predicted first pick to the nearest true pick, mm (pick nets).
    pub val_mm: f64,
    /// Seconds of training so far.
    pub seconds: f64,
}

/// The state a checkpoint records next to its weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    /// Steps done; a resumed run goes on from here.
    pub step: usize,
    /// The run's settings; a resume with others (but `steps`) is refused.
    pub config: TrainConfig,
    /// The dataset's folder; a resume on another is refused.
    pub data: PathBuf,
    /// Samples in the training split.
    pub train_samples: usize,
    /// Samples in the held-out split (validation scores the first
    /// [`TrainConfig::val_samples`] of them).
    pub val_samples: usize,
    /// One row per checkpoint.
    pub curve: Vec<LossRow>,
    /// Seconds of training up to the last checkpoint, summed over resumes.
    pub seconds: f64,
    /// CRC-32 of each weight file of the checkpoint, by file name (states written before the
    /// field, and runs without [`crate::SupervisedRun::weights`], have none).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub weights_crc: BTreeMap<String, u32>,
}

/// The paths of a run's files in `out`: weights, state, CSV, PNG.
pub fn run_files(out: &Path, name: &str) -> [PathBuf; 4] {
    [
        out.join(format!("{name}.safetensors")),
        out.join(format!("{name}_state.json")),
        out.join(format!("{name}_loss.csv")),
        out.join(format!("{name}_loss.png")),
    ]
}

/// Logs a checkpoint's row (`RUST_LOG=info`), adds it to the curve and rewrites the run's state,
/// CSV and PNG beside the weights (which the caller has just saved), so a resumed run and a
/// reader see the same curve.
pub(crate) fn record_checkpoint(
    run: &str,
    state: &mut TrainState,
    row: LossRow,
    state_path: &Path,
    csv_path: &Path,
    png_path: &Path,
) -> Result<(), TrainError> {
    tracing::info!(step = row.step, train = row.train, val = row.val, val_mm = row.val_mm, run);
    let row = LossRow {
        train: clothcorr_io::json_stable(row.train),
        val: clothcorr_io::json_stable(row.val),
        val_mm: clothcorr_io::json_stable(row.val_mm),
        seconds: clothcorr_io::json_stable(row.seconds),
        ..row
    };
    state.curve.push(row);
    state.seconds = row.seconds;
    save_state(state_path, state)?;
    write_csv(csv_path, &state.curve)?;
    write_loss_png(png_path, &state.curve).map_err(write_err(png_path))
}

fn save_state(path: &Path, state: &TrainState) -> Result<(), TrainError> {
    let text =
        serde_json::to_string_pretty(state).map_err(|e| TrainError::Config(e.to_string()))?;
    clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
        .map_err(write_err(path))
}

fn load_state(path: &Path) -> Result<Option<TrainState>, TrainError> {
    match std::fs::read_to_string(path) {
        Ok(t) => serde_json::from_str(&t)
            .map(Some)
            .map_err(|e| TrainError::Checkpoint { path: path.to_owned(), problem: e.to_string() }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(TrainError::Checkpoint { path: path.to_owned(), problem: e.to_string() }),
    }
}

fn write_csv(path: &Path, curve: &[LossRow]) -> Result<(), TrainError> {
    let mut text = String::from("step,train_loss,val_loss,val_mm,seconds\n");
    for r in curve {
        text.push_str(&format!(
            "{},{:.6e},{:.6e},{:.4},{:.1}\n",
            r.step, r.train, r.val, r.val_mm, r.seconds
        ));
    }
    clothcorr_io::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()))
        .map_err(write_err(path))
}

/// Resumes `state` from `state_path` if there is one made with the same data and settings
/// (other than `steps`); else a fresh state.
pub(crate) fn resume_or_start(
    state_path: &Path,
    config: &TrainConfig,
    data: &Path,
    train: usize,
    val: usize,
) -> Result<TrainState, TrainError> {
    if let Some(old) = load_state(state_path)? {
        let same = TrainConfig { steps: config.steps, ..old.config.clone() } == *config;
        if !same || old.data != data {
            return Err(TrainError::Checkpoint {
                path: state_path.to_owned(),
                problem: format!(
                    "made with other settings or data ({:?} on {}); use another --out",
                    old.config,
                    old.data.display()
                ),
            });
        }
        return Ok(TrainState { config: config.clone(), ..old });
    }
    Ok(TrainState {
        step: 0,
        config: config.clone(),
        data: data.to_owned(),
        train_samples: train,
        val_samples: val,
        curve: Vec::new(),
        seconds: 0.0,
        weights_crc: BTreeMap::new(),
    })
}

/// `FILE.prev`: where a checkpoint keeps the previous version of weight file `FILE`.
fn previous(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".prev");
    PathBuf::from(name)
}

fn file_key(path: &Path) -> String {
    path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
}

fn crc_of(path: &Path) -> std::io::Result<u32> {
    Ok(crc32fast::hash(&std::fs::read(path)?))
}

/// CRC-32 of each of `files`, by file name.
pub(crate) fn weights_crc(files: &[PathBuf]) -> Result<BTreeMap<String, u32>, TrainError> {
    files.iter().map(|f| Ok((file_key(f), crc_of(f).map_err(write_err(f))?))).collect()
}

/// Keeps each existing weight file as `FILE.prev` (a hard link, so nothing is copied; the
/// atomic write then renames the new file over `FILE`, leaving the link on the old one).
pub(crate) fn keep_previous_weights(files: &[PathBuf]) -> Result<(), TrainError> {
    for f in files.iter().filter(|f| f.is_file()) {
        let prev = previous(f);
        match std::fs::remove_file(&prev) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(write_err(&prev)(e)),
        }
        // A file system without hard links gets a copy.
        if std::fs::hard_link(f, &prev).is_err() {
            std::fs::copy(f, &prev).map_err(write_err(&prev))?;
        }
    }
    Ok(())
}

/// Removes the `FILE.prev` copies once the state that goes with the new weights is written.
pub(crate) fn drop_previous_weights(files: &[PathBuf]) -> Result<(), TrainError> {
    for prev in files.iter().map(|f| previous(f)) {
        match std::fs::remove_file(&prev) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(write_err(&prev)(e)),
        }
    }
    Ok(())
}

/// Makes the weight files those `state` recorded: a file whose CRC-32 is not the state's (the
/// run was killed after writing it, before the state) is replaced by its `FILE.prev` when
/// that is the state's; then the `.prev` copies go. A state without CRCs is taken as it is.
pub(crate) fn restore_checkpoint_weights(
    state: &TrainState,
    files: &[PathBuf],
    state_path: &Path,
) -> Result<(), TrainError> {
    for f in files {
        let Some(&want) = state.weights_crc.get(&file_key(f)) else { continue };
        if crc_of(f).ok() == Some(want) {
            continue;
        }
        let prev = previous(f);
        if crc_of(&prev).ok() != Some(want) {
            return Err(TrainError::Checkpoint {
                path: state_path.to_owned(),
                problem: format!(
                    "{} is not the weights of step {} and no copy of those is left",
                    f.display(),
                    state.step
                ),
            });
        }
        tracing::warn!(
            "{} is newer than {} (a run stopped between the two); resuming from step {} with \
             its weights, {}",
            f.display(),
            state_path.display(),
            state.step,
            prev.display()
        );
        std::fs::rename(&prev, f).map_err(write_err(f))?;
    }
    drop_previous_weights(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Kills and resumes rewrote a checkpoint's rows 1 ulp off (198.62811267375946 read back
    /// as …943), so a resumed run's curve was not the one it had written.
    #[test]
    fn rows_read_back_to_the_bits_they_were_written_with() {
        let dir = tempfile::tempdir().unwrap();
        let [_, state_path, csv, png] = run_files(dir.path(), "r");
        let config = TrainConfig::default();
        let mut state = resume_or_start(&state_path, &config, dir.path(), 4, 2).unwrap();
        let row = LossRow {
            step: 2,
            train: 1.5220578908920288,
            val: 0.7752330303192139,
            val_mm: 198.62811267375946,
            seconds: 0.146880907,
        };
        record_checkpoint("r", &mut state, row, &state_path, &csv, &png).unwrap();
        let written = state.curve[0];
        assert!((written.val_mm - row.val_mm).abs() < 1e-12);
        for _ in 0..3 {
            let again = resume_or_start(&state_path, &config, dir.path(), 4, 2).unwrap();
            assert_eq!(again.curve[0].val_mm.to_bits(), written.val_mm.to_bits());
            save_state(&state_path, &again).unwrap();
        }
        let mut x = 0.1f64;
        for _ in 0..2000 {
            x = (x * 1.618_033_988_749_895 + 0.377) % 1000.0;
            let v = clothcorr_io::json_stable(x);
            assert!((v - x).abs() <= 1e-12 * x.abs());
            let back: f64 = serde_json::from_str(&serde_json::to_string(&v).unwrap()).unwrap();
            assert_eq!(back.to_bits(), v.to_bits(), "{x}");
        }
    }
}
