//! A recorded capture replayed as a payload source: pcap/pcapng filtered by UDP port, or raw
//! back-to-back 1206-byte payloads, as fast as possible or at the recorded pace.

use std::fs::File;
use std::io::BufReader;
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::packet::DATA_PACKET_LEN;
use super::pcap::{PcapReplay, RawReplay, ReplayError, ReplayStats};
use super::source::{is_set, CaptureError, PayloadSource, Received, SourceError, SourceStats, STOP_CHECK};

/// Warnings of one kind a replay writes; later ones are only counted ([`SourceStats`]).
const WARNINGS: u64 = 5;

/// A replay wait at least this long is logged (it explains a replay that seems to hang).
const LONG_WAIT: Duration = Duration::from_secs(1);

/// How fast a recording is replayed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// As fast as the consumer reads.
    AsFastAsPossible,
    /// At the recorded pace times `speed` (2.0 = twice as fast). Raw files have no capture times:
    /// they are paced by `raw_period`. A gap of the recorded time over `max_gap`, and any step
    /// back, is not waited for: the payload after it plays at once and the pacing goes on from it.
    Recorded {
        /// Speed-up factor, within [`Pace::SPEED`].
        speed: f64,
        /// Spacing of raw-file payloads.
        raw_period: Duration,
        /// Longest gap of the recorded time waited for, within [`Pace::MAX_GAP_S`].
        max_gap: Duration,
    },
}

impl Pace {
    /// Accepted speed-up factors: from 0.01 (a VLP-16 packet every 0.13 s; slower is no replay)
    /// to 1000 (4 s of capture in 4 ms, beyond what any pipeline takes in).
    pub const SPEED: RangeInclusive<f64> = 0.01..=1000.0;
    /// Accepted gap limits (s): from 0.1 (a revolution at 10 Hz; a sensor's packets are at most
    /// 1.3 ms apart) to a day.
    pub const MAX_GAP_S: RangeInclusive<f64> = 0.1..=86_400.0;
    /// The default gap limit (s): a capture paused or spliced (a stop of the recording, files
    /// merged) plays on at once; a few lost revolutions are still waited for.
    pub const DEFAULT_MAX_GAP_S: f64 = 2.0;

    /// Refuses a speed or gap limit out of range.
    pub fn check(&self) -> Result<(), String> {
        let Pace::Recorded { speed, max_gap, .. } = *self else { return Ok(()) };
        let (speeds, gaps) = (Pace::SPEED, Pace::MAX_GAP_S);
        if !speeds.contains(&speed) {
            return Err(format!("replay speed {speed:?} is out of range, {} to {}", speeds.start(), speeds.end()));
        }
        if !gaps.contains(&max_gap.as_secs_f64()) {
            return Err(format!(
                "replay gap limit {:?} s is out of range, {} to {} s",
                max_gap.as_secs_f64(),
                gaps.start(),
                gaps.end()
            ));
        }
        Ok(())
    }
}

enum Reader {
    Pcap(Box<PcapReplay<File>>),
    Raw(Box<RawReplay<BufReader<File>>>),
}

/// File extensions of files that must be pcap or pcapng (anything else without a capture's magic
/// number is read as raw payloads).
const CAPTURE_EXTENSIONS: [&str; 3] = ["pcap", "pcapng", "cap"];

/// A recorded capture replayed as a payload source.
///
/// Paced ([`Pace::Recorded`]), it waits in slices of at most [`STOP_CHECK`] and ends with
/// [`SourceError::Stopped`] once its stop flag ([`Capture::stop_on`]) is set; skipped gaps and
/// backward jumps are warned about (the first few) and counted ([`PayloadSource::stats`]).
///
/// A torn tail (the file ends inside its last record, or raw payloads end with a partial one) is
/// logged as a warning and counted in `torn_tails`; everything before it is used. A corrupt capture
/// is an error naming the file and the record. A capture whose first pass yields no payload at all
/// is an error saying what it holds instead (no records, an unsupported link type, datagrams to
/// other ports, ...).
pub struct Capture {
    path: PathBuf,
    port: u16,
    pace: Pace,
    looping: bool,
    reader: Reader,
    payload: Vec<u8>,
    /// When the pacing started, by the wall clock and by the recorded time.
    started: Option<(Instant, Duration)>,
    /// The recorded time of the previous payload of this pass.
    previous: Option<Duration>,
    raw_index: u64,
    delivered: u64,
    other_ports: (u64, Option<u16>),
    stats: SourceStats,
    stop: Option<Arc<AtomicBool>>,
    /// Times the capture was restarted from its beginning.
    pub loops: u64,
    /// Torn tails met (one per pass over a capture with one).
    pub torn_tails: u64,
}

