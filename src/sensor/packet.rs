//! Zero-copy views over Velodyne UDP payloads (smoltcp `wire` style).
//!
//! [`DataPacket::new_checked`] validates a 1206-byte data payload once (length, bank ids,
//! azimuth range); the accessors then read fields without copying and cannot fail.
//! [`DataPacketMut`] is the emit side: setters that write the same fields at the same offsets.
//! [`PositionPacket::new_checked`] does the same for the 512-byte position (GPS) payload, whose
//! NMEA sentence [`super::nmea_rmc`] parses.
//!
//! Layout of a data payload (all multi-byte fields little endian):
//!
//! | offset          | size | field                                              |
//! |-----------------|------|----------------------------------------------------|
//! | 100 * b + 0     | 2    | bank id: 0xEEFF, 0xDDFF, 0xCCFF or 0xBBFF          |
//! | 100 * b + 2     | 2    | azimuth, 0.01 degree, 0..=35999                    |
//! | 100 * b + 4 + 3c| 3    | return c (0..32): distance u16, intensity u8       |
//! | 1200            | 4    | timestamp, microseconds past the hour              |
//! | 1204            | 1    | return mode (0x37 strongest, 0x38 last, 0x39 dual) |
//! | 1205            | 1    | product id                                         |

use core::fmt;

use super::nmea_rmc::{parse_rmc, NmeaError, Rmc};

/// Length of a data packet payload (UDP port 2368).
pub const DATA_PACKET_LEN: usize = 1206;
/// Length of a position packet payload (UDP port 8308).
pub const POSITION_PACKET_LEN: usize = 512;
/// Data blocks in one data packet.
pub const BLOCKS_PER_PACKET: usize = 12;
/// Returns (channels) in one data block.
pub const RETURNS_PER_BLOCK: usize = 32;
/// Bytes in one data block.
pub const BLOCK_LEN: usize = 100;
/// Returns in one data packet.
pub const RETURNS_PER_PACKET: usize = BLOCKS_PER_PACKET * RETURNS_PER_BLOCK;
/// Azimuth values are below this (0.01 degree units).
pub const AZIMUTH_UNITS: u16 = 36_000;
/// Microseconds in one hour: the period of the packet timestamp.
pub(crate) const MICROS_PER_HOUR: u32 = 3_600_000_000;

/// Offset of the bank id (u16) within a block.
pub const BANK_ID_OFFSET: usize = 0;
/// Offset of the azimuth (u16) within a block.
pub const AZIMUTH_OFFSET: usize = 2;
/// Offset of the first return within a block.
pub const RETURNS_OFFSET: usize = 4;
/// Bytes of one return: distance (u16), then intensity (u8).
pub const RETURN_LEN: usize = 3;
/// Offset of the timestamp (u32) in a data payload.
pub const TIMESTAMP_OFFSET: usize = 1200;
/// Offset of the return mode byte in a data payload.
pub const RETURN_MODE_OFFSET: usize = 1204;
/// Offset of the product id byte in a data payload.
pub const PRODUCT_ID_OFFSET: usize = 1205;

/// Offset of return `channel` of block `block` in a data payload.
pub const fn return_offset(block: usize, channel: usize) -> usize {
    block * BLOCK_LEN + RETURNS_OFFSET + RETURN_LEN * channel
}

const POS_TIMESTAMP_OFFSET: usize = 198;
const POS_PPS_OFFSET: usize = 202;
const POS_NMEA_OFFSET: usize = 206;
const POS_NMEA_LEN: usize = 128;

/// Why a payload was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    /// The payload does not have the fixed length of its packet type.
    #[error("wrong payload length {got} (expected {expected})")]
    WrongLength {
        /// Bytes received.
        got: usize,
        /// Bytes required.
        expected: usize,
    },
    /// A block starts with an unknown bank id.
    #[error("block {block}: unknown bank id {id:#06x}")]
    BadBankId {
        /// Block index 0..12.
        block: usize,
        /// The id read.
        id: u16,
    },
    /// A block azimuth is 360 degrees or more.
    #[error("block {block}: azimuth {azimuth} is out of range")]
    BadAzimuth {
        /// Block index 0..12.
        block: usize,
        /// The azimuth read, 0.01 degree.
        azimuth: u16,
    },
}

