//! Replay of recorded sensor traffic: pcap and pcapng captures, and raw payload files.
//!
//! Frames are unwrapped down to UDP: Ethernet II (with up to two 802.1Q / 802.1ad tags),
//! Linux cooked capture (SLL and SLL2), BSD loopback, or raw IP link types; then IPv4 and
//! UDP. Anything else (IPv6, TCP, IP fragments, lengths that do not add up) is counted in
//! [`ReplayStats`] and skipped, never fatal. IP and UDP checksums are not verified
//! (checksum offload leaves them unset in many captures). A file that ends inside its last record
//! (a torn tail) ends the replay there, counted; a broken record structure elsewhere (a corrupt
//! capture) ends it with one error naming the record: see [`PcapReplay`].

use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::Path;
use std::time::Duration;

use pcap_file::pcap::PcapParser;
use pcap_file::pcapng::blocks::interface_description::InterfaceDescriptionOption;
use pcap_file::pcapng::{Block, PcapNgParser};
use pcap_file::{DataLink, Endianness, PcapError, TsResolution};

use super::packet::DATA_PACKET_LEN;

/// Velodyne data packets are sent to this UDP port by default.
pub const DATA_PORT: u16 = 2368;
/// Velodyne position packets are sent to this UDP port by default.
pub const POSITION_PORT: u16 = 8308;

/// Why a capture could not be read. Each message is complete: none wraps another error as its source.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Reading the file failed.
    #[error("read failed: {0}")]
    Io(io::Error),
    /// The record structure is broken (see [`PcapReplay`] for where a torn tail ends and this begins).
    #[error("corrupt capture: record {record} at byte {offset}: {reason}")]
    Corrupt {
        /// Record number (1 = the first record after the file header).
        record: u64,
        /// Byte offset of the record in the file.
        offset: u64,
        /// What is wrong with it.
        reason: String,
    },
    /// The pcap or pcapng file header is cut short or invalid.
    #[error("bad capture header: {0}")]
    BadHeader(String),
    /// The file starts with neither a pcap nor a pcapng magic number.
    #[error("not a pcap or pcapng file (it starts with \"{}\")", .0.escape_ascii())]
    UnknownFormat([u8; 4]),
    /// The file is shorter than a magic number.
    #[error("not a pcap or pcapng file ({0} bytes)")]
    TooShort(usize),
}

impl From<io::Error> for ReplayError {
    fn from(e: io::Error) -> Self {
        ReplayError::Io(e)
    }
}

/// Why a frame yielded no UDP payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub(crate) enum FrameError {
    /// Shorter than its headers say.
    #[error("truncated frame")]
    Truncated,
    /// Header fields are inconsistent.
    #[error("malformed header")]
    Malformed,
    /// Not IPv4 (IPv6, ARP, ...).
    #[error("not IPv4")]
    NotIpv4,
    /// IPv4 but not UDP.
    #[error("not UDP")]
    NotUdp,
    /// An IP fragment (reassembly is not supported).
    #[error("IP fragment")]
    Fragment,
    /// A link type this reader does not unwrap.
    #[error("unsupported link type")]
    UnsupportedLink,
}

/// A UDP header and payload found in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct UdpFrame<'a> {
    /// UDP source port.
    pub(crate) src_port: u16,
    /// UDP destination port.
    pub(crate) dst_port: u16,
    /// UDP payload.
    pub(crate) payload: &'a [u8],
}

/// One UDP datagram of a capture.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Datagram<'a> {
    /// Capture time since the Unix epoch.
    pub timestamp: Duration,
    /// UDP source port.
    pub src_port: u16,
    /// UDP destination port.
    pub dst_port: u16,
    /// UDP payload.
    pub payload: &'a [u8],
}

/// Counters of a replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplayStats {
    /// Records read after the file header (pcap packet records, or pcapng blocks of any type).
    pub(crate) records: u64,
    /// Frames (packet records) read.
    pub(crate) frames: u64,
    /// UDP datagrams returned.
    pub datagrams: u64,
    /// Truncated or malformed frames.
    pub malformed: u64,
    /// Frames that are not IPv4.
    pub not_ipv4: u64,
    /// IPv4 frames that are not UDP.
    pub not_udp: u64,
    /// IP fragments.
    pub fragments: u64,
    /// Frames of an unsupported link type, or with an invalid record timestamp.
    pub unsupported: u64,
    /// The first unsupported link type met.
    pub(crate) unsupported_link: Option<u32>,
    /// The incomplete last record, if the file ends inside one.
    pub torn_tail: Option<TornTail>,
}