fn open_reader(path: &Path) -> Result<Reader, SourceError> {
    let capture_error = |error| SourceError::Capture { path: path.to_path_buf(), error };
    let must_be_capture = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| CAPTURE_EXTENSIONS.iter().any(|c| e.eq_ignore_ascii_case(c)));
    match PcapReplay::open(path) {
        Ok(replay) => Ok(Reader::Pcap(Box::new(replay))),
        Err(e @ (ReplayError::UnknownFormat(_) | ReplayError::TooShort(_))) if must_be_capture => {
            Err(capture_error(CaptureError::Replay(e)))
        }
        Err(ReplayError::UnknownFormat(_) | ReplayError::TooShort(_)) => RawReplay::open(path)
            .map(|raw| Reader::Raw(Box::new(raw)))
            .map_err(|error| SourceError::Open { path: path.to_path_buf(), error }),
        Err(ReplayError::Io(error)) => Err(SourceError::Open { path: path.to_path_buf(), error }),
        Err(e) => Err(capture_error(CaptureError::Replay(e))),
    }
}

/// What a capture that yielded no payload holds instead.
fn nothing_usable(stats: &ReplayStats, port: u16, other_ports: (u64, Option<u16>)) -> String {
    let torn = if stats.torn_tail.is_some() { " (and a torn one)" } else { "" };
    if stats.frames == 0 {
        return if stats.records == 0 {
            format!("no packet records after the file header{torn}")
        } else {
            format!("no packet records among its {} records{torn}", stats.records)
        };
    }
    if let (Some(link), true) = (stats.unsupported_link, stats.unsupported == stats.frames) {
        return format!(
            "link type {link} is not supported ({} frames; supported: Ethernet, Linux cooked capture (SLL, SLL2), \
             BSD loopback, raw IPv4)",
            stats.frames
        );
    }
    if let (n, Some(first)) = other_ports {
        return format!("no UDP datagram to port {port}: {n} to other ports, the first to {first} (set the port)");
    }
    format!(
        "no UDP datagram in {} frames ({} not IPv4, {} not UDP, {} IP fragments, {} malformed, {} unsupported)",
        stats.frames, stats.not_ipv4, stats.not_udp, stats.fragments, stats.malformed, stats.unsupported
    )
}

impl Capture {
    /// Open `path` (pcap/pcapng by magic number; anything else as raw payloads, unless its name
    /// ends in .pcap, .pcapng or .cap) as fast as possible.
    pub fn open(path: &Path, port: u16) -> Result<Self, SourceError> {
        Capture::open_with(path, port, Pace::AsFastAsPossible, false)
    }

    /// Open with a pace (refused out of range) and an optional endless loop.
    pub fn open_with(path: &Path, port: u16, pace: Pace, looping: bool) -> Result<Self, SourceError> {
        pace.check().map_err(SourceError::Pace)?;
        Ok(Capture {
            path: path.to_path_buf(),
            port,
            pace,
            looping,
            reader: open_reader(path)?,
            payload: Vec::with_capacity(65_536),
            started: None,
            previous: None,
            raw_index: 0,
            delivered: 0,
            other_ports: (0, None),
            stats: SourceStats::default(),
            stop: None,
            loops: 0,
            torn_tails: 0,
        })
    }

    /// End a paced wait with [`SourceError::Stopped`] once `stop` is set.
    pub fn stop_on(mut self, stop: Arc<AtomicBool>) -> Self {
        self.stop = Some(stop);
        self
    }

    fn error(&self, error: CaptureError) -> SourceError {
        SourceError::Capture { path: self.path.clone(), error }
    }