/// Which group of 32 lasers a block holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Bank {
    /// 0xEEFF: lasers 0..32 (the only bank of 16/32-laser sensors).
    Upper,
    /// 0xDDFF: lasers 32..64.
    Lower,
    /// 0xCCFF: lasers 64..96 (VLS-128).
    Third,
    /// 0xBBFF: lasers 96..128 (VLS-128).
    Fourth,
}

impl Bank {
    /// Parses the little-endian bank id of a block.
    pub fn from_id(id: u16) -> Option<Bank> {
        match id {
            0xEEFF => Some(Bank::Upper),
            0xDDFF => Some(Bank::Lower),
            0xCCFF => Some(Bank::Third),
            0xBBFF => Some(Bank::Fourth),
            _ => None,
        }
    }

    /// The bank id as it appears in the packet (read little endian).
    pub(crate) fn id(self) -> u16 {
        match self {
            Bank::Upper => 0xEEFF,
            Bank::Lower => 0xDDFF,
            Bank::Third => 0xCCFF,
            Bank::Fourth => 0xBBFF,
        }
    }

    /// Index of the bank's first laser (0, 32, 64 or 96).
    pub(crate) fn laser_base(self) -> usize {
        match self {
            Bank::Upper => 0,
            Bank::Lower => 32,
            Bank::Third => 64,
            Bank::Fourth => 96,
        }
    }
}

/// The return mode factory byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReturnMode {
    /// 0x37: strongest return only.
    Strongest,
    /// 0x38: last return only.
    Last,
    /// 0x39: both; blocks come in pairs (even: last, odd: strongest or second strongest).
    Dual,
    /// Any other value (HDL-64E packets carry status bytes here instead).
    Unknown(u8),
}

impl ReturnMode {
    /// Interprets the factory byte.
    pub fn from_byte(b: u8) -> ReturnMode {
        match b {
            0x37 => ReturnMode::Strongest,
            0x38 => ReturnMode::Last,
            0x39 => ReturnMode::Dual,
            other => ReturnMode::Unknown(other),
        }
    }

    /// The factory byte (the inverse of [`ReturnMode::from_byte`]).
    pub(crate) fn byte(self) -> u8 {
        match self {
            ReturnMode::Strongest => 0x37,
            ReturnMode::Last => 0x38,
            ReturnMode::Dual => 0x39,
            ReturnMode::Unknown(b) => b,
        }
    }
}

/// The product id factory byte. Not unique: some VLP-16 firmware reports 0x21.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ProductId {
    /// 0x21.
    Hdl32e,
    /// 0x22 (also the Puck LITE).
    Vlp16,
    /// 0x24.
    PuckHiRes,
    /// 0x28.
    Vlp32c,
    /// 0x31.
    Velarray,
    /// 0xA1, or 0x63 as listed in the VLP-16/VLP-32C manuals' factory byte table.
    Vls128,
    /// Any other value.
    Unknown(u8),
}

impl ProductId {
    /// Interprets the factory byte.
    pub fn from_byte(b: u8) -> ProductId {
        match b {
            0x21 => ProductId::Hdl32e,
            0x22 => ProductId::Vlp16,
            0x24 => ProductId::PuckHiRes,
            0x28 => ProductId::Vlp32c,
            0x31 => ProductId::Velarray,
            0xA1 | 0x63 => ProductId::Vls128,
            other => ProductId::Unknown(other),
        }
    }

    /// The factory byte (0xA1 for the VLS-128); [`ProductId::from_byte`] reads it back as `self`.
    pub(crate) fn byte(self) -> u8 {
        match self {
            ProductId::Hdl32e => 0x21,
            ProductId::Vlp16 => 0x22,
            ProductId::PuckHiRes => 0x24,
            ProductId::Vlp32c => 0x28,
            ProductId::Velarray => 0x31,
            ProductId::Vls128 => 0xA1,
            ProductId::Unknown(b) => b,
        }
    }
}

/// One return of one laser channel, as sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawReturn {
    /// Distance in sensor units (2 mm or 4 mm by model); 0 means no return.
    pub(crate) distance: u16,
    /// Calibrated reflectivity 0..=255.
    pub intensity: u8,
}

/// A view of one 100-byte data block.
#[derive(Clone, Copy)]
pub(crate) struct Block<'a> {
    bytes: &'a [u8],
}

