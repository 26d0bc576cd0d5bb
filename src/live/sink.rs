//! Where fixes go: the pipeline hands every fix (or no-fix) to each sink in turn.

use std::io::Write;

use crate::locate::{Fix, FixQuality};
pub use crate::scan_path::NoFixReason;

/// One output of the pipeline.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LiveFix {
    /// Scan sequence number (None for events without a scan, such as sensor silence).
    pub scan: Option<u64>,
    /// Wall-clock time of the scan's last packet (or of the event), microseconds since the Unix epoch.
    pub time_unix_us: u64,
    /// The position, or why there is none.
    pub fix: Result<Fix, NoFixReason>,
    /// From the scan's last packet to this fix leaving the estimator, before the outputs (ms).
    pub latency_ms: Option<f64>,
    /// For a tracked fix: its motion and the state of the corrections.
    pub track: Option<TrackInfo>,
}

/// What the tracker adds to a fix.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrackInfo {
    /// Velocity in the body frame: forward, left (m/s).
    pub velocity_body: [f64; 2],
    /// Variance of each velocity component ((m/s)^2).
    pub velocity_variance: f64,
    /// Yaw rate, counter-clockwise (rad/s).
    pub yaw_rate: f64,
    /// Re-localisations so far (wraps).
    pub resets: u8,
    /// Scan of the global fix last applied, and how long before this scan it was taken (s).
    pub correction_scan: u64,
    /// Age of that correction (s).
    pub correction_age_s: f64,
    /// Distance travelled since it (m).
    pub since_correction_m: f64,
}

impl LiveFix {
    /// True for a position a consumer may use.
    pub fn is_fix(&self) -> bool {
        self.fix.is_ok()
    }

    /// The quality of a fix.
    pub fn quality(&self) -> Option<FixQuality> {
        self.fix.as_ref().ok().map(|f| f.quality)
    }
}

/// A consumer of fixes (an autopilot link, a log).
pub trait FixSink: Send {
    /// Short name for logs.
    fn name(&self) -> &str;
    /// Deliver one fix or no-fix.
    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()>;
}

/// JSON lines, one object per fix, to any writer (a file, stdout).
pub struct JsonLines<W: Write + Send> {
    out: W,
}

impl<W: Write + Send> JsonLines<W> {
    /// Write to `out`.
    pub fn new(out: W) -> Self {
        JsonLines { out }
    }
}

impl<W: Write + Send> FixSink for JsonLines<W> {
    fn name(&self) -> &str {
        "json-lines"
    }

    fn send(&mut self, fix: &LiveFix) -> std::io::Result<()> {
        serde_json::to_writer(&mut self.out, fix)?;
        self.out.write_all(b"\n")?;
        self.out.flush()
    }
}