impl ReplayStats {
    fn count(&mut self, e: FrameError) {
        match e {
            FrameError::Truncated | FrameError::Malformed => self.malformed += 1,
            FrameError::NotIpv4 => self.not_ipv4 += 1,
            FrameError::NotUdp => self.not_udp += 1,
            FrameError::Fragment => self.fragments += 1,
            FrameError::UnsupportedLink => self.unsupported += 1,
        }
    }
}

fn be16(b: &[u8], o: usize) -> u16 {
    u16::from_be_bytes([b[o], b[o + 1]])
}

/// The IPv4 packet behind a Linux cooked-capture header of `len` bytes whose protocol field sits at
/// `protocol_at`.
fn after_cooked_header(frame: &[u8], len: usize, protocol_at: usize) -> Result<&[u8], FrameError> {
    if frame.len() < len {
        return Err(FrameError::Truncated);
    }
    if be16(frame, protocol_at) != 0x0800 {
        return Err(FrameError::NotIpv4);
    }
    Ok(&frame[len..])
}

/// Unwraps one captured frame of link type `link` down to its UDP payload.
pub(crate) fn parse_udp_frame(link: DataLink, frame: &[u8]) -> Result<UdpFrame<'_>, FrameError> {
    let ip = match link {
        DataLink::ETHERNET => {
            if frame.len() < 14 {
                return Err(FrameError::Truncated);
            }
            let mut ethertype = be16(frame, 12);
            let mut rest = &frame[14..];
            for _ in 0..2 {
                if !matches!(ethertype, 0x8100 | 0x88A8 | 0x9100) {
                    break;
                }
                if rest.len() < 4 {
                    return Err(FrameError::Truncated);
                }
                ethertype = be16(rest, 2);
                rest = &rest[4..];
            }
            if ethertype != 0x0800 {
                return Err(FrameError::NotIpv4);
            }
            rest
        }
        DataLink::LINUX_SLL => after_cooked_header(frame, 16, 14)?,
        DataLink::LINUX_SLL2 => after_cooked_header(frame, 20, 0)?,
        DataLink::NULL => {
            if frame.len() < 4 {
                return Err(FrameError::Truncated);
            }
            // Address family in the capturing host's byte order; AF_INET is 2.
            if frame[..4] != [2, 0, 0, 0] && frame[..4] != [0, 0, 0, 2] {
                return Err(FrameError::NotIpv4);
            }
            &frame[4..]
        }
        DataLink::RAW | DataLink::IPV4 => frame,
        _ => return Err(FrameError::UnsupportedLink),
    };
    parse_ipv4_udp(ip)
}

fn parse_ipv4_udp(ip: &[u8]) -> Result<UdpFrame<'_>, FrameError> {
    if ip.is_empty() {
        return Err(FrameError::Truncated);
    }
    if ip[0] >> 4 != 4 {
        return Err(FrameError::NotIpv4);
    }
    if ip.len() < 20 {
        return Err(FrameError::Truncated);
    }
    let ihl = (ip[0] & 0x0F) as usize * 4;
    let total = be16(ip, 2) as usize;
    if ihl < 20 || total < ihl {
        return Err(FrameError::Malformed);
    }
    if ihl > ip.len() {
        return Err(FrameError::Truncated);
    }
    // VLP-16 firmware sends position packets whose IP total length (1234) exceeds the frame
    // (554 bytes); the UDP length is right. So an overlong IP length is tolerated as long as
    // the UDP datagram fits in the bytes captured.
    let end = total.min(ip.len());
    let frag = be16(ip, 6);
    if frag & 0x2000 != 0 || frag & 0x1FFF != 0 {
        return Err(FrameError::Fragment);
    }
    if ip[9] != 17 {
        return Err(FrameError::NotUdp);
    }
    // `total` trims Ethernet padding.
    let udp = &ip[ihl..end];
    if udp.len() < 8 {
        return Err(FrameError::Truncated);
    }
    let len = be16(udp, 4) as usize;
    if len < 8 {
        return Err(FrameError::Malformed);
    }
    if len > udp.len() {
        return Err(FrameError::Truncated);
    }
    Ok(UdpFrame { src_port: be16(udp, 0), dst_port: be16(udp, 2), payload: &udp[8..len] })
}