impl<'a> Block<'a> {
    /// The bank this block belongs to.
    pub(crate) fn bank(&self) -> Bank {
        // Checked in `DataPacket::new_checked`.
        Bank::from_id(read_u16(self.bytes, BANK_ID_OFFSET)).unwrap_or(Bank::Upper)
    }

    /// Azimuth of the block's first firing, 0.01 degree, 0..36000.
    pub(crate) fn azimuth(&self) -> u16 {
        read_u16(self.bytes, AZIMUTH_OFFSET)
    }

    /// Return of channel `c` (0..32); `None` outside that range.
    pub(crate) fn channel(&self, c: usize) -> Option<RawReturn> {
        if c >= RETURNS_PER_BLOCK {
            return None;
        }
        let o = RETURNS_OFFSET + RETURN_LEN * c;
        Some(RawReturn { distance: read_u16(self.bytes, o), intensity: self.bytes[o + 2] })
    }

    /// All 32 returns in channel order.
    pub(crate) fn returns(&self) -> impl Iterator<Item = RawReturn> + 'a {
        let bytes = self.bytes;
        (0..RETURNS_PER_BLOCK).map(move |c| {
            let o = RETURNS_OFFSET + RETURN_LEN * c;
            RawReturn { distance: read_u16(bytes, o), intensity: bytes[o + 2] }
        })
    }
}

impl fmt::Debug for Block<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Block").field("bank", &self.bank()).field("azimuth", &self.azimuth()).finish()
    }
}

/// A validated view of a 1206-byte data packet payload.
#[derive(Clone, Copy)]
pub struct DataPacket<'a> {
    bytes: &'a [u8],
}

impl<'a> DataPacket<'a> {
    /// Checks the length, and the bank id and azimuth of every block in use (all 12, but the
    /// first 8 of a VLS-128 dual-return packet, whose last four are padding); the view is then
    /// infallible.
    pub fn new_checked(bytes: &'a [u8]) -> Result<DataPacket<'a>, PacketError> {
        if bytes.len() != DATA_PACKET_LEN {
            return Err(PacketError::WrongLength { got: bytes.len(), expected: DATA_PACKET_LEN });
        }
        for block in 0..blocks_in_use(bytes) {
            let id = read_u16(bytes, block * BLOCK_LEN + BANK_ID_OFFSET);
            if Bank::from_id(id).is_none() {
                return Err(PacketError::BadBankId { block, id });
            }
            let azimuth = read_u16(bytes, block * BLOCK_LEN + AZIMUTH_OFFSET);
            if azimuth >= AZIMUTH_UNITS {
                return Err(PacketError::BadAzimuth { block, azimuth });
            }
        }
        Ok(DataPacket { bytes })
    }

    /// Blocks that carry returns: 8 in a VLS-128 dual-return packet (the rest is padding), else 12.
    pub fn blocks_in_use(&self) -> usize {
        blocks_in_use(self.bytes)
    }

    /// Block `i` (0..12); `None` outside that range.
    pub(crate) fn block(&self, i: usize) -> Option<Block<'a>> {
        if i >= BLOCKS_PER_PACKET {
            return None;
        }
        Some(Block { bytes: &self.bytes[i * BLOCK_LEN..(i + 1) * BLOCK_LEN] })
    }

    /// The 12 blocks in packet order.
    pub(crate) fn blocks(&self) -> impl Iterator<Item = Block<'a>> + 'a {
        let bytes = self.bytes;
        (0..BLOCKS_PER_PACKET).map(move |i| Block { bytes: &bytes[i * BLOCK_LEN..(i + 1) * BLOCK_LEN] })
    }

    /// Microseconds past the hour (of the first firing for most models).
    pub fn timestamp_us(&self) -> u32 {
        read_u32(self.bytes, TIMESTAMP_OFFSET)
    }

    /// The return mode factory byte.
    pub fn return_mode(&self) -> ReturnMode {
        ReturnMode::from_byte(self.bytes[RETURN_MODE_OFFSET])
    }

    /// The product id factory byte.
    pub fn product_id(&self) -> ProductId {
        ProductId::from_byte(self.bytes[PRODUCT_ID_OFFSET])
    }

    /// The raw payload.
    pub(crate) fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }
}

impl fmt::Debug for DataPacket<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("DataPacket")
            .field("timestamp_us", &self.timestamp_us())
            .field("return_mode", &self.return_mode())
            .field("product_id", &self.product_id())
            .field("first_azimuth", &read_u16(self.bytes, AZIMUTH_OFFSET))
            .finish()
    }
}

