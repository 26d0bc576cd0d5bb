//! Where fixes go: the pipeline hands every fix (or no-fix) to each sink in turn.

use std::io::Write;

use crate::fix::{Fix, FixQuality};
pub use crate::localizer::NoFixReason;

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
