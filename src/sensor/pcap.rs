//! Replay of recorded sensor traffic: pcap and pcapng captures, and raw payload files.
//!
//! Frames are unwrapped down to UDP: Ethernet II (with up to two 802.1Q / 802.1ad tags),
//! Linux cooked capture (SLL and SLL2), BSD loopback, or raw IP link types; then IPv4 and
//! UDP. Anything else (IPv6, TCP, IP fragments, lengths that do not add up) is counted in
//! [`ReplayStats`] and skipped, never fatal. IP and UDP checksums are not verified
//! (checksum offload leaves them unset in many captures). A capture whose record structure is
//! broken (truncated file, corrupt block) ends the replay with one error.

use std::fs::File;
use std::io::{self, BufReader, Chain, Cursor, Read};
use std::path::Path;
use std::time::Duration;

use pcap_file::pcap::PcapReader;
use pcap_file::pcapng::blocks::interface_description::InterfaceDescriptionOption;
use pcap_file::pcapng::{Block, PcapNgReader};
use pcap_file::{DataLink, PcapError, TsResolution};

use super::packet::DATA_PACKET_LEN;

/// Velodyne data packets are sent to this UDP port by default.
pub const DATA_PORT: u16 = 2368;
/// Velodyne position packets are sent to this UDP port by default.
pub const POSITION_PORT: u16 = 8308;