/// The emit side of [`DataPacket`]: writes the fields of a 1206-byte data payload in place.
///
/// Setters write any value, valid or not (an azimuth of 36000 or more, an unknown bank id), so
/// that [`DataPacket::new_checked`] is what decides. Block and channel indices out of range panic.
pub(crate) struct DataPacketMut<'a> {
    bytes: &'a mut [u8],
}

impl<'a> DataPacketMut<'a> {
    /// A writer over a payload buffer; checks the length only.
    #[cfg(test)]
    pub fn new_checked(bytes: &'a mut [u8]) -> Result<DataPacketMut<'a>, PacketError> {
        if bytes.len() != DATA_PACKET_LEN {
            return Err(PacketError::WrongLength { got: bytes.len(), expected: DATA_PACKET_LEN });
        }
        Ok(DataPacketMut { bytes })
    }

    /// A writer over a payload array (always the right length).
    pub(crate) fn from_array(bytes: &'a mut [u8; DATA_PACKET_LEN]) -> DataPacketMut<'a> {
        DataPacketMut { bytes }
    }

    /// Sets the bank id of block `block` (0..12).
    pub(crate) fn set_bank_id(&mut self, block: usize, id: u16) {
        write_u16(self.bytes, block_offset(block) + BANK_ID_OFFSET, id);
    }

    /// Sets the azimuth of block `block` (0..12), 0.01 degree.
    pub(crate) fn set_azimuth(&mut self, block: usize, azimuth: u16) {
        write_u16(self.bytes, block_offset(block) + AZIMUTH_OFFSET, azimuth);
    }

    /// Sets return `channel` (0..32) of block `block` (0..12).
    pub(crate) fn set_return(&mut self, block: usize, channel: usize, r: RawReturn) {
        assert!(channel < RETURNS_PER_BLOCK, "channel {channel} out of range");
        let o = block_offset(block) + RETURNS_OFFSET + RETURN_LEN * channel;
        write_u16(self.bytes, o, r.distance);
        self.bytes[o + 2] = r.intensity;
    }

    /// Sets the timestamp, microseconds past the hour.
    pub(crate) fn set_timestamp_us(&mut self, us: u32) {
        write_u32(self.bytes, TIMESTAMP_OFFSET, us);
    }

    /// Sets the return mode factory byte.
    pub(crate) fn set_return_mode(&mut self, mode: ReturnMode) {
        self.bytes[RETURN_MODE_OFFSET] = mode.byte();
    }

    /// Sets the product id factory byte.
    pub(crate) fn set_product_id(&mut self, id: ProductId) {
        self.bytes[PRODUCT_ID_OFFSET] = id.byte();
    }
}

fn block_offset(block: usize) -> usize {
    assert!(block < BLOCKS_PER_PACKET, "block {block} out of range");
    block * BLOCK_LEN
}

/// State of the PPS input as reported in a position packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PpsStatus {
    /// 0: no PPS detected.
    Absent,
    /// 1: synchronizing to PPS.
    Synchronizing,
    /// 2: PPS locked.
    Locked,
    /// 3: error.
    Error,
    /// Any other value.
    Unknown(u8),
}

impl PpsStatus {
    /// Interprets the status byte.
    pub(crate) fn from_byte(b: u8) -> PpsStatus {
        match b {
            0 => PpsStatus::Absent,
            1 => PpsStatus::Synchronizing,
            2 => PpsStatus::Locked,
            3 => PpsStatus::Error,
            other => PpsStatus::Unknown(other),
        }
    }
}

/// A validated view of a 512-byte position packet payload.
#[derive(Clone, Copy)]
pub struct PositionPacket<'a> {
    bytes: &'a [u8],
}

impl<'a> PositionPacket<'a> {
    /// Checks the length.
    pub fn new_checked(bytes: &'a [u8]) -> Result<PositionPacket<'a>, PacketError> {
        if bytes.len() != POSITION_PACKET_LEN {
            return Err(PacketError::WrongLength { got: bytes.len(), expected: POSITION_PACKET_LEN });
        }
        Ok(PositionPacket { bytes })
    }

    /// Microseconds past the hour.
    pub fn timestamp_us(&self) -> u32 {
        read_u32(self.bytes, POS_TIMESTAMP_OFFSET)
    }

    /// State of the PPS input.
    pub fn pps_status(&self) -> PpsStatus {
        PpsStatus::from_byte(self.bytes[POS_PPS_OFFSET])
    }

    /// The raw NMEA bytes up to the first NUL (may be empty).
    pub(crate) fn nmea_bytes(&self) -> &'a [u8] {
        let field = &self.bytes[POS_NMEA_OFFSET..POS_NMEA_OFFSET + POS_NMEA_LEN];
        let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
        &field[..end]
    }

