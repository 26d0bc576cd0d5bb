//! Data packets from returns: the inverse of [`crate::sensor::decode`].
//!
//! A [`PacketContent`] holds what a packet says (timestamp, block azimuths, raw returns in
//! block and channel order); [`encode_packet`] lays it out as the 1206-byte payload the
//! sensor sends (see [`crate::sensor::packet`] for the layout), with the bank ids of the
//! model's block sequence, return mode 0x37 (strongest) and the model's product id.

use crate::sensor::model::SensorModel;
use crate::sensor::packet::{
    Bank, RawReturn, AZIMUTH_UNITS, BLOCKS_PER_PACKET, BLOCK_LEN, DATA_PACKET_LEN, RETURNS_PER_BLOCK,
};

/// Return mode byte written: strongest return.
pub const RETURN_MODE_STRONGEST: u8 = 0x37;

/// The fields of one data packet before layout.
#[derive(Debug, Clone, PartialEq)]
pub struct PacketContent {
    /// Microseconds past the hour.
    pub timestamp_us: u32,
    /// Azimuth of each block's first firing, 0.01 degree, below 36000.
    pub azimuth_cdeg: [u16; BLOCKS_PER_PACKET],
    /// Returns by block and channel; distance 0 is "no return".
    pub returns: [[RawReturn; RETURNS_PER_BLOCK]; BLOCKS_PER_PACKET],
}

impl PacketContent {
    /// A packet with no returns.
    pub fn empty(timestamp_us: u32) -> PacketContent {
        let none = RawReturn { distance: 0, intensity: 0 };
        PacketContent {
            timestamp_us,
            azimuth_cdeg: [0; BLOCKS_PER_PACKET],
            returns: [[none; RETURNS_PER_BLOCK]; BLOCKS_PER_PACKET],
        }
    }
}

/// The bank (group of 32 lasers) block `block` of a single-return packet carries.
pub fn block_bank(model: SensorModel, block: usize) -> Bank {
    match model {
        SensorModel::Hdl64eS2 | SensorModel::Hdl64eS3 => {
            if block.is_multiple_of(2) {
                Bank::Upper
            } else {
                Bank::Lower
            }
        }
        SensorModel::Vls128 => [Bank::Upper, Bank::Lower, Bank::Third, Bank::Fourth][block % 4],
        _ => Bank::Upper,
    }
}

/// The product id byte the model sends (`None` for the HDL-64E, whose last bytes are status bytes).
pub fn product_byte(model: SensorModel) -> Option<u8> {
    match model {
        SensorModel::Vlp16 => Some(0x22),
        SensorModel::Vlp16HiRes => Some(0x24),
        SensorModel::Vlp32c => Some(0x28),
        SensorModel::Hdl32e => Some(0x21),
        SensorModel::Vls128 => Some(0xA1),
        SensorModel::Hdl64eS2 | SensorModel::Hdl64eS3 => None,
    }
}

/// Raw distance units for a measured distance (`resolution_m` per unit), rounded; 0 (no return)
/// for distances that round to 0 or do not fit in 16 bits.
pub fn quantize_distance(distance_m: f64, resolution_m: f64) -> u16 {
    let units = (distance_m / resolution_m).round();
    if units >= 1.0 && units <= u16::MAX as f64 {
        units as u16
    } else {
        0
    }
}

/// An azimuth in degrees (any value) as 0.01 degree units in `0..36000`, rounded.
pub fn quantize_azimuth(azimuth_deg: f64) -> u16 {
    let units = (azimuth_deg * 100.0).round().rem_euclid(AZIMUTH_UNITS as f64);
    (units as u16) % AZIMUTH_UNITS
}

/// Lays out the payload of `content` for `model` (single return, strongest).
pub fn encode_packet(model: SensorModel, content: &PacketContent) -> [u8; DATA_PACKET_LEN] {
    let mut p = [0u8; DATA_PACKET_LEN];
    for b in 0..BLOCKS_PER_PACKET {
        let o = b * BLOCK_LEN;
        p[o..o + 2].copy_from_slice(&block_bank(model, b).id().to_le_bytes());
        p[o + 2..o + 4].copy_from_slice(&(content.azimuth_cdeg[b] % AZIMUTH_UNITS).to_le_bytes());
        for (c, r) in content.returns[b].iter().enumerate() {
            let q = o + 4 + 3 * c;
            p[q..q + 2].copy_from_slice(&r.distance.to_le_bytes());
            p[q + 2] = r.intensity;
        }
    }
    p[1200..1204].copy_from_slice(&content.timestamp_us.to_le_bytes());
    if let Some(id) = product_byte(model) {
        p[1204] = RETURN_MODE_STRONGEST;
        p[1205] = id;
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::packet::{DataPacket, ProductId, ReturnMode};

    #[test]
    fn layout_reads_back() {
        let mut c = PacketContent::empty(3_599_999_999);
        for b in 0..BLOCKS_PER_PACKET {
            c.azimuth_cdeg[b] = (35_990 + 40 * b as u16) % 36_000;
            for ch in 0..RETURNS_PER_BLOCK {
                c.returns[b][ch] = RawReturn { distance: (1000 * b + ch) as u16, intensity: (b + ch) as u8 };
            }
        }
        for model in SensorModel::ALL {
            let bytes = encode_packet(model, &c);
            let p = DataPacket::new_checked(&bytes).unwrap();
            assert_eq!(p.timestamp_us(), 3_599_999_999);
            for (b, block) in p.blocks().enumerate() {
                assert_eq!(block.bank(), block_bank(model, b));
                assert_eq!(block.azimuth(), c.azimuth_cdeg[b]);
                assert_eq!(block.channel(7), Some(c.returns[b][7]));
            }
            if model.has_factory_bytes() {
                assert_eq!(p.return_mode(), ReturnMode::Strongest);
                assert_eq!(SensorModel::from_product_id(p.product_id()), Some(model));
            }
        }
        let vlp16 = encode_packet(SensorModel::Vlp16, &c);
        assert_eq!(DataPacket::new_checked(&vlp16).unwrap().product_id(), ProductId::Vlp16);
    }

    #[test]
    fn quantisation() {
        assert_eq!(quantize_distance(10.0, 0.002), 5000);
        assert_eq!(quantize_distance(10.003, 0.004), 2501);
        assert_eq!(quantize_distance(0.0005, 0.002), 0);
        assert_eq!(quantize_distance(300.0, 0.002), 0);
        assert_eq!(quantize_azimuth(359.996), 0);
        assert_eq!(quantize_azimuth(-0.01), 35_999);
        assert_eq!(quantize_azimuth(12.344), 1234);
        assert_eq!(quantize_azimuth(372.5), 1250);
    }
}