/// The largest record (pcap packet record or pcapng block) a capture may hold; a longer one is
/// taken as corruption. Also the size of the replay's read buffer.
pub(crate) const MAX_RECORD: usize = 1 << 20;

/// The last record of a capture when the file ends inside it (what a killed tcpdump leaves).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TornTail {
    /// Record number of the torn record (1 = the first record after the file header).
    pub record: u64,
    /// Bytes of it in the file.
    pub have: usize,
    /// Bytes it would have: as its header announces, or a header's worth when the header is cut.
    pub expected: usize,
}

/// A read buffer owned by the replay, so that a parse that ran out of bytes can still look at them.
struct Input<R: Read> {
    reader: R,
    buf: Vec<u8>,
    start: usize,
    end: usize,
    /// File offset of `buf[start]`.
    offset: u64,
    eof: bool,
}

impl<R: Read> Input<R> {
    fn new(reader: R) -> Self {
        Input { reader, buf: vec![0; MAX_RECORD], start: 0, end: 0, offset: 0, eof: false }
    }

    fn avail(&self) -> &[u8] {
        &self.buf[self.start..self.end]
    }

    /// Reads more bytes; `false` at the end of the file or when the buffer is full of one record.
    fn fill(&mut self) -> io::Result<bool> {
        if self.start > 0 {
            self.buf.copy_within(self.start..self.end, 0);
            self.end -= self.start;
            self.start = 0;
        }
        if self.end == self.buf.len() || self.eof {
            return Ok(false);
        }
        loop {
            match self.reader.read(&mut self.buf[self.end..]) {
                Ok(0) => {
                    self.eof = true;
                    return Ok(false);
                }
                Ok(n) => {
                    self.end += n;
                    return Ok(true);
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }

    /// True when no byte is left.
    fn at_end(&mut self) -> io::Result<bool> {
        Ok(self.start == self.end && !self.fill()?)
    }

    /// Runs `step` on the unparsed bytes, reading more while it needs more, and consumes the bytes
    /// it used. `Ok(None)`: it needs more than the file (or the buffer) holds.
    fn step<T>(&mut self, mut step: impl FnMut(&[u8]) -> Result<(usize, T), PcapError>) -> Result<Option<T>, Step> {
        loop {
            match step(&self.buf[self.start..self.end]) {
                Ok((used, value)) => {
                    self.start += used;
                    self.offset += used as u64;
                    return Ok(Some(value));
                }
                Err(PcapError::IncompleteBuffer) => {
                    if !self.fill().map_err(Step::Io)? {
                        return Ok(None);
                    }
                }
                Err(e) => return Err(Step::Invalid(e.to_string())),
            }
        }
    }
}

/// Why a step failed.
enum Step {
    Io(io::Error),
    Invalid(String),
}

enum Format {
    Pcap {
        parser: PcapParser,
        link: DataLink,
        nanos: bool,
    },
    PcapNg {
        parser: Box<PcapNgParser>,
        /// Link type and `if_tsresol` of each interface of the current section.
        interfaces: Vec<(DataLink, u8)>,
    },
}

/// What one record held.
enum Record {
    /// A UDP datagram, now in the replay's payload buffer.
    Datagram,
    /// Anything else (counted).
    Other,
}

/// Reads the UDP datagrams of a pcap or pcapng capture, one at a time.
///
/// Where a capture stops being readable: a file that ends inside its last record (header or data,
/// the record's announced length being one a capture can hold) has a torn tail: the replay ends
/// there, [`ReplayStats::torn_tail`] says so, and every complete record before it counts. Anything
/// else that breaks the record structure (a length no capture writes, a pcapng block whose lengths
/// disagree, a record longer than [`MAX_RECORD`]) is a corrupt capture: one error naming the record
/// and its byte offset, then the end.
pub struct PcapReplay<R: Read> {
    input: Input<R>,
    format: Format,
    stats: ReplayStats,
    payload: Vec<u8>,
    meta: (Duration, u16, u16),
    done: bool,
}

impl PcapReplay<File> {
    /// Opens a capture file (format detected from its magic number).
    pub fn open(path: &Path) -> Result<Self, ReplayError> {
        PcapReplay::new(File::open(path)?)
    }
}

impl<R: Read> PcapReplay<R> {
    /// Wraps a reader positioned at the start of a pcap or pcapng stream.
    pub fn new(reader: R) -> Result<Self, ReplayError> {
        let mut input = Input::new(reader);
        while input.avail().len() < 4 && input.fill()? {}
        let magic: [u8; 4] = match input.avail().get(..4) {
            Some(m) => m.try_into().unwrap_or_default(),
            None => return Err(ReplayError::TooShort(input.avail().len())),
        };
        let header = |e: Step| match e {
            Step::Io(e) => ReplayError::Io(e),
            Step::Invalid(reason) => ReplayError::BadHeader(reason),
        };
        let cut = || ReplayError::BadHeader("the file header is cut short".into());
        let format = match magic {
            [0xd4, 0xc3, 0xb2, 0xa1]
            | [0xa1, 0xb2, 0xc3, 0xd4]
            | [0x4d, 0x3c, 0xb2, 0xa1]
            | [0xa1, 0xb2, 0x3c, 0x4d] => {
                let parser = input
                    .step(|b| PcapParser::new(b).map(|(rest, p)| (b.len() - rest.len(), p)))
                    .map_err(header)?
                    .ok_or_else(cut)?;
                let header = parser.header();
                Format::Pcap { link: header.datalink, nanos: header.ts_resolution == TsResolution::NanoSecond, parser }
            }
            [0x0a, 0x0d, 0x0d, 0x0a] => {
                let parser = input
                    .step(|b| PcapNgParser::new(b).map(|(rest, p)| (b.len() - rest.len(), p)))
                    .map_err(header)?
                    .ok_or_else(cut)?;
                Format::PcapNg { parser: Box::new(parser), interfaces: Vec::new() }
            }
            other => return Err(ReplayError::UnknownFormat(other)),
        };
        Ok(PcapReplay {
            input,
            format,
            stats: ReplayStats::default(),
            payload: Vec::with_capacity(65_536),
            meta: (Duration::ZERO, 0, 0),
            done: false,
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> &ReplayStats {
        &self.stats
    }

    /// The next UDP datagram; `None` at the end (also after a torn tail). After an error, always
    /// `None`. The payload buffer is reused: no allocation per datagram.
    #[allow(clippy::should_implement_trait)]
    pub fn next_datagram(&mut self) -> Option<Result<Datagram<'_>, ReplayError>> {
        if self.done {
            return None;
        }
        loop {
            match self.input.at_end() {
                Ok(false) => {}
                Ok(true) => {
                    self.done = true;
                    return None;
                }
                Err(e) => {
                    self.done = true;
                    return Some(Err(e.into()));
                }
            }
            let (record, offset) = (self.stats.records + 1, self.input.offset);
            let PcapReplay { input, format, stats, payload, meta, .. } = self;
            let step = match format {
                Format::Pcap { parser, link, nanos } => {
                    input.step(|b| pcap_record(parser, *link, *nanos, b, stats, payload, meta))
                }
                Format::PcapNg { parser, interfaces } => {
                    input.step(|b| pcapng_block(parser, interfaces, b, stats, payload, meta))
                }
            };
            let found = match step {
                Ok(Some(found)) => found,
                Ok(None) => {
                    self.done = true;
                    let have = self.input.avail().len();
                    return match self.format.torn_tail(self.input.avail(), self.input.eof) {
                        Ok(expected) => {
                            self.stats.torn_tail = Some(TornTail { record, have, expected });
                            None
                        }
                        Err(reason) => Some(Err(ReplayError::Corrupt { record, offset, reason })),
                    };
                }
                Err(Step::Io(e)) => {
                    self.done = true;
                    return Some(Err(e.into()));
                }
                Err(Step::Invalid(reason)) => {
                    self.done = true;
                    return Some(Err(ReplayError::Corrupt { record, offset, reason }));
                }
            };
            self.stats.records += 1;
            if let Record::Datagram = found {
                self.stats.datagrams += 1;
                return Some(Ok(Datagram {
                    timestamp: self.meta.0,
                    src_port: self.meta.1,
                    dst_port: self.meta.2,
                    payload: self.payload.as_slice(),
                }));
            }
        }
    }
}

impl Format {
    /// The file ended (`eof`) or the buffer filled inside a record whose bytes so far are `tail`:
    /// the record's full length if that is a torn tail, else why the capture is corrupt.
    fn torn_tail(&self, tail: &[u8], eof: bool) -> Result<usize, String> {
        let word = |at: usize, big: bool| {
            let b: [u8; 4] = tail[at..at + 4].try_into().unwrap_or_default();
            if big {
                u32::from_be_bytes(b)
            } else {
                u32::from_le_bytes(b)
            }
        };
        let length = match self {
            Format::Pcap { .. } if tail.len() < 16 => 16,
            Format::Pcap { parser, .. } => {
                let big = parser.header().endianness == Endianness::Big;
                let (captured, original) = (word(8, big) as usize, word(12, big) as usize);
                if captured > original {
                    return Err(format!("captured length {captured} exceeds the original length {original}"));
                }
                16 + captured
            }
            Format::PcapNg { .. } if tail.len() < 12 => 12,
            Format::PcapNg { parser, .. } => {
                // A section header states its own byte order.
                let big = if word(0, false) == 0x0A0D0D0A {
                    tail[8..12] == [0x1A, 0x2B, 0x3C, 0x4D]
                } else {
                    parser.section().endianness == Endianness::Big
                };
                word(4, big) as usize
            }
        };
        if length > MAX_RECORD || !eof {
            return Err(format!("a record length of {length} bytes, more than the {MAX_RECORD} a record may hold"));
        }
        Ok(length)
    }
}

/// Parses one classic pcap record from `b`; returns the bytes used and what it held.
fn pcap_record(
    parser: &PcapParser,
    link: DataLink,
    nanos: bool,
    b: &[u8],
    stats: &mut ReplayStats,
    payload: &mut Vec<u8>,
    meta: &mut (Duration, u16, u16),
) -> Result<(usize, Record), PcapError> {
    let (rest, raw) = parser.next_raw_packet(b)?;
    if raw.incl_len > raw.orig_len {
        return Err(PcapError::InvalidField("captured length exceeds the original length"));
    }
    stats.frames += 1;
    let frac_ns = if nanos { raw.ts_frac as u64 } else { raw.ts_frac as u64 * 1000 };
    let record = if frac_ns >= 1_000_000_000 {
        stats.unsupported += 1;
        Record::Other
    } else {
        frame(link, Duration::new(raw.ts_sec as u64, frac_ns as u32), &raw.data, stats, payload, meta)
    };
    Ok((b.len() - rest.len(), record))
}

/// Parses one pcapng block from `b`; returns the bytes used and what it held.
fn pcapng_block(
    parser: &mut PcapNgParser,
    interfaces: &mut Vec<(DataLink, u8)>,
    b: &[u8],
    stats: &mut ReplayStats,
    payload: &mut Vec<u8>,
    meta: &mut (Duration, u16, u16),
) -> Result<(usize, Record), PcapError> {
    let (rest, block) = parser.next_block(b)?;
    let used = b.len() - rest.len();
    let (interface, raw_ts, data) = match &block {
        Block::SectionHeader(_) => {
            interfaces.clear();
            return Ok((used, Record::Other));
        }
        Block::InterfaceDescription(idb) => {
            let tsresol = idb
                .options
                .iter()
                .find_map(|o| match o {
                    InterfaceDescriptionOption::IfTsResol(r) => Some(*r),
                    _ => None,
                })
                .unwrap_or(6);
            interfaces.push((idb.linktype, tsresol));
            return Ok((used, Record::Other));
        }
        Block::EnhancedPacket(epb) => (epb.interface_id as usize, epb.timestamp, &epb.data),
        Block::SimplePacket(spb) => (0, Duration::ZERO, &spb.data),
        _ => return Ok((used, Record::Other)),
    };
    stats.frames += 1;
    let Some(&(link, tsresol)) = interfaces.get(interface) else {
        stats.unsupported += 1;
        return Ok((used, Record::Other));
    };
    let Some(ts) = pcapng_time(raw_ts, tsresol) else {
        stats.unsupported += 1;
        return Ok((used, Record::Other));
    };
    Ok((used, frame(link, ts, data, stats, payload, meta)))
}

/// Unwraps one frame; a UDP payload goes to `payload`, anything else is counted.
fn frame(
    link: DataLink,
    ts: Duration,
    data: &[u8],
    stats: &mut ReplayStats,
    payload: &mut Vec<u8>,
    meta: &mut (Duration, u16, u16),
) -> Record {
    match parse_udp_frame(link, data) {
        Ok(f) => {
            payload.clear();
            payload.extend_from_slice(f.payload);
            *meta = (ts, f.src_port, f.dst_port);
            Record::Datagram
        }
        Err(e) => {
            if e == FrameError::UnsupportedLink && stats.unsupported_link.is_none() {
                stats.unsupported_link = Some(u32::from(link));
            }
            stats.count(e);
            Record::Other
        }
    }
}

/// Converts a pcapng timestamp (raw units, as `pcap-file` stores them in nanoseconds) using
/// the interface's `if_tsresol`.
fn pcapng_time(raw: Duration, tsresol: u8) -> Option<Duration> {
    let units = raw.as_nanos();
    let nanos: u128 = if tsresol & 0x80 == 0 {
        let r = tsresol as u32;
        if r <= 9 {
            units.checked_mul(10u128.pow(9 - r))?
        } else if r <= 38 {
            units / 10u128.pow(r - 9)
        } else {
            return None;
        }
    } else {
        let k = (tsresol & 0x7F) as u32;
        if k > 64 {
            return None;
        }
        units.checked_mul(1_000_000_000)? >> k
    };
    let secs = u64::try_from(nanos / 1_000_000_000).ok()?;
    Some(Duration::new(secs, (nanos % 1_000_000_000) as u32))
}

/// Reads a file of back-to-back 1206-byte data payloads (no headers).
pub struct RawReplay<R: Read> {
    reader: R,
    buf: [u8; DATA_PACKET_LEN],
    payloads: u64,
    trailing_bytes: usize,
    done: bool,
}

impl RawReplay<BufReader<File>> {
    /// Opens a raw payload file.
    pub fn open(path: &Path) -> io::Result<Self> {
        Ok(RawReplay::new(BufReader::new(File::open(path)?)))
    }
}

impl<R: Read> RawReplay<R> {
    /// Wraps a reader.
    pub(crate) fn new(reader: R) -> Self {
        RawReplay { reader, buf: [0; DATA_PACKET_LEN], payloads: 0, trailing_bytes: 0, done: false }
    }

    /// Payloads returned so far.
    pub(crate) fn payloads(&self) -> u64 {
        self.payloads
    }

    /// Bytes left over at the end that did not fill a payload.
    pub fn trailing_bytes(&self) -> usize {
        self.trailing_bytes
    }

    /// The next payload; `None` at the end (a short tail is counted, not returned).
    pub fn next_payload(&mut self) -> Option<io::Result<&[u8]>> {
        if self.done {
            return None;
        }
        let mut filled = 0;
        while filled < DATA_PACKET_LEN {
            match self.reader.read(&mut self.buf[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            }
        }
        if filled < DATA_PACKET_LEN {
            self.trailing_bytes = filled;
            self.done = true;
            return None;
        }
        self.payloads += 1;
        Some(Ok(&self.buf))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn udp_ipv4(payload: &[u8], sport: u16, dport: u16) -> Vec<u8> {
        let total = 20 + 8 + payload.len();
        let mut ip = vec![0x45, 0, 0, 0, 0, 0, 0x40, 0, 64, 17, 0, 0, 192, 168, 1, 201, 255, 255, 255, 255];
        ip[2..4].copy_from_slice(&(total as u16).to_be_bytes());
        ip.extend_from_slice(&sport.to_be_bytes());
        ip.extend_from_slice(&dport.to_be_bytes());
        ip.extend_from_slice(&((8 + payload.len()) as u16).to_be_bytes());
        ip.extend_from_slice(&[0, 0]);
        ip.extend_from_slice(payload);
        ip
    }

    fn ethernet(ethertype: u16, body: &[u8]) -> Vec<u8> {
        let mut f = vec![0xff; 12];
        f.extend_from_slice(&ethertype.to_be_bytes());
        f.extend_from_slice(body);
        f
    }

    #[test]
    fn frames_unwrap_to_udp() {
        let ip = udp_ipv4(b"hello", 2368, 2368);
        let f = ethernet(0x0800, &ip);
        let u = parse_udp_frame(DataLink::ETHERNET, &f).unwrap();
        assert_eq!((u.src_port, u.dst_port, u.payload), (2368, 2368, &b"hello"[..]));

        // VLAN tag, and Ethernet padding after the IP packet.
        let mut tagged = ethernet(0x8100, &[0x00, 0x05, 0x08, 0x00]);
        tagged.extend_from_slice(&ip);
        tagged.extend_from_slice(&[0; 10]);
        let u = parse_udp_frame(DataLink::ETHERNET, &tagged).unwrap();
        assert_eq!(u.payload, b"hello");

        let mut sll = vec![0u8; 14];
        sll.extend_from_slice(&[0x08, 0x00]);
        sll.extend_from_slice(&ip);
        assert_eq!(parse_udp_frame(DataLink::LINUX_SLL, &sll).unwrap().payload, b"hello");
        assert_eq!(parse_udp_frame(DataLink::RAW, &ip).unwrap().dst_port, 2368);
        let mut null = vec![2, 0, 0, 0];
        null.extend_from_slice(&ip);
        assert!(parse_udp_frame(DataLink::NULL, &null).is_ok());
    }

    #[test]
    fn bad_frames_are_classified() {
        let ip = udp_ipv4(b"hello", 1, 2);
        let f = ethernet(0x0800, &ip);
        for cut in 0..f.len() {
            assert!(parse_udp_frame(DataLink::ETHERNET, &f[..cut]).is_err(), "{cut}");
        }
        assert_eq!(parse_udp_frame(DataLink::ETHERNET, &ethernet(0x86DD, &ip)), Err(FrameError::NotIpv4));
        let mut tcp = ip.clone();
        tcp[9] = 6;
        assert_eq!(parse_udp_frame(DataLink::RAW, &tcp), Err(FrameError::NotUdp));
        let mut frag = ip.clone();
        frag[6] = 0x20;
        assert_eq!(parse_udp_frame(DataLink::RAW, &frag), Err(FrameError::Fragment));
        let mut bad_udp_len = ip.clone();
        bad_udp_len[24..26].copy_from_slice(&4u16.to_be_bytes());
        assert_eq!(parse_udp_frame(DataLink::RAW, &bad_udp_len), Err(FrameError::Malformed));
        // An overlong IP length (VLP-16 position packets) is tolerated...
        let mut long_ip = ip.clone();
        long_ip[2..4].copy_from_slice(&1234u16.to_be_bytes());
        assert_eq!(parse_udp_frame(DataLink::RAW, &long_ip).unwrap().payload, b"hello");
        // ... but not a UDP datagram longer than the bytes captured.
        assert_eq!(parse_udp_frame(DataLink::RAW, &long_ip[..long_ip.len() - 1]), Err(FrameError::Truncated));
        assert_eq!(parse_udp_frame(DataLink::PPP, &ip), Err(FrameError::UnsupportedLink));
    }

    fn pcap_file(frames: &[Vec<u8>]) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&0xa1b2c3d4u32.to_le_bytes());
        out.extend_from_slice(&2u16.to_le_bytes());
        out.extend_from_slice(&4u16.to_le_bytes());
        out.extend_from_slice(&[0; 8]);
        out.extend_from_slice(&65535u32.to_le_bytes());
        out.extend_from_slice(&1u32.to_le_bytes());
        for (i, f) in frames.iter().enumerate() {
            out.extend_from_slice(&(1000 + i as u32).to_le_bytes());
            out.extend_from_slice(&500u32.to_le_bytes());
            out.extend_from_slice(&(f.len() as u32).to_le_bytes());
            out.extend_from_slice(&(f.len() as u32).to_le_bytes());
            out.extend_from_slice(f);
        }
        out
    }

    #[test]
    fn pcap_replay_counts_and_skips() {
        let good = ethernet(0x0800, &udp_ipv4(&[7u8; 1206], 2368, 2368));
        let arp = ethernet(0x0806, &[0; 28]);
        let short = good[..30].to_vec();
        let bytes = pcap_file(&[good.clone(), arp, short, good.clone()]);
        let mut replay = PcapReplay::new(Cursor::new(bytes.clone())).unwrap();
        let mut got = Vec::new();
        while let Some(d) = replay.next_datagram() {
            let d = d.unwrap();
            got.push((d.timestamp, d.dst_port, d.payload.len()));
        }
        assert_eq!(got.len(), 2);
        assert_eq!(got[0], (Duration::new(1000, 500_000), 2368, 1206));
        let st = replay.stats();
        assert_eq!((st.frames, st.datagrams, st.not_ipv4, st.malformed), (4, 2, 1, 1));

        // A file cut inside its last record (data or header): the complete records, then the end,
        // the torn tail counted.
        let last = bytes.len() - (16 + good.len());
        for cut in [bytes.len() - 100, last + 15, last + 1] {
            let (ok, errors, replay) = replay_all(&bytes[..cut]);
            assert_eq!((ok, errors), (1, 0), "cut at {cut}");
            let expected = if cut - last < 16 { 16 } else { 16 + good.len() };
            assert_eq!(replay.stats().torn_tail, Some(TornTail { record: 4, have: cut - last, expected }));
            assert_eq!(replay.stats().records, 3);
        }
        let (ok, errors, replay) = replay_all(&bytes[..last]);
        assert_eq!((ok, errors, replay.stats().torn_tail), (1, 0, None), "a cut between records is no tear");

        // A record length no capture writes (in the middle, or in the last record), or a captured
        // length above the original length: corrupt, one error naming the record, then the end.
        let second = 24 + 16 + good.len();
        for (at, value) in [(second + 8, 0xFFFF_FF00u32), (last + 8, 0xFFFF_FF00), (second + 12, 10)] {
            let mut bad = bytes.clone();
            bad[at..at + 4].copy_from_slice(&value.to_le_bytes());
            let (_, errors, mut replay) = replay_all(&bad);
            assert_eq!(errors, 1, "{at}");
            assert!(replay.next_datagram().is_none());
        }
        let mut bad = bytes.clone();
        bad[second + 8..second + 12].copy_from_slice(&0xFFFF_FF00u32.to_le_bytes());
        let mut replay = PcapReplay::new(Cursor::new(bad)).unwrap();
        assert!(replay.next_datagram().unwrap().is_ok());
        let err = replay.next_datagram().unwrap().unwrap_err().to_string();
        assert!(err.starts_with(&format!("corrupt capture: record 2 at byte {second}: ")), "{err}");

        assert!(matches!(PcapReplay::new(Cursor::new(vec![1, 2, 3, 4, 5])), Err(ReplayError::UnknownFormat(_))));
        assert!(matches!(PcapReplay::new(Cursor::new(vec![0xd4, 0xc3])), Err(ReplayError::TooShort(2))));
        assert!(matches!(
            PcapReplay::new(Cursor::new(vec![0xd4, 0xc3, 0xb2, 0xa1, 0])),
            Err(ReplayError::BadHeader(_))
        ));
    }

    fn replay_all(bytes: &[u8]) -> (usize, usize, PcapReplay<Cursor<Vec<u8>>>) {
        let mut replay = PcapReplay::new(Cursor::new(bytes.to_vec())).unwrap();
        let (mut ok, mut errors) = (0, 0);
        while let Some(d) = replay.next_datagram() {
            match d {
                Ok(_) => ok += 1,
                Err(_) => errors += 1,
            }
        }
        (ok, errors, replay)
    }

    #[test]
    fn pcapng_timestamps() {
        let raw = Duration::from_nanos(1_500_000); // 1.5 s in microseconds
        assert_eq!(pcapng_time(raw, 6), Some(Duration::from_millis(1500)));
        assert_eq!(pcapng_time(Duration::from_nanos(7), 9), Some(Duration::from_nanos(7)));
        assert_eq!(pcapng_time(Duration::from_nanos(1024), 0x8A), Some(Duration::from_secs(1)));
        assert_eq!(pcapng_time(raw, 200), None);
    }

    #[test]
    fn raw_replay() {
        let mut data = vec![1u8; 3 * DATA_PACKET_LEN];
        data.extend_from_slice(&[9; 10]);
        let mut r = RawReplay::new(Cursor::new(data));
        let mut n = 0;
        while let Some(p) = r.next_payload() {
            assert_eq!(p.unwrap().len(), DATA_PACKET_LEN);
            n += 1;
        }
        assert_eq!((n, r.payloads(), r.trailing_bytes()), (3, 3, 10));
    }
}
