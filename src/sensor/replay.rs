//! A recorded capture replayed as a payload source: pcap/pcapng filtered by UDP port, or raw
//! back-to-back 1206-byte payloads, as fast as possible or at the recorded pace.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::packet::DATA_PACKET_LEN;
use super::pcap::{PcapReplay, RawReplay, ReplayError, ReplayStats};
use super::source::{CaptureError, PayloadSource, Received, SourceError};

/// How fast a recording is replayed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// As fast as the consumer reads.
    AsFastAsPossible,
    /// At the recorded pace times `speed` (2.0 = twice as fast). Raw files have no capture times:
    /// they are paced by `raw_period`.
    Recorded {
        /// Speed-up factor (> 0).
        speed: f64,
        /// Spacing of raw-file payloads.
        raw_period: Duration,
    },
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
    started: Option<(Instant, Duration)>,
    raw_index: u64,
    delivered: u64,
    other_ports: (u64, Option<u16>),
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

    /// Open with a pace and an optional endless loop.
    pub fn open_with(path: &Path, port: u16, pace: Pace, looping: bool) -> Result<Self, SourceError> {
        Ok(Capture {
            path: path.to_path_buf(),
            port,
            pace,
            looping,
            reader: open_reader(path)?,
            payload: Vec::with_capacity(65_536),
            started: None,
            raw_index: 0,
            delivered: 0,
            other_ports: (0, None),
            loops: 0,
            torn_tails: 0,
        })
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

    fn wait_for(&mut self, recorded: Duration) {
        let Pace::Recorded { speed, .. } = self.pace else { return };
        let (wall0, rec0) = *self.started.get_or_insert((Instant::now(), recorded));
        let due = recorded.saturating_sub(rec0).div_f64(speed.max(1e-6));
        let elapsed = wall0.elapsed();
        if due > elapsed {
            std::thread::sleep(due - elapsed);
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
                self.raw_index = 0;
                self.loops += 1;
                match self.read_next()? {
                    Some(t) => t,
                    None => return Ok(None),
                }
            }
            None => return Ok(None),
        };
        self.wait_for(recorded);
        Ok(Some(Received { payload: &self.payload, timestamp: recorded }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::source::DATA_PORT;

    /// A pcap of Ethernet/IPv4/UDP frames to `port`.
    fn pcap_to_port(port: u16, frames: usize) -> Vec<u8> {
        let mut out = vec![0xd4, 0xc3, 0xb2, 0xa1, 2, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xff, 0xff, 0, 0, 1, 0, 0, 0];
        for _ in 0..frames {
            let mut frame = vec![0xff; 12];
            frame.extend_from_slice(&[
                0x08, 0x00, 0x45, 0, 0, 48, 0, 0, 0x40, 0, 64, 17, 0, 0, 10, 0, 0, 1, 10, 0, 0, 2,
            ]);
            frame.extend_from_slice(&1u16.to_be_bytes());
            frame.extend_from_slice(&port.to_be_bytes());
            frame.extend_from_slice(&28u16.to_be_bytes());
            frame.extend_from_slice(&[0; 22]);
            for v in [1u32, 0, frame.len() as u32, frame.len() as u32] {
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
        let pace = Pace::Recorded { speed: 1.0, raw_period: Duration::from_millis(5) };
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
}
