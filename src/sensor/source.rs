//! Where data payloads come from: a live UDP socket or a recorded capture (pcap/pcapng filtered by
//! UDP port, or raw back-to-back 1206-byte payloads), behind one trait.

use std::fs::File;
use std::io::{self, BufReader};
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use socket2::{Domain, Protocol, Socket, Type};

use super::packet::DATA_PACKET_LEN;
use super::pcap::{PcapReplay, RawReplay, ReplayError, ReplayStats};

/// Default UDP port of Velodyne data packets.
pub const DATA_PORT: u16 = 2368;

/// Errors of a payload source. Each message is complete and names the capture or address; none
/// wraps another error as its source.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The capture file could not be opened.
    #[error("cannot open capture {}: {error}", path.display())]
    Open {
        /// The capture.
        path: PathBuf,
        /// Why.
        error: io::Error,
    },
    /// The capture could not be read, or held nothing usable.
    #[error("capture {}: {error}", path.display())]
    Capture {
        /// The capture.
        path: PathBuf,
        /// Why.
        error: CaptureError,
    },
    /// The UDP socket could not be set up.
    #[error("cannot bind UDP {address}: {error}")]
    Bind {
        /// The configured bind address.
        address: SocketAddr,
        /// Why.
        error: io::Error,
    },
    /// Receiving from the UDP socket failed.
    #[error("UDP {address}: receive failed: {error}")]
    Receive {
        /// The bound address.
        address: SocketAddr,
        /// Why.
        error: io::Error,
    },
    /// No usable data within the silence timeout.
    #[error("{0}")]
    Silence(Silence),
}

/// Why a capture gave no payloads.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The file could not be read as a capture.
    #[error("{0}")]
    Replay(ReplayError),
    /// The file reads, but holds no data payload (the message says what it holds).
    #[error("{0}")]
    Empty(String),
}

/// A live source heard no usable data for `after`: no consumer marked a payload usable
/// ([`PayloadSource::mark_usable`]) since the last usable one or the last silence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Silence {
    /// The silence timeout.
    pub after: Duration,
    /// Datagrams from the sensor in that time (none of them usable).
    pub datagrams: u64,
    /// Datagrams from other addresses in that time (dropped).
    pub foreign: u64,
}

impl std::fmt::Display for Silence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = self.after.as_millis();
        if self.datagrams == 0 && self.foreign == 0 {
            return write!(f, "no datagram for {ms} ms");
        }
        write!(f, "no usable data for {ms} ms ({} datagrams from the sensor", self.datagrams)?;
        if self.foreign > 0 {
            write!(f, ", {} from other addresses dropped", self.foreign)?;
        }
        write!(f, ")")
    }
}

/// One data payload and when it was captured or received (time since the Unix epoch for pcap
/// replays; since the source was opened for live and raw sources).
#[derive(Debug, Clone, Copy)]
pub struct Received<'a> {
    /// The UDP payload.
    pub payload: &'a [u8],
    /// Capture or receive time.
    pub timestamp: Duration,
}

/// What a source dropped, for the run's summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SourceStats {
    /// Datagrams dropped because they came from another address than `sensor_ip`.
    pub foreign_datagrams: u64,
    /// The first address they came from.
    pub foreign_example: Option<IpAddr>,
}

impl SourceStats {
    /// Nothing dropped.
    pub fn is_clean(&self) -> bool {
        self.foreign_datagrams == 0
    }
}

/// "5 datagrams from other addresses dropped, e.g. 10.0.0.5"; empty when clean.
impl std::fmt::Display for SourceStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let plural = |n: u64| if n == 1 { "" } else { "s" };
        let mut parts = Vec::new();
        if self.foreign_datagrams > 0 {
            let n = self.foreign_datagrams;
            let example = self.foreign_example.map(|a| format!(", e.g. {a}")).unwrap_or_default();
            parts.push(format!("{n} datagram{} from other addresses dropped{example}", plural(n)));
        }
        write!(f, "{}", parts.join(", "))
    }
}

/// A stream of data payloads.
pub trait PayloadSource {
    /// The next payload; `Ok(None)` at the end of a recording; `Err(Silence)` when a live source
    /// heard nothing usable within its timeout (call again to keep waiting).
    fn next_payload(&mut self) -> Result<Option<Received<'_>>, SourceError>;

    /// The consumer made something usable of the payloads so far (a revolution): a live source's
    /// silence timer starts again. Recordings ignore it.
    fn mark_usable(&mut self) {}

    /// What the source dropped so far.
    fn stats(&self) -> SourceStats {
        SourceStats::default()
    }
}

impl<S: PayloadSource + ?Sized> PayloadSource for Box<S> {
    fn next_payload(&mut self) -> Result<Option<Received<'_>>, SourceError> {
        (**self).next_payload()
    }

    fn mark_usable(&mut self) {
        (**self).mark_usable()
    }

    fn stats(&self) -> SourceStats {
        (**self).stats()
    }
}

/// Live UDP reception settings.
#[derive(Debug, Clone, PartialEq)]
pub struct UdpConfig {
    /// Local address to bind (e.g. 0.0.0.0:2368).
    pub bind: SocketAddr,
    /// Accept datagrams only from this sensor address.
    pub sensor_ip: Option<IpAddr>,
    /// Socket receive buffer size in bytes.
    pub receive_buffer: usize,
    /// After this long without usable data, report silence.
    pub silence_timeout: Duration,
}

/// A live UDP source. Silence is "nothing usable", not "no datagram": unless the consumer calls
/// [`PayloadSource::mark_usable`], `Err(Silence)` comes every `silence_timeout` whatever arrives.
pub struct UdpSource {
    socket: UdpSocket,
    address: SocketAddr,
    config: UdpConfig,
    buf: Vec<u8>,
    opened: Instant,
    deadline: Instant,
    heard: u64,
    heard_foreign: u64,
    stats: SourceStats,
}

