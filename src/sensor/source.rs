//! Recorded captures as one stream of Velodyne data payloads: pcap/pcapng (filtered by UDP port)
//! or raw files of back-to-back 1206-byte payloads.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use super::pcap::{PcapReplay, RawReplay, ReplayError};

/// Default UDP port of Velodyne data packets.
pub const DATA_PORT: u16 = 2368;

/// Errors of a capture source.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The capture could not be opened or read.
    #[error("{0}")]
    Replay(#[from] ReplayError),
    /// Reading a raw payload file failed.
    #[error("raw capture: {0}")]
    Io(#[from] std::io::Error),
}

/// A recorded capture yielding data payloads.
pub enum Capture {
    /// A pcap or pcapng file; only datagrams to `port` are data.
    Pcap {
        /// The replay.
        replay: Box<PcapReplay<BufReader<File>>>,
        /// Destination port of data packets.
        port: u16,
        /// The current payload (copied out of the replay's buffer; allocated once).
        payload: Vec<u8>,
    },
    /// Back-to-back 1206-byte payloads.
    Raw(RawReplay<BufReader<File>>),
}

impl Capture {
    /// Open `path`: pcap/pcapng by magic number, anything else as raw payloads.
    pub fn open(path: &Path, port: u16) -> Result<Self, SourceError> {
        match PcapReplay::open(path) {
            Ok(replay) => Ok(Capture::Pcap { replay: Box::new(replay), port, payload: Vec::with_capacity(65_536) }),
            Err(ReplayError::UnknownFormat(_)) => Ok(Capture::Raw(RawReplay::open(path)?)),
            Err(e) => Err(e.into()),
        }
    }

    /// The next data payload; `None` at the end of the capture.
    pub fn next_payload(&mut self) -> Option<Result<&[u8], SourceError>> {
        match self {
            Capture::Pcap { replay, port, payload } => loop {
                match replay.next_datagram()? {
                    Ok(d) if d.dst_port == *port => {
                        payload.clear();
                        payload.extend_from_slice(d.payload);
                        return Some(Ok(payload.as_slice()));
                    }
                    Ok(_) => continue,
                    Err(e) => return Some(Err(e.into())),
                }
            },
            Capture::Raw(raw) => raw.next_payload().map(|r| r.map_err(SourceError::from)),
        }
    }
}