    /// Read the next payload into `self.payload`; returns its recorded time, or None at the end.
    fn read_next(&mut self) -> Result<Option<Duration>, SourceError> {
        let found = match &mut self.reader {
            Reader::Pcap(replay) => loop {
                match replay.next_datagram() {
                    None => break None,
                    Some(Err(e)) => {
                        return Err(SourceError::Capture { path: self.path.clone(), error: CaptureError::Replay(e) })
                    }
                    Some(Ok(d)) if d.dst_port == self.port => {
                        self.payload.clear();
                        self.payload.extend_from_slice(d.payload);
                        break Some(d.timestamp);
                    }
                    Some(Ok(d)) => {
                        self.other_ports.0 += 1;
                        self.other_ports.1.get_or_insert(d.dst_port);
                    }
                }
            },
            Reader::Raw(raw) => match raw.next_payload() {
                None => None,
                Some(Err(e)) => return Err(self.error(CaptureError::Replay(ReplayError::Io(e)))),
                Some(Ok(p)) => {
                    self.payload.clear();
                    self.payload.extend_from_slice(p);
                    let period = match self.pace {
                        Pace::Recorded { raw_period, .. } => raw_period,
                        Pace::AsFastAsPossible => Duration::ZERO,
                    };
                    self.raw_index += 1;
                    Some(period * (self.raw_index - 1) as u32)
                }
            },
        };
        match found {
            Some(t) => {
                self.delivered += 1;
                Ok(Some(t))
            }
            None => self.end_of_pass().map(|()| None),
        }
    }

    /// At the end of a pass: warn about a torn tail (once), refuse a first pass that gave nothing.
    fn end_of_pass(&mut self) -> Result<(), SourceError> {
        let path = self.path.display();
        let torn = match &self.reader {
            Reader::Pcap(replay) => replay.stats().torn_tail.map(|t| {
                let complete = replay.stats().records;
                format!("the last record (record {}) is {} bytes short ({} of {}); the {complete} complete records before it are used",
                    t.record, t.expected.saturating_sub(t.have), t.have, t.expected)
            }),
            Reader::Raw(raw) => (raw.trailing_bytes() > 0).then(|| {
                format!("the last payload is {} bytes short ({} of {DATA_PACKET_LEN}); the {} complete payloads before it are used",
                    DATA_PACKET_LEN - raw.trailing_bytes(), raw.trailing_bytes(), raw.payloads())
            }),
        };
        let first_pass_empty = self.loops == 0 && self.delivered == 0;
        if let Some(message) = torn {
            self.torn_tails += 1;
            if self.loops == 0 && !first_pass_empty {
                log::warn!("capture {path}: torn tail: {message}");
            }
        }
        if !first_pass_empty {
            return Ok(());
        }
        let why = match &self.reader {
            Reader::Pcap(replay) => nothing_usable(replay.stats(), self.port, self.other_ports),
            Reader::Raw(raw) => format!(
                "not a pcap or pcapng file, and shorter than one {DATA_PACKET_LEN}-byte payload ({} bytes)",
                raw.trailing_bytes()
            ),
        };
        Err(self.error(CaptureError::Empty(why)))
    }

