//! The Velodyne data path: UDP payloads in, calibrated points and full revolutions out.
//!
//! Stages, one file each: [`source`] (payloads from a socket, or from a recording [`replay`]ed
//! through [`pcap`]) -> [`packet`] (typed, validated
//! views of payloads; the GPS sentence of position packets in [`nmea_rmc`]) -> [`decode`] (points of one packet, with a [`calibration`] and a
//! [`model`]) -> [`assemble`] (revolutions and fault statistics; the stream's model checked or
//! taken from it by [`identify`]). Bad input is counted and
//! dropped at every stage; nothing here panics on data.

pub mod assemble;
pub mod calibration;
pub mod decode;
pub(crate) mod identify;
pub mod model;
pub mod nmea_rmc;
pub mod packet;
pub mod pcap;
pub mod replay;
pub mod source;

pub use assemble::{AssemblerConfig, Scan, ScanAssembler, ScanStats, StreamRefusal};
pub use calibration::{Calibration, CalibrationError, LaserCorrection};
pub use decode::{
    AzimuthWindow, DecodeError, DecodeSummary, Decoder, DecoderConfig, DualSelection, PacketPoints, Point, ReturnKind,
};
pub use identify::{ModelMismatch, StreamEvidence, IDENTIFY_WINDOW};
pub use model::{BankLayout, SensorModel};
pub use nmea_rmc::{NmeaError, Rmc};
pub use packet::{DataPacket, PacketError, PositionPacket, ProductId, ReturnMode};
pub use pcap::{Datagram, PcapReplay, RawReplay, ReplayError, ReplayStats, TornTail};
pub use replay::{Capture, Pace};
pub use source::{
    CaptureError, PayloadSource, Received, Silence, SourceError, SourceStats, UdpConfig, UdpSource, DATA_PORT,
    STOP_CHECK,
};
