//! Writing data packets to a pcap file, as a capture of the sensor's UDP traffic would hold them.
//!
//! Each payload is wrapped in Ethernet II, IPv4 (valid header checksum, don't-fragment, TTL
//! 255) and UDP (checksum 0: "none", allowed on IPv4, as Velodyne sensors send it) from
//! 192.168.1.201:2368 to 192.168.1.100:2368, the factory defaults. Classic pcap, little endian,
//! microsecond timestamps, link type Ethernet. Nothing is sent anywhere: files only.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::time::Duration;

use pcap_file::pcap::{PcapHeader, PcapPacket, PcapWriter};
use pcap_file::{DataLink, Endianness, PcapError, TsResolution};

use crate::sensor::pcap::DATA_PORT;

/// Source address: the sensor's factory default.
pub(crate) const SENSOR_IP: [u8; 4] = [192, 168, 1, 201];
/// Destination address: the host the manuals configure.
pub(crate) const HOST_IP: [u8; 4] = [192, 168, 1, 100];
/// Source MAC: Velodyne's OUI (60:76:88) with a made-up device part.
pub(crate) const SENSOR_MAC: [u8; 6] = [0x60, 0x76, 0x88, 0x00, 0x00, 0x01];
/// Destination MAC: a locally administered made-up address.
pub(crate) const HOST_MAC: [u8; 6] = [0x02, 0x00, 0x00, 0x00, 0x00, 0x64];
/// Bytes of Ethernet, IPv4 and UDP headers before the payload.
pub const HEADERS_LEN: usize = 14 + 20 + 8;

/// The Internet checksum (RFC 1071) of `bytes`: one's complement of the one's complement sum
/// of 16-bit big-endian words. A header with its checksum in place sums to 0.
pub fn internet_checksum(bytes: &[u8]) -> u16 {
    let mut sum: u32 = 0;
    for pair in bytes.chunks(2) {
        let word =
            if pair.len() == 2 { u16::from_be_bytes([pair[0], pair[1]]) } else { u16::from_be_bytes([pair[0], 0]) };
        sum += word as u32;
    }
    while sum > 0xFFFF {
        sum = (sum & 0xFFFF) + (sum >> 16);
    }
    !(sum as u16)
}

/// Appends the Ethernet frame carrying `payload` from the sensor to the host to `frame` (cleared first).
pub(crate) fn udp_frame(frame: &mut Vec<u8>, ip_id: u16, payload: &[u8]) {
    frame.clear();
    frame.extend_from_slice(&HOST_MAC);
    frame.extend_from_slice(&SENSOR_MAC);
    frame.extend_from_slice(&0x0800u16.to_be_bytes());
    let ip_start = frame.len();
    let total = (20 + 8 + payload.len()) as u16;
    frame.extend_from_slice(&[0x45, 0x00]);
    frame.extend_from_slice(&total.to_be_bytes());
    frame.extend_from_slice(&ip_id.to_be_bytes());
    frame.extend_from_slice(&0x4000u16.to_be_bytes()); // don't fragment, offset 0
    frame.extend_from_slice(&[255, 17, 0, 0]); // TTL, UDP, checksum placeholder
    frame.extend_from_slice(&SENSOR_IP);
    frame.extend_from_slice(&HOST_IP);
    let checksum = internet_checksum(&frame[ip_start..ip_start + 20]);
    frame[ip_start + 10..ip_start + 12].copy_from_slice(&checksum.to_be_bytes());
    frame.extend_from_slice(&DATA_PORT.to_be_bytes());
    frame.extend_from_slice(&DATA_PORT.to_be_bytes());
    frame.extend_from_slice(&((8 + payload.len()) as u16).to_be_bytes());
    frame.extend_from_slice(&[0, 0]);
    frame.extend_from_slice(payload);
}

/// A pcap file being written, one UDP datagram per record.
pub(crate) struct PcapOut<W: Write> {
    writer: PcapWriter<W>,
    ip_id: u16,
    frame: Vec<u8>,
    records: u64,
}

impl PcapOut<BufWriter<File>> {}

impl<W: Write> PcapOut<W> {
    /// Writes the file header to `writer`.
    pub(crate) fn new(writer: W) -> Result<Self, PcapError> {
        let header = PcapHeader {
            datalink: DataLink::ETHERNET,
            ts_resolution: TsResolution::MicroSecond,
            endianness: Endianness::Little,
            ..PcapHeader::default()
        };
        Ok(PcapOut { writer: PcapWriter::with_header(writer, header)?, ip_id: 0, frame: Vec::new(), records: 0 })
    }

    /// Appends one datagram captured at `time` (since the Unix epoch; whole microseconds are kept).
    pub(crate) fn write_datagram(&mut self, time: Duration, payload: &[u8]) -> Result<(), PcapError> {
        udp_frame(&mut self.frame, self.ip_id, payload);
        self.ip_id = self.ip_id.wrapping_add(1);
        let time = Duration::from_micros(time.as_micros() as u64);
        let packet = PcapPacket::new(time, self.frame.len() as u32, &self.frame);
        self.writer.write_packet(&packet)?;
        self.records += 1;
        Ok(())
    }

    /// Records written so far.
    #[cfg(test)]
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Flushes and returns the underlying writer.
    pub(crate) fn finish(self) -> Result<W, PcapError> {
        let mut w = self.writer.into_writer();
        w.flush().map_err(PcapError::IoError)?;
        Ok(w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::pcap::PcapReplay;

    #[test]
    fn checksum_of_a_known_header() {
        // The example of RFC 1071's usual illustration (Wikipedia, "IPv4 header checksum").
        let mut h = [
            0x45, 0x00, 0x00, 0x73, 0x00, 0x00, 0x40, 0x00, 0x40, 0x11, 0x00, 0x00, 0xc0, 0xa8, 0x00, 0x01, 0xc0, 0xa8,
            0x00, 0xc7,
        ];
        assert_eq!(internet_checksum(&h), 0xb861);
        h[10..12].copy_from_slice(&0xb861u16.to_be_bytes());
        assert_eq!(internet_checksum(&h), 0);
    }

    #[test]
    fn frames_read_back() {
        let payload: Vec<u8> = (0..1206).map(|i| (i % 251) as u8).collect();
        let mut out = PcapOut::new(Vec::new()).unwrap();
        out.write_datagram(Duration::new(1_704_067_200, 1_500), &payload).unwrap();
        out.write_datagram(Duration::new(1_704_067_200, 1_329_000), &payload).unwrap();
        assert_eq!(out.records(), 2);
        let bytes = out.finish().unwrap();
        assert_eq!(bytes.len(), 24 + 2 * (16 + HEADERS_LEN + 1206));
        assert_eq!(internet_checksum(&bytes[24 + 16 + 14..24 + 16 + 34]), 0);
        let mut replay = PcapReplay::new(bytes.as_slice()).unwrap();
        let d = replay.next_datagram().unwrap().unwrap();
        assert_eq!((d.src_port, d.dst_port, d.payload.len()), (2368, 2368, 1206));
        assert_eq!(d.payload, payload.as_slice());
        assert_eq!(d.timestamp, Duration::new(1_704_067_200, 1_000));
        let d = replay.next_datagram().unwrap().unwrap();
        assert_eq!(d.timestamp, Duration::new(1_704_067_200, 1_329_000));
        assert!(replay.next_datagram().is_none());
    }
}