    /// The NMEA sentence as text; `Empty` or `NotAscii` when unusable.
    pub(crate) fn nmea(&self) -> Result<&'a str, NmeaError> {
        let raw = self.nmea_bytes();
        if raw.is_empty() {
            return Err(NmeaError::Empty);
        }
        core::str::from_utf8(raw).map_err(|_| NmeaError::NotAscii)
    }

    /// Time and date from the packet's RMC sentence.
    pub fn rmc(&self) -> Result<Rmc, NmeaError> {
        parse_rmc(self.nmea()?)
    }

    /// The raw payload.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }
}

impl fmt::Debug for PositionPacket<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PositionPacket")
            .field("timestamp_us", &self.timestamp_us())
            .field("pps_status", &self.pps_status())
            .field("nmea", &self.nmea().ok())
            .finish()
    }
}

/// Blocks in use of a full-length data payload, by its factory bytes.
fn blocks_in_use(bytes: &[u8]) -> usize {
    let vls128 = ProductId::from_byte(bytes[PRODUCT_ID_OFFSET]) == ProductId::Vls128;
    if vls128 && ReturnMode::from_byte(bytes[RETURN_MODE_OFFSET]) == ReturnMode::Dual {
        8
    } else {
        BLOCKS_PER_PACKET
    }
}

fn read_u16(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}

fn write_u16(b: &mut [u8], o: usize, v: u16) {
    b[o..o + 2].copy_from_slice(&v.to_le_bytes());
}

