//! Where data payloads come from: a live UDP socket or a recorded capture (pcap/pcapng filtered by
//! UDP port, or raw back-to-back 1206-byte payloads), behind one trait.

use std::fs::File;
use std::io::BufReader;
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use socket2::{Domain, Protocol, Socket, Type};

use super::pcap::{PcapReplay, RawReplay, ReplayError};

/// Default UDP port of Velodyne data packets.
pub const DATA_PORT: u16 = 2368;

/// Errors of a payload source.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The capture could not be opened or read.
    #[error("{0}")]
    Replay(#[from] ReplayError),
    /// A socket or raw file operation failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// Nothing arrived within the silence timeout.
    #[error("no data packet for {0:?}")]
    Silence(Duration),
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

/// A stream of data payloads.
pub trait PayloadSource {
    /// The next payload; `Ok(None)` at the end of a recording; `Err(Silence)` when a live source
    /// heard nothing within its timeout (call again to keep waiting).
    fn next_payload(&mut self) -> Result<Option<Received<'_>>, SourceError>;
}

impl<S: PayloadSource + ?Sized> PayloadSource for Box<S> {
    fn next_payload(&mut self) -> Result<Option<Received<'_>>, SourceError> {
        (**self).next_payload()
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
    /// After this long without a datagram, report silence.
    pub silence_timeout: Duration,
}

/// A live UDP source.
pub struct UdpSource {
    socket: UdpSocket,
    config: UdpConfig,
    buf: Vec<u8>,
    opened: Instant,
    /// Datagrams dropped because they came from another address.
    pub foreign: u64,
}

impl UdpSource {
    /// Bind the socket with the configured receive buffer and timeout.
    pub fn bind(config: UdpConfig) -> Result<Self, SourceError> {
        let socket = Socket::new(Domain::for_address(config.bind), Type::DGRAM, Some(Protocol::UDP))?;
        socket.set_reuse_address(true)?;
        socket.set_recv_buffer_size(config.receive_buffer)?;
        socket.bind(&config.bind.into())?;
        let socket: UdpSocket = socket.into();
        socket.set_read_timeout(Some(config.silence_timeout.max(Duration::from_millis(1))))?;
        Ok(UdpSource { socket, config, buf: vec![0; 65_536], opened: Instant::now(), foreign: 0 })
    }

    /// The bound local address (useful when binding port 0).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }
}

impl PayloadSource for UdpSource {
    fn next_payload(&mut self) -> Result<Option<Received<'_>>, SourceError> {
        let deadline = Instant::now() + self.config.silence_timeout;
        loop {
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, from)) => {
                    if self.config.sensor_ip.is_some_and(|ip| ip != from.ip()) {
                        self.foreign += 1;
                        if Instant::now() >= deadline {
                            return Err(SourceError::Silence(self.config.silence_timeout));
                        }
                        continue;
                    }
                    return Ok(Some(Received { payload: &self.buf[..n], timestamp: self.opened.elapsed() }));
                }
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                    return Err(SourceError::Silence(self.config.silence_timeout));
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            }
        }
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
    Pcap(Box<PcapReplay<BufReader<File>>>),
    Raw(Box<RawReplay<BufReader<File>>>),
}

/// A recorded capture replayed as a payload source.
pub struct Capture {
    path: PathBuf,
    port: u16,
    pace: Pace,
    looping: bool,
    reader: Reader,
    payload: Vec<u8>,
    started: Option<(Instant, Duration)>,
    raw_index: u64,
    /// Times the capture was restarted from its beginning.
    pub loops: u64,
}

fn open_reader(path: &Path) -> Result<Reader, SourceError> {
    match PcapReplay::open(path) {
        Ok(replay) => Ok(Reader::Pcap(Box::new(replay))),
        Err(ReplayError::UnknownFormat(_)) => Ok(Reader::Raw(Box::new(RawReplay::open(path)?))),
        Err(e) => Err(e.into()),
    }
}

impl Capture {
    /// Open `path` (pcap/pcapng by magic number, anything else as raw payloads) as fast as possible.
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
            loops: 0,
        })
    }

    /// Read the next payload into `self.payload`; returns its recorded time, or None at the end.
    fn read_next(&mut self) -> Result<Option<Duration>, SourceError> {
        match &mut self.reader {
            Reader::Pcap(replay) => loop {
                match replay.next_datagram() {
                    None => return Ok(None),
                    Some(Err(e)) => return Err(e.into()),
                    Some(Ok(d)) if d.dst_port == self.port => {
                        self.payload.clear();
                        self.payload.extend_from_slice(d.payload);
                        return Ok(Some(d.timestamp));
                    }
                    Some(Ok(_)) => continue,
                }
            },
            Reader::Raw(raw) => match raw.next_payload() {
                None => Ok(None),
                Some(Err(e)) => Err(e.into()),
                Some(Ok(p)) => {
                    self.payload.clear();
                    self.payload.extend_from_slice(p);
                    let period = match self.pace {
                        Pace::Recorded { raw_period, .. } => raw_period,
                        Pace::AsFastAsPossible => Duration::ZERO,
                    };
                    self.raw_index += 1;
                    Ok(Some(period * (self.raw_index - 1) as u32))
                }
            },
        }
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
