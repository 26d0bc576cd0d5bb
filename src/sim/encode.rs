//! Data packets from returns: the inverse of [`crate::sensor::decode`].
//!
//! A [`PacketContent`] holds what a packet says (timestamp, block azimuths, raw returns in
//! block and channel order); [`encode_packet`] lays it out as the 1206-byte payload the
//! sensor sends, through the packet module's writer ([`DataPacketMut`], which owns the
//! layout), with the bank ids of the model's block sequence, return mode strongest and the
//! model's product id.

use crate::sensor::model::SensorModel;
use crate::sensor::packet::{
    Bank, DataPacketMut, ProductId, RawReturn, ReturnMode, AZIMUTH_UNITS, BLOCKS_PER_PACKET, DATA_PACKET_LEN,
    RETURNS_PER_BLOCK,
};

/// The fields of one data packet before layout.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PacketContent {
    /// Microseconds past the hour.
    pub(crate) timestamp_us: u32,
    /// Azimuth of each block's first firing, 0.01 degree, below 36000.
    pub(crate) azimuth_cdeg: [u16; BLOCKS_PER_PACKET],
    /// Returns by block and channel; distance 0 is "no return".
    pub(crate) returns: [[RawReturn; RETURNS_PER_BLOCK]; BLOCKS_PER_PACKET],
}

impl PacketContent {
    /// A packet with no returns.
    pub(crate) fn empty(timestamp_us: u32) -> PacketContent {
        let none = RawReturn { distance: 0, intensity: 0 };
        PacketContent {
            timestamp_us,
            azimuth_cdeg: [0; BLOCKS_PER_PACKET],
            returns: [[none; RETURNS_PER_BLOCK]; BLOCKS_PER_PACKET],
        }
    }
}

/// The bank (group of 32 lasers) block `block` of a single-return packet carries.
pub(crate) fn block_bank(model: SensorModel, block: usize) -> Bank {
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

/// The product id the model sends (`None` for the HDL-64E, whose last bytes are status bytes).
pub(crate) fn product_id(model: SensorModel) -> Option<ProductId> {
    match model {
        SensorModel::Vlp16 => Some(ProductId::Vlp16),
        SensorModel::Vlp16HiRes => Some(ProductId::PuckHiRes),
        SensorModel::Vlp32c => Some(ProductId::Vlp32c),
        SensorModel::Hdl32e => Some(ProductId::Hdl32e),
        SensorModel::Vls128 => Some(ProductId::Vls128),
        SensorModel::Hdl64eS2 | SensorModel::Hdl64eS3 => None,
    }
}

/// Raw distance units for a measured distance (`resolution_m` per unit), rounded; 0 (no return)
/// for distances that round to 0 or do not fit in 16 bits.
pub(crate) fn quantize_distance(distance_m: f64, resolution_m: f64) -> u16 {
    let units = (distance_m / resolution_m).round();
    if units >= 1.0 && units <= u16::MAX as f64 {
        units as u16
    } else {
        0
    }
}

/// An azimuth in degrees (any value) as 0.01 degree units in `0..36000`, rounded.
pub(crate) fn quantize_azimuth(azimuth_deg: f64) -> u16 {
    let units = (azimuth_deg * 100.0).round().rem_euclid(AZIMUTH_UNITS as f64);
    (units as u16) % AZIMUTH_UNITS
}

/// Lays out the payload of `content` for `model` (single return, strongest).
pub(crate) fn encode_packet(model: SensorModel, content: &PacketContent) -> [u8; DATA_PACKET_LEN] {
    let mut p = [0u8; DATA_PACKET_LEN];
    let mut w = DataPacketMut::from_array(&mut p);
    for b in 0..BLOCKS_PER_PACKET {
        w.set_bank_id(b, block_bank(model, b).id());
        w.set_azimuth(b, content.azimuth_cdeg[b] % AZIMUTH_UNITS);
        for (c, r) in content.returns[b].iter().enumerate() {
            w.set_return(b, c, *r);
        }
    }
    w.set_timestamp_us(content.timestamp_us);
    if let Some(id) = product_id(model) {
        w.set_return_mode(ReturnMode::Strongest);
        w.set_product_id(id);
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::packet::{DataPacket, RETURN_MODE_OFFSET};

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
            } else {
                assert_eq!(bytes[RETURN_MODE_OFFSET..], [0, 0], "{}: status bytes left zero", model.name());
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
