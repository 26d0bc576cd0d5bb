//! Where data payloads come from, behind one trait: a live UDP socket (here) or a recorded capture
//! ([`super::replay`]). Either can be given a stop flag: a source waiting for data (a socket's
//! silence, a replay's pacing) checks it at least every [`STOP_CHECK`] and then ends with
//! [`SourceError::Stopped`].

use std::io;
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use socket2::{Domain, Protocol, Socket, Type};

use super::pcap::ReplayError;

/// Default UDP port of Velodyne data packets.
pub const DATA_PORT: u16 = 2368;

/// Longest a waiting source goes without looking at its stop flag.
pub const STOP_CHECK: Duration = Duration::from_millis(50);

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
    /// The stop flag was set while the source waited.
    #[error("stopped")]
    Stopped,
    /// A replay pace out of range (see [`super::replay::Pace::SPEED`], [`super::replay::Pace::MAX_GAP_S`]).
    #[error("{0}")]
    Pace(String),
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
    pub(crate) after: Duration,
    /// Datagrams from the sensor in that time (none of them usable).
    pub(crate) datagrams: u64,
    /// Datagrams from other addresses in that time (dropped).
    pub(crate) foreign: u64,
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
    pub(crate) timestamp: Duration,
}

/// What a source dropped or skipped, for the run's summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SourceStats {
    /// Datagrams dropped because they came from another address than `sensor_ip`.
    pub foreign_datagrams: u64,
    /// The first address they came from.
    pub foreign_example: Option<IpAddr>,
    /// Gaps of the recorded time over the replay's `max_gap`, skipped.
    pub gaps_skipped: u64,
    /// Recorded time in those gaps (s).
    pub skipped_s: f64,
    /// Steps back of the recorded time, each played at once.
    pub backward_jumps: u64,
}

impl SourceStats {
    /// Nothing dropped or skipped.
    pub fn is_clean(&self) -> bool {
        self.foreign_datagrams == 0 && self.gaps_skipped == 0 && self.backward_jumps == 0
    }
}

/// "1 timestamp gap skipped (10800.0 s), 2 backward jumps of the recorded time, 5 datagrams from other
/// addresses dropped, e.g. 10.0.0.5"; empty when clean.
impl std::fmt::Display for SourceStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let plural = |n: u64| if n == 1 { "" } else { "s" };
        let mut parts = Vec::new();
        if self.gaps_skipped > 0 {
            let n = self.gaps_skipped;
            parts.push(format!("{n} timestamp gap{} skipped ({:.1} s)", plural(n), self.skipped_s));
        }
        if self.backward_jumps > 0 {
            let n = self.backward_jumps;
            parts.push(format!("{n} backward jump{} of the recorded time", plural(n)));
        }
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
    /// heard nothing usable within its timeout (call again to keep waiting); `Err(Stopped)` when
    /// its stop flag was set while it waited.
    fn next_payload(&mut self) -> Result<Option<Received<'_>>, SourceError>;

    /// The consumer made something usable of the payloads so far (a revolution): a live source's
    /// silence timer starts again. Recordings ignore it.
    fn mark_usable(&mut self) {}

    /// What the source dropped or skipped so far.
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

/// Whether `stop` is given and set.
pub(super) fn is_set(stop: &Option<Arc<AtomicBool>>) -> bool {
    stop.as_ref().is_some_and(|s| s.load(Ordering::Relaxed))
}

/// Live UDP reception settings.
#[derive(Debug, Clone, PartialEq)]
pub struct UdpConfig {
    /// Local address to bind (e.g. 0.0.0.0:2368).
    pub(crate) bind: SocketAddr,
    /// Accept datagrams only from this sensor address.
    pub(crate) sensor_ip: Option<IpAddr>,
    /// Socket receive buffer size in bytes.
    pub(crate) receive_buffer: usize,
    /// After this long without usable data, report silence.
    pub(crate) silence_timeout: Duration,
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
    stop: Option<Arc<AtomicBool>>,
}

impl UdpSource {
    /// Bind the socket with the configured receive buffer.
    pub(crate) fn bind(config: UdpConfig) -> Result<Self, SourceError> {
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
            stop: None,
        })
    }

    /// End with [`SourceError::Stopped`] once `stop` is set (checked at every receive tick).
    pub fn stop_on(mut self, stop: Arc<AtomicBool>) -> Self {
        self.stop = Some(stop);
        self
    }

    /// The bound local address (useful when binding port 0).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }
}

impl PayloadSource for UdpSource {
    fn next_payload(&mut self) -> Result<Option<Received<'_>>, SourceError> {
        loop {
            if is_set(&self.stop) {
                return Err(SourceError::Stopped);
            }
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
}