/// Why a capture could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Reading the file failed.
    #[error("cannot read capture: {0}")]
    Io(#[from] io::Error),
    /// The pcap/pcapng structure is broken.
    #[error("corrupt capture: {0}")]
    Pcap(#[from] PcapError),
    /// The file starts with neither a pcap nor a pcapng magic number.
    #[error("not a pcap or pcapng file (magic {0:02x?})")]
    UnknownFormat([u8; 4]),
}

/// Why a frame yielded no UDP payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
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
pub struct UdpFrame<'a> {
    /// UDP source port.
    pub src_port: u16,
    /// UDP destination port.
    pub dst_port: u16,
    /// UDP payload.
    pub payload: &'a [u8],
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
    /// Frames (packet records) read.
    pub frames: u64,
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
pub fn parse_udp_frame(link: DataLink, frame: &[u8]) -> Result<UdpFrame<'_>, FrameError> {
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

/// The reader after its first four bytes were read to identify the format.
pub type Sniffed<R> = Chain<Cursor<[u8; 4]>, R>;

enum Source<R: Read> {
    Pcap {
        reader: PcapReader<Sniffed<R>>,
        link: DataLink,
        nanos: bool,
    },
    PcapNg {
        reader: PcapNgReader<Sniffed<R>>,
        /// Link type and `if_tsresol` of each interface of the current section.
        interfaces: Vec<(DataLink, u8)>,
    },
}

/// Reads the UDP datagrams of a pcap or pcapng capture, one at a time.
pub struct PcapReplay<R: Read> {
    source: Source<R>,
    stats: ReplayStats,
    payload: Vec<u8>,
    meta: (Duration, u16, u16),
    done: bool,
}

impl PcapReplay<BufReader<File>> {
    /// Opens a capture file (format detected from its magic number).
    pub fn open(path: &Path) -> Result<Self, ReplayError> {
        PcapReplay::new(BufReader::new(File::open(path)?))
    }
}

impl<R: Read> PcapReplay<R> {
    /// Wraps a reader positioned at the start of a pcap or pcapng stream.
    pub fn new(mut reader: R) -> Result<Self, ReplayError> {
        let mut magic = [0u8; 4];
        reader.read_exact(&mut magic)?;
        let chained = Cursor::new(magic).chain(reader);
        let source = match magic {
            [0xd4, 0xc3, 0xb2, 0xa1]
            | [0xa1, 0xb2, 0xc3, 0xd4]
            | [0x4d, 0x3c, 0xb2, 0xa1]
            | [0xa1, 0xb2, 0x3c, 0x4d] => {
                let reader = PcapReader::new(chained)?;
                let header = reader.header();
                Source::Pcap { link: header.datalink, nanos: header.ts_resolution == TsResolution::NanoSecond, reader }
            }
            [0x0a, 0x0d, 0x0d, 0x0a] => Source::PcapNg { reader: PcapNgReader::new(chained)?, interfaces: Vec::new() },
            other => return Err(ReplayError::UnknownFormat(other)),
        };
        Ok(PcapReplay {
            source,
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

    /// The next UDP datagram; `None` at the end. After an error, always `None`.
    /// The payload buffer is reused: no allocation per datagram.
    #[allow(clippy::should_implement_trait)]
    pub fn next_datagram(&mut self) -> Option<Result<Datagram<'_>, ReplayError>> {
        if self.done {
            return None;
        }
        let PcapReplay { source, stats, payload, meta, done } = self;
        loop {
            let found = match source {
                Source::Pcap { reader, link, nanos } => {
                    let raw = match reader.next_raw_packet() {
                        None => {
                            *done = true;
                            return None;
                        }
                        Some(Err(e)) => {
                            *done = true;
                            return Some(Err(e.into()));
                        }
                        Some(Ok(raw)) => raw,
                    };
                    stats.frames += 1;
                    let frac_ns = if *nanos { raw.ts_frac as u64 } else { raw.ts_frac as u64 * 1000 };
                    if frac_ns >= 1_000_000_000 {
                        stats.unsupported += 1;
                        continue;
                    }
                    let ts = Duration::new(raw.ts_sec as u64, frac_ns as u32);
                    match parse_udp_frame(*link, &raw.data) {
                        Ok(f) => {
                            payload.clear();
                            payload.extend_from_slice(f.payload);
                            *meta = (ts, f.src_port, f.dst_port);
                            true
                        }
                        Err(e) => {
                            stats.count(e);
                            false
                        }
                    }
                }
                Source::PcapNg { reader, interfaces } => {
                    let block = match reader.next_block() {
                        None => {
                            *done = true;
                            return None;
                        }
                        Some(Err(e)) => {
                            *done = true;
                            return Some(Err(e.into()));
                        }
                        Some(Ok(b)) => b,
                    };
                    let (interface, raw_ts, data) = match &block {
                        Block::SectionHeader(_) => {
                            interfaces.clear();
                            continue;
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
                            continue;
                        }
                        Block::EnhancedPacket(epb) => (epb.interface_id as usize, epb.timestamp, &epb.data),
                        Block::SimplePacket(spb) => (0, Duration::ZERO, &spb.data),
                        _ => continue,
                    };
                    stats.frames += 1;
                    let Some(&(link, tsresol)) = interfaces.get(interface) else {
                        stats.unsupported += 1;
                        continue;
                    };
                    let Some(ts) = pcapng_time(raw_ts, tsresol) else {
                        stats.unsupported += 1;
                        continue;
                    };
                    match parse_udp_frame(link, data) {
                        Ok(f) => {
                            payload.clear();
                            payload.extend_from_slice(f.payload);
                            *meta = (ts, f.src_port, f.dst_port);
                            true
                        }
                        Err(e) => {
                            stats.count(e);
                            false
                        }
                    }
                }
            };
            if found {
                stats.datagrams += 1;
                return Some(Ok(Datagram {
                    timestamp: meta.0,
                    src_port: meta.1,
                    dst_port: meta.2,
                    payload: payload.as_slice(),
                }));
            }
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
    pub fn new(reader: R) -> Self {
        RawReplay { reader, buf: [0; DATA_PACKET_LEN], payloads: 0, trailing_bytes: 0, done: false }
    }

    /// Payloads returned so far.
    pub fn payloads(&self) -> u64 {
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

        // A file cut inside a record: the good records, then one error, then the end.
        let cut = &bytes[..bytes.len() - 100];
        let mut replay = PcapReplay::new(Cursor::new(cut.to_vec())).unwrap();
        let mut ok = 0;
        let mut errors = 0;
        while let Some(d) = replay.next_datagram() {
            match d {
                Ok(_) => ok += 1,
                Err(_) => errors += 1,
            }
        }
        assert_eq!((ok, errors), (1, 1));
        assert!(replay.next_datagram().is_none());

        assert!(matches!(PcapReplay::new(Cursor::new(vec![1, 2, 3, 4, 5])), Err(ReplayError::UnknownFormat(_))));
        assert!(PcapReplay::new(Cursor::new(vec![0xd4, 0xc3])).is_err());
        assert!(PcapReplay::new(Cursor::new(vec![0xd4, 0xc3, 0xb2, 0xa1, 0])).is_err());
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