impl UdpSource {
    /// Bind the socket with the configured receive buffer.
    pub fn bind(config: UdpConfig) -> Result<Self, SourceError> {
        let address = config.bind;
        let bind_error = |error| SourceError::Bind { address, error };
        let socket = Socket::new(Domain::for_address(address), Type::DGRAM, Some(Protocol::UDP)).map_err(bind_error)?;
        socket.set_reuse_address(true).map_err(bind_error)?;
        socket.set_recv_buffer_size(config.receive_buffer).map_err(bind_error)?;
        socket.bind(&address.into()).map_err(bind_error)?;
        let socket: UdpSocket = socket.into();
        // Waits are cut into ticks so that the silence deadline is checked while junk arrives
        // and while nothing does.
        let tick = (config.silence_timeout / 8).clamp(Duration::from_millis(1), Duration::from_millis(100));
        socket.set_read_timeout(Some(tick)).map_err(bind_error)?;
        let address = socket.local_addr().unwrap_or(address);
        let opened = Instant::now();
        Ok(UdpSource {
            socket,
            address,
            deadline: opened + config.silence_timeout,
            config,
            buf: vec![0; 65_536],
            opened,
            heard: 0,
            heard_foreign: 0,
            stats: SourceStats::default(),
        })
    }

    /// The bound local address (useful when binding port 0).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }
}

impl PayloadSource for UdpSource {
    fn next_payload(&mut self) -> Result<Option<Received<'_>>, SourceError> {
        loop {
            let now = Instant::now();
            if now >= self.deadline {
                let silence =
                    Silence { after: self.config.silence_timeout, datagrams: self.heard, foreign: self.heard_foreign };
                (self.heard, self.heard_foreign) = (0, 0);
                self.deadline = now + self.config.silence_timeout;
                return Err(SourceError::Silence(silence));
            }
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, from)) => {
                    if let Some(sensor) = self.config.sensor_ip.filter(|ip| *ip != from.ip()) {
                        if self.stats.foreign_example.is_none() {
                            self.stats.foreign_example = Some(from.ip());
                            log::warn!(
                                "UDP {}: dropping datagrams from {from}, not the sensor (source.sensor_ip {sensor}); \
                                 they are counted in the summary",
                                self.address
                            );
                        }
                        self.stats.foreign_datagrams += 1;
                        self.heard_foreign += 1;
                        continue;
                    }
                    self.heard += 1;
                    return Ok(Some(Received { payload: &self.buf[..n], timestamp: self.opened.elapsed() }));
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
                    ) => {}
                Err(error) => return Err(SourceError::Receive { address: self.address, error }),
            }
        }
    }

    fn mark_usable(&mut self) {
        (self.heard, self.heard_foreign) = (0, 0);
        self.deadline = Instant::now() + self.config.silence_timeout;
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }
}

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

    #[test]
    fn udp_source_receives_filters_and_reports_silence() {
        let config = UdpConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            sensor_ip: Some("127.0.0.1".parse().unwrap()),
            receive_buffer: 1 << 20,
            silence_timeout: Duration::from_millis(50),
        };
        let mut source = UdpSource::bind(config).unwrap();
        let to = source.local_addr().unwrap();
        let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
        sender.send_to(&[7u8; 1206], to).unwrap();
        let got = source.next_payload().unwrap().unwrap();
        assert_eq!(got.payload.len(), 1206);
        assert!(matches!(source.next_payload(), Err(SourceError::Silence(_))));
    }

    /// Datagrams that nobody marks usable do not hold off silence; those from other addresses are
    /// counted apart.
    #[test]
    fn unusable_datagrams_end_in_silence() {
        let config = UdpConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            sensor_ip: Some("127.0.0.1".parse().unwrap()),
            receive_buffer: 1 << 20,
            silence_timeout: Duration::from_millis(300),
        };
        let mut source = UdpSource::bind(config).unwrap();
        let to = source.local_addr().unwrap();
        let sensor = UdpSocket::bind("127.0.0.1:0").unwrap();
        let other = UdpSocket::bind("127.0.0.2:0").unwrap();
        for n in 0..20 {
            sensor.send_to(&vec![1u8; n * 100], to).unwrap();
            other.send_to(&[2u8; 1206], to).unwrap();
        }
        let mut payloads = 0;
        let silence = loop {
            match source.next_payload() {
                Ok(Some(_)) => payloads += 1,
                Err(SourceError::Silence(s)) => break s,
                other => panic!("{other:?}"),
            }
        };
        assert_eq!(payloads, 20);
        assert_eq!((silence.datagrams, silence.foreign, source.stats().foreign_datagrams), (20, 20, 20));
        assert_eq!(source.stats().foreign_example, Some("127.0.0.2".parse().unwrap()));
        assert_eq!(
            silence.to_string(),
            "no usable data for 300 ms (20 datagrams from the sensor, 20 from other addresses dropped)"
        );
        let Err(SourceError::Silence(quiet)) = source.next_payload() else { panic!("silence again") };
        assert_eq!(quiet.to_string(), "no datagram for 300 ms");
    }

    #[test]
    fn bind_errors_name_the_address() {
        let config = UdpConfig {
            bind: "192.0.2.1:2368".parse().unwrap(),
            sensor_ip: None,
            receive_buffer: 1 << 20,
            silence_timeout: Duration::from_millis(300),
        };
        let message = UdpSource::bind(config).err().expect("not a local address").to_string();
        assert!(message.starts_with("cannot bind UDP 192.0.2.1:2368: "), "{message}");
    }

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