    /// Waits until the payload recorded at `recorded` is due. After a skipped gap or a step back
    /// (and at the first payload of a pass) the pacing starts afresh at it.
    fn wait_for(&mut self, recorded: Duration) -> Result<(), SourceError> {
        let Pace::Recorded { speed, max_gap, .. } = self.pace else { return Ok(()) };
        let previous = self.previous.replace(recorded);
        let step = previous.map(|p| (recorded.checked_sub(p), p.saturating_sub(recorded)));
        let afresh = match step {
            None => true,
            Some((None, back)) => {
                self.stats.backward_jumps += 1;
                let n = self.stats.backward_jumps;
                if n <= WARNINGS {
                    log::warn!(
                        "capture {}: the recorded time jumps backward {back:?}: played at once, paced from there{}",
                        self.path.display(),
                        if n == WARNINGS { " (further backward jumps are only counted)" } else { "" }
                    );
                }
                true
            }
            Some((Some(gap), _)) if gap > max_gap => {
                self.stats.gaps_skipped += 1;
                self.stats.skipped_s += gap.as_secs_f64();
                let n = self.stats.gaps_skipped;
                if n <= WARNINGS {
                    log::warn!(
                        "capture {}: a timestamp gap of {:.1} s, over source.max_gap_s ({:.1} s): skipped{}",
                        self.path.display(),
                        gap.as_secs_f64(),
                        max_gap.as_secs_f64(),
                        if n == WARNINGS { " (further gaps are only counted)" } else { "" }
                    );
                }
                true
            }
            Some(_) => false,
        };
        let (wall0, rec0) = match self.started {
            Some(start) if !afresh => start,
            _ => {
                self.started = Some((Instant::now(), recorded));
                return Ok(());
            }
        };
        let due = wall0 + recorded.saturating_sub(rec0).div_f64(speed);
        let mut logged = false;
        loop {
            let Some(left) = due.checked_duration_since(Instant::now()).filter(|l| !l.is_zero()) else {
                return Ok(());
            };
            if is_set(&self.stop) {
                return Err(SourceError::Stopped);
            }
            if !logged && left >= LONG_WAIT {
                logged = true;
                log::info!(
                    "capture {}: waiting {:.1} s for the next payload (a gap of the recorded time under source.max_gap_s)",
                    self.path.display(),
                    left.as_secs_f64()
                );
            }
            std::thread::sleep(left.min(STOP_CHECK));
        }
    }
}

impl PayloadSource for Capture {
    fn next_payload(&mut self) -> Result<Option<Received<'_>>, SourceError> {
        let recorded = match self.read_next()? {
            Some(t) => t,
            None if self.looping => {
                self.reader = open_reader(&self.path)?;
                self.started = None;
                self.previous = None;
                self.raw_index = 0;
                self.loops += 1;
                match self.read_next()? {
                    Some(t) => t,
                    None => return Ok(None),
                }
            }
            None => return Ok(None),
        };
        self.wait_for(recorded)?;
        Ok(Some(Received { payload: &self.payload, timestamp: recorded }))
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::source::{SourceError, DATA_PORT, STOP_CHECK};
    use std::sync::atomic::Ordering;

    /// A pcap of Ethernet/IPv4/UDP frames to `port`, all at 1 s.
    fn pcap_to_port(port: u16, frames: usize) -> Vec<u8> {
        pcap_at(port, &vec![(1, 0); frames])
    }