fn read_u32(b: &[u8], o: usize) -> u32 {
    u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

fn write_u32(b: &mut [u8], o: usize, v: u32) {
    b[o..o + 4].copy_from_slice(&v.to_le_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    fn packet(az0: u16, step: u16) -> Vec<u8> {
        let mut p = vec![0u8; DATA_PACKET_LEN];
        for b in 0..BLOCKS_PER_PACKET {
            let o = b * BLOCK_LEN;
            p[o..o + 2].copy_from_slice(&0xEEFFu16.to_le_bytes());
            let az = (az0 + step * b as u16) % AZIMUTH_UNITS;
            p[o + 2..o + 4].copy_from_slice(&az.to_le_bytes());
            for c in 0..RETURNS_PER_BLOCK {
                let d = (1000 + c) as u16;
                p[o + 4 + 3 * c..o + 6 + 3 * c].copy_from_slice(&d.to_le_bytes());
                p[o + 6 + 3 * c] = c as u8;
            }
        }
        p[1200..1204].copy_from_slice(&123_456u32.to_le_bytes());
        p[1204] = 0x39;
        p[1205] = 0x28;
        p
    }

    #[test]
    fn data_packet_fields() {
        let p = packet(35_990, 20);
        let pkt = DataPacket::new_checked(&p).unwrap();
        assert_eq!(pkt.timestamp_us(), 123_456);
        assert_eq!(pkt.return_mode(), ReturnMode::Dual);
        assert_eq!(pkt.product_id(), ProductId::Vlp32c);
        let b1 = pkt.block(1).unwrap();
        assert_eq!(b1.bank(), Bank::Upper);
        assert_eq!(b1.azimuth(), 10);
        assert_eq!(b1.channel(31), Some(RawReturn { distance: 1031, intensity: 31 }));
        assert_eq!(b1.channel(32), None);
        assert!(pkt.block(12).is_none());
        assert_eq!(pkt.blocks().count(), 12);
        assert_eq!(pkt.blocks().next().unwrap().returns().count(), 32);
    }

    #[test]
    fn data_packet_rejects_bad_input() {
        let p = packet(0, 20);
        assert_eq!(
            DataPacket::new_checked(&p[..1205]).unwrap_err(),
            PacketError::WrongLength { got: 1205, expected: 1206 }
        );
        assert!(DataPacket::new_checked(&[]).is_err());
        let mut q = p.clone();
        q[300] = 0x12;
        assert_eq!(DataPacket::new_checked(&q).unwrap_err(), PacketError::BadBankId { block: 3, id: 0xEE12 });
        let mut r = p.clone();
        r[402..404].copy_from_slice(&36_000u16.to_le_bytes());
        assert_eq!(DataPacket::new_checked(&r).unwrap_err(), PacketError::BadAzimuth { block: 4, azimuth: 36_000 });
        assert!(DataPacket::new_checked(&[0xAA; DATA_PACKET_LEN]).is_err());
    }

    #[test]
    fn writer_lays_out_the_documented_offsets() {
        let want = packet(35_990, 20);
        let mut got = vec![0u8; DATA_PACKET_LEN];
        let mut w = DataPacketMut::new_checked(&mut got).unwrap();
        for b in 0..BLOCKS_PER_PACKET {
            w.set_bank_id(b, Bank::Upper.id());
            w.set_azimuth(b, (35_990 + 20 * b as u16) % AZIMUTH_UNITS);
            for c in 0..RETURNS_PER_BLOCK {
                w.set_return(b, c, RawReturn { distance: (1000 + c) as u16, intensity: c as u8 });
            }
        }
        w.set_timestamp_us(123_456);
        w.set_return_mode(ReturnMode::Dual);
        w.set_product_id(ProductId::Vlp32c);
        assert_eq!(got, want);
        assert_eq!(return_offset(3, 5), 300 + 4 + 15);
        assert_eq!(
            DataPacketMut::new_checked(&mut [0u8; 1205]).err(),
            Some(PacketError::WrongLength { got: 1205, expected: 1206 })
        );
    }

    #[test]
    fn factory_bytes() {
        assert_eq!(ReturnMode::from_byte(0x37), ReturnMode::Strongest);
        assert_eq!(ReturnMode::from_byte(0x38), ReturnMode::Last);
        assert_eq!(ReturnMode::from_byte(0x00), ReturnMode::Unknown(0));
        assert_eq!(ProductId::from_byte(0x21), ProductId::Hdl32e);
        assert_eq!(ProductId::from_byte(0x22), ProductId::Vlp16);
        assert_eq!(ProductId::from_byte(0x24), ProductId::PuckHiRes);
        assert_eq!(ProductId::from_byte(0x31), ProductId::Velarray);
        assert_eq!(ProductId::from_byte(0xA1), ProductId::Vls128);
        assert_eq!(ProductId::from_byte(0x99), ProductId::Unknown(0x99));
        for bank in [Bank::Upper, Bank::Lower, Bank::Third, Bank::Fourth] {
            assert_eq!(Bank::from_id(bank.id()), Some(bank));
        }
        for b in 0..=255u8 {
            assert_eq!(ReturnMode::from_byte(b).byte(), b);
            let product = ProductId::from_byte(b).byte();
            assert_eq!(product, if b == 0x63 { 0xA1 } else { b });
        }
    }

    #[test]
    fn position_packet() {
        let mut p = vec![0u8; POSITION_PACKET_LEN];
        p[198..202].copy_from_slice(&2_468_000_000u32.to_le_bytes());
        p[202] = 2;
        let s = b"$GPRMC,214106,A,3707.8178,N,12139.2690,W,010.3,188.2,230715,013.8,E,D*05\r\n";
        p[206..206 + s.len()].copy_from_slice(s);
        let pos = PositionPacket::new_checked(&p).unwrap();
        assert_eq!(pos.timestamp_us(), 2_468_000_000);
        assert_eq!(pos.pps_status(), PpsStatus::Locked);
        assert_eq!(pos.rmc().unwrap().minute, 41);

        let empty = [0u8; POSITION_PACKET_LEN];
        let pos = PositionPacket::new_checked(&empty).unwrap();
        assert_eq!(pos.rmc(), Err(NmeaError::Empty));
        assert_eq!(pos.pps_status(), PpsStatus::Absent);

        let mut junk = [0xFFu8; POSITION_PACKET_LEN];
        junk[400] = 0;
        let pos = PositionPacket::new_checked(&junk).unwrap();
        assert_eq!(pos.pps_status(), PpsStatus::Unknown(0xFF));
        assert_eq!(pos.rmc(), Err(NmeaError::NotAscii));
        assert!(PositionPacket::new_checked(&junk[..511]).is_err());
    }
}
