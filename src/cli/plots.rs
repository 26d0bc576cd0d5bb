//! The PNG plots of the evaluation commands: drawn with the `lab` feature (plotters), else only the
//! CSV files are written and the log says so.

use std::path::Path;

use crate::eval::{PrPoint, QueryOutcome};

/// `eval --plots`: the CDF, precision-recall and distance plots into `dir`.
pub(crate) fn evaluation(dir: &Path, outcomes: &[QueryOutcome], curve: &[PrPoint]) {
    #[cfg(feature = "lab")]
    match crate::eval::write_plots(dir, outcomes, curve) {
        Ok(files) => {
            log::info!("plots: {}", files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>().join(", "))
        }
        Err(e) => log::warn!("CSV written, PNG plots not: {e}"),
    }
    #[cfg(not(feature = "lab"))]
    {
        let _ = (outcomes, curve);
        log::warn!("CSV written into {}, PNG plots not: built without the lab feature", dir.display());
    }
}

/// `track-eval --plots`: the trajectory (truth, and ours coloured by error up to `red_m`) into `path`.
pub(crate) fn trajectory(path: &Path, truth: &[(f64, f64)], ours: &[(f64, f64, f64)], red_m: f64) {
    #[cfg(feature = "lab")]
    match crate::eval::write_trajectory(path, truth, ours, red_m) {
        Ok(()) => log::info!("plot: {}", path.display()),
        Err(e) => log::warn!("track.csv written, {} not: {e}", path.display()),
    }
    #[cfg(not(feature = "lab"))]
    {
        let _ = (truth, ours, red_m);
        log::warn!("track.csv written, {} not: built without the lab feature", path.display());
    }
}