    /// A pcap of Ethernet/IPv4/UDP frames to `port`, one at each (seconds, microseconds).
    fn pcap_at(port: u16, times: &[(u32, u32)]) -> Vec<u8> {
        let mut out = vec![0xd4, 0xc3, 0xb2, 0xa1, 2, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xff, 0xff, 0, 0, 1, 0, 0, 0];
        for &(secs, micros) in times {
            let mut frame = vec![0xff; 12];
            frame.extend_from_slice(&[
                0x08, 0x00, 0x45, 0, 0, 48, 0, 0, 0x40, 0, 64, 17, 0, 0, 10, 0, 0, 1, 10, 0, 0, 2,
            ]);
            frame.extend_from_slice(&1u16.to_be_bytes());
            frame.extend_from_slice(&port.to_be_bytes());
            frame.extend_from_slice(&28u16.to_be_bytes());
            frame.extend_from_slice(&[0; 22]);
            for v in [secs, micros, frame.len() as u32, frame.len() as u32] {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.extend_from_slice(&frame);
        }
        out
    }

    #[test]
    fn a_capture_without_data_payloads_says_what_it_holds() {
        let dir = std::env::temp_dir().join(format!("capture-ports-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("other-port.pcap");
        std::fs::write(&path, pcap_to_port(2369, 3)).unwrap();
        let mut capture = Capture::open(&path, DATA_PORT).unwrap();
        let message = capture.next_payload().expect_err("nothing usable").to_string();
        let expected = format!(
            "capture {}: no UDP datagram to port 2368: 3 to other ports, the first to 2369 (set the port)",
            path.display()
        );
        assert_eq!(message, expected);
        let mut right_port = Capture::open(&path, 2369).unwrap();
        assert_eq!(right_port.next_payload().unwrap().unwrap().payload.len(), 20);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn raw_capture_replays_paced_and_loops() {
        let dir = std::env::temp_dir().join(format!("capture-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("raw.bin");
        std::fs::write(&path, vec![0u8; 1206 * 3]).unwrap();
        let pace = Pace::Recorded { speed: 1.0, raw_period: Duration::from_millis(5), max_gap: Duration::from_secs(2) };
        let mut capture = Capture::open_with(&path, DATA_PORT, pace, true).unwrap();
        let start = Instant::now();
        for _ in 0..7 {
            assert_eq!(capture.next_payload().unwrap().unwrap().payload.len(), 1206);
        }
        assert_eq!(capture.loops, 2);
        assert!(start.elapsed() >= Duration::from_millis(10), "pacing must wait between payloads");
        let mut once = Capture::open(&path, DATA_PORT).unwrap();
        let mut n = 0;
        while once.next_payload().unwrap().is_some() {
            n += 1;
        }
        assert_eq!(n, 3);
        std::fs::remove_dir_all(dir).unwrap();
    }

    fn paced(max_gap_s: u64) -> Pace {
        Pace::Recorded { speed: 1.0, raw_period: Duration::ZERO, max_gap: Duration::from_secs(max_gap_s) }
    }

    fn temp_capture(name: &str, times: &[(u32, u32)]) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("capture-pace-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("capture.pcap");
        std::fs::write(&path, pcap_at(DATA_PORT, times)).unwrap();
        path
    }

    /// A gap over the limit is skipped and a step back played at once, both counted; the payloads
    /// keep their recorded times.
    #[test]
    fn gaps_and_backward_jumps_are_counted_not_waited_for() {
        let path = temp_capture("gaps", &[(1, 0), (1, 1000), (10_801, 1000), (5, 0), (5, 1000)]);
        let mut capture = Capture::open_with(&path, DATA_PORT, paced(2), false).unwrap();
        let mut times = Vec::new();
        while let Some(r) = capture.next_payload().unwrap() {
            times.push(r.timestamp.as_secs_f64());
        }
        assert_eq!(times, [1.0, 1.001, 10_801.001, 5.0, 5.001]);
        let stats = capture.stats();
        assert_eq!((stats.gaps_skipped, stats.backward_jumps), (1, 1));
        assert!((stats.skipped_s - 10_800.0).abs() < 1e-6, "{stats:?}");
        assert_eq!(stats.to_string(), "1 timestamp gap skipped (10800.0 s), 1 backward jump of the recorded time");
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    /// A replay waiting for a payload 3 h away (under its gap limit) ends when its stop flag is set.
    #[test]
    fn a_paced_wait_ends_at_the_stop_flag() {
        let path = temp_capture("stop", &[(1, 0), (10_801, 0)]);
        let stop = Arc::new(AtomicBool::new(false));
        let mut capture = Capture::open_with(&path, DATA_PORT, paced(86_400), false).unwrap().stop_on(stop.clone());
        assert!(capture.next_payload().unwrap().is_some());
        let (done, waited) = std::sync::mpsc::channel();
        std::thread::spawn(move || done.send(capture.next_payload().map(|r| r.is_some())));
        std::thread::sleep(STOP_CHECK * 2);
        stop.store(true, Ordering::Relaxed);
        // Generous: without the flag the wait is 3 h.
        let got = waited.recv_timeout(Duration::from_secs(10)).expect("the wait did not end at the stop flag");
        assert!(matches!(got, Err(SourceError::Stopped)), "{got:?}");
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn a_pace_out_of_range_is_refused() {
        let path = temp_capture("range", &[(1, 0)]);
        for (pace, says) in [
            (
                Pace::Recorded { speed: 1e-300, raw_period: Duration::ZERO, max_gap: Duration::from_secs(2) },
                "speed 1e-300",
            ),
            (
                Pace::Recorded { speed: f64::NAN, raw_period: Duration::ZERO, max_gap: Duration::from_secs(2) },
                "speed NaN",
            ),
            (paced(0), "gap limit 0.0 s"),
        ] {
            let err = Capture::open_with(&path, DATA_PORT, pace, false).err().expect("refused").to_string();
            assert!(err.contains(says), "{err}");
        }
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }
}
