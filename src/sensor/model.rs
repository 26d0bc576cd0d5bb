//! Sensor models: laser count, distance unit, built-in angles and firing timing.
//!
//! Facts from the Velodyne user manuals (VLP-16 rev D, VLP-32C rev C, VLS-128, HDL-32E,
//! HDL-64E S3 rev K) and the factory calibration files in `calib/`:
//!
//! - distance unit: 2 mm (VLP-16, Puck Hi-Res, HDL-32E, HDL-64E), 4 mm (VLP-32C, VLS-128);
//! - VLP-16 / Hi-Res: 16 lasers fire one after another every 2.304 us, then recharge;
//!   a firing sequence takes 55.296 us; each block holds two sequences (channels 0..16, 16..32);
//! - VLP-32C: 32 lasers fire in pairs (0 and 1, then 2 and 3, ...) every 2.304 us; a sequence
//!   (one block) takes 55.296 us;
//! - HDL-32E: 32 lasers fire one after another every 1.152 us; a sequence (one block) takes
//!   46.08 us (12 blocks: 552.96 us, the packet spacing seen in captures);
//! - VLS-128: groups of 8 lasers every 2.665 us with two maintenance slots; a sequence (four
//!   blocks, banks 0xEEFF..0xBBFF, one azimuth) takes 53.3 us; group = laser / 8 + laser / 64;
//!   the timestamp marks the fourth firing group, so point time = timestamp + offset - 8.7 us;
//!   distances are in 4 mm units whatever a calibration file says (the ROS and nebula
//!   `VLS128.yaml` say 0.007, which both peer decoders ignore); single return: three sequences
//!   per packet; dual return: one sequence in blocks 0..8 (pairs of blocks per bank, as on the
//!   other models), blocks 8..12 padding. Checked against ros-drivers/velodyne
//!   `velodyne_pointcloud/src/lib/rawdata.cc` (`unpack_vls128`) and tier4/nebula
//!   `nebula_decoders/src/nebula_decoders_velodyne/decoders/vls128_decoder.cpp`;
//! - HDL-64E S2/S3: upper and lower blocks alternate; no per-laser timing is modelled (the
//!   manuals give none in a usable form), so points take their block's azimuth and time 0.
//!
//! In dual return mode blocks come in pairs sharing one firing, so the block index is halved.

use super::packet::{ProductId, BLOCKS_PER_PACKET, RETURNS_PER_BLOCK};

/// A supported Velodyne sensor model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SensorModel {
    /// VLP-16 (Puck) and Puck LITE.
    Vlp16,
    /// Puck Hi-Res (VLP-16 with a 20 degree field of view).
    Vlp16HiRes,
    /// VLP-32C (Ultra Puck).
    Vlp32c,
    /// HDL-32E.
    Hdl32e,
    /// HDL-64E S2 / S2.1.
    Hdl64eS2,
    /// HDL-64E S3.
    Hdl64eS3,
    /// VLS-128 (Alpha Prime).
    Vls128,
}

/// VLP-16 and Puck LITE elevation angles in degrees, by laser id (firing order).
pub(crate) const VLP16_VERTICAL_DEG: [f32; 16] =
    [-15.0, 1.0, -13.0, 3.0, -11.0, 5.0, -9.0, 7.0, -7.0, 9.0, -5.0, 11.0, -3.0, 13.0, -1.0, 15.0];

/// Puck Hi-Res elevation angles in degrees, by laser id.
pub(crate) const VLP16_HIRES_VERTICAL_DEG: [f32; 16] =
    [-10.0, 0.667, -8.667, 2.0, -7.333, 3.333, -6.0, 4.667, -4.667, 6.0, -3.333, 7.333, -2.0, 8.667, -0.667, 10.0];

/// VLP-32C elevation angles in degrees, by laser id.
pub(crate) const VLP32C_VERTICAL_DEG: [f32; 32] = [
    -25.0, -1.0, -1.667, -15.639, -11.31, 0.0, -0.667, -8.843, -7.254, 0.333, -0.333, -6.148, -5.333, 1.333, 0.667,
    -4.0, -4.667, 1.667, 1.0, -3.667, -3.333, 3.333, 2.333, -2.667, -3.0, 7.0, 4.667, -2.333, -2.0, 15.0, 10.333,
    -1.333,
];

/// VLP-32C azimuth offsets in degrees, by laser id, in the calibration-file sign convention
/// (`rot_correction`: the laser's azimuth is the encoder azimuth minus this).
pub(crate) const VLP32C_AZIMUTH_OFFSET_DEG: [f32; 32] = [
    -1.4, 4.2, -1.4, 1.4, -1.4, 1.4, -4.2, 1.4, -1.4, 4.2, -1.4, 1.4, -4.2, 1.4, -4.2, 1.4, -1.4, 4.2, -1.4, 4.2, -4.2,
    1.4, -1.4, 1.4, -1.4, 1.4, -1.4, 4.2, -4.2, 1.4, -1.4, 1.4,
];

/// HDL-32E elevation angles in degrees, by laser id.
pub(crate) const HDL32E_VERTICAL_DEG: [f32; 32] = [
    -30.67, -9.33, -29.33, -8.0, -28.0, -6.67, -26.67, -5.33, -25.33, -4.0, -24.0, -2.67, -22.67, -1.33, -21.33, 0.0,
    -20.0, 1.33, -18.67, 2.67, -17.33, 4.0, -16.0, 5.33, -14.67, 6.67, -13.33, 8.0, -12.0, 9.33, -10.67, 10.67,
];

/// Which bank ids a model's packets carry, block by block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BankLayout {
    /// Every block 0xEEFF (16- and 32-laser models).
    Upper,
    /// 0xEEFF and 0xDDFF alternating (HDL-64E).
    UpperLower,
    /// 0xEEFF, 0xDDFF, 0xCCFF, 0xBBFF in turn (VLS-128).
    FourBanks,
}

impl BankLayout {
    /// Name for messages.
    pub(crate) fn describe(self) -> &'static str {
        match self {
            BankLayout::Upper => "upper bank only (16/32 lasers)",
            BankLayout::UpperLower => "upper/lower banks (64 lasers)",
            BankLayout::FourBanks => "four banks (128 lasers)",
        }
    }
}

/// Where one return of a packet sits in the sensor's firing schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Firing {
    /// Laser id (index into the calibration).
    pub(crate) laser: usize,
    /// Firing sequence index within the packet (the unit the block azimuth belongs to).
    pub(crate) sequence: usize,
    /// Time of this return after the packet timestamp, microseconds.
    pub(crate) offset_us: f32,
    /// Time of the firing sequence's start after the packet timestamp, microseconds.
    pub(crate) sequence_start_us: f32,
}

impl SensorModel {
    /// Every model, for iteration in tests and configuration parsing.
    pub(crate) const ALL: [SensorModel; 7] = [
        SensorModel::Vlp16,
        SensorModel::Vlp16HiRes,
        SensorModel::Vlp32c,
        SensorModel::Hdl32e,
        SensorModel::Hdl64eS2,
        SensorModel::Hdl64eS3,
        SensorModel::Vls128,
    ];

    /// Short name, as used in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            SensorModel::Vlp16 => "VLP-16",
            SensorModel::Vlp16HiRes => "VLP-16-HiRes",
            SensorModel::Vlp32c => "VLP-32C",
            SensorModel::Hdl32e => "HDL-32E",
            SensorModel::Hdl64eS2 => "HDL-64E-S2",
            SensorModel::Hdl64eS3 => "HDL-64E-S3",
            SensorModel::Vls128 => "VLS-128",
        }
    }

    /// Parses [`SensorModel::name`] (case-insensitive, `-` and `_` ignored).
    pub(crate) fn from_name(name: &str) -> Option<SensorModel> {
        let norm =
            |s: &str| -> String { s.chars().filter(|c| *c != '-' && *c != '_').flat_map(char::to_lowercase).collect() };
        let want = norm(name);
        SensorModel::ALL.into_iter().find(|m| norm(m.name()) == want)
    }

    /// Number of lasers.
    pub(crate) fn lasers(self) -> usize {
        match self {
            SensorModel::Vlp16 | SensorModel::Vlp16HiRes => 16,
            SensorModel::Vlp32c | SensorModel::Hdl32e => 32,
            SensorModel::Hdl64eS2 | SensorModel::Hdl64eS3 => 64,
            SensorModel::Vls128 => 128,
        }
    }

    /// Size of one distance unit in metres.
    pub fn distance_resolution_m(self) -> f32 {
        match self {
            SensorModel::Vlp32c | SensorModel::Vls128 => 0.004,
            _ => 0.002,
        }
    }

    /// The bank ids its packets carry.
    pub(crate) fn bank_layout(self) -> BankLayout {
        match self {
            SensorModel::Hdl64eS2 | SensorModel::Hdl64eS3 => BankLayout::UpperLower,
            SensorModel::Vls128 => BankLayout::FourBanks,
            _ => BankLayout::Upper,
        }
    }

    /// Blocks of a packet that carry returns (a VLS-128 dual-return packet pads the last four).
    pub(crate) fn blocks_in_use(self, dual: bool) -> usize {
        if self == SensorModel::Vls128 && dual {
            8
        } else {
            BLOCKS_PER_PACKET
        }
    }

    /// Whether bytes 1204..1206 are the return mode and product id (not on the HDL-64E).
    pub(crate) fn has_factory_bytes(self) -> bool {
        !matches!(self, SensorModel::Hdl64eS2 | SensorModel::Hdl64eS3)
    }

    /// The model a product id byte names, if it names one.
    /// Product ids are not unique (some VLP-16 firmware sends 0x21): prefer configuration.
    pub fn from_product_id(id: ProductId) -> Option<SensorModel> {
        match id {
            ProductId::Hdl32e => Some(SensorModel::Hdl32e),
            ProductId::Vlp16 => Some(SensorModel::Vlp16),
            ProductId::PuckHiRes => Some(SensorModel::Vlp16HiRes),
            ProductId::Vlp32c => Some(SensorModel::Vlp32c),
            ProductId::Vls128 => Some(SensorModel::Vls128),
            ProductId::Velarray | ProductId::Unknown(_) => None,
        }
    }

    /// Built-in elevation angles (degrees, by laser id) where the model's are fixed.
    /// `None` for HDL-64E and VLS-128: use the unit's calibration file.
    pub(crate) fn default_vertical_deg(self) -> Option<&'static [f32]> {
        match self {
            SensorModel::Vlp16 => Some(&VLP16_VERTICAL_DEG),
            SensorModel::Vlp16HiRes => Some(&VLP16_HIRES_VERTICAL_DEG),
            SensorModel::Vlp32c => Some(&VLP32C_VERTICAL_DEG),
            SensorModel::Hdl32e => Some(&HDL32E_VERTICAL_DEG),
            _ => None,
        }
    }

    /// Built-in azimuth offsets (degrees, `rot_correction` convention); `None` where all zero.
    pub(crate) fn default_azimuth_offset_deg(self) -> Option<&'static [f32]> {
        match self {
            SensorModel::Vlp32c => Some(&VLP32C_AZIMUTH_OFFSET_DEG),
            _ => None,
        }
    }

    /// Whether the model's per-laser firing times are modelled (all but the HDL-64E).
    pub(crate) fn has_firing_timing(self) -> bool {
        self.has_factory_bytes()
    }

    /// Nominal time between data packets in microseconds (single return mode).
    pub(crate) fn packet_period_us(self, dual: bool) -> f32 {
        let single = match self {
            SensorModel::Vlp16 | SensorModel::Vlp16HiRes => 24.0 * 55.296,
            SensorModel::Vlp32c => 12.0 * 55.296,
            SensorModel::Hdl32e => 12.0 * 46.08,
            // 6 upper/lower firings of about 48 us (1.33 M points/s, 384 per packet).
            SensorModel::Hdl64eS2 | SensorModel::Hdl64eS3 => 288.0,
            SensorModel::Vls128 => 3.0 * 53.3,
        };
        if dual && self == SensorModel::Vls128 {
            53.3
        } else if dual {
            single / 2.0
        } else {
            single
        }
    }

    /// Maps block `block` (0..12) of bank base `bank_base` and channel `channel` (0..32)
    /// to its laser, firing sequence and time offset. `dual`: dual return packet layout.
    /// Returns `None` for a channel that carries no laser in this model (e.g. a lower-bank
    /// block on a 32-laser sensor).
    pub(crate) fn firing(self, block: usize, bank_base: usize, channel: usize, dual: bool) -> Option<Firing> {
        if block >= self.blocks_in_use(dual) || channel >= RETURNS_PER_BLOCK {
            return None;
        }
        // Index of the firing (block position) once dual-return pairs are merged.
        let b = if dual { block / 2 } else { block };
        match self {
            SensorModel::Vlp16 | SensorModel::Vlp16HiRes => {
                if bank_base != 0 {
                    return None;
                }
                let sequence = 2 * b + channel / 16;
                let start = 55.296 * sequence as f32;
                Some(Firing {
                    laser: channel % 16,
                    sequence,
                    offset_us: start + 2.304 * (channel % 16) as f32,
                    sequence_start_us: start,
                })
            }
            SensorModel::Vlp32c => {
                if bank_base != 0 {
                    return None;
                }
                let start = 55.296 * b as f32;
                Some(Firing {
                    laser: channel,
                    sequence: b,
                    offset_us: start + 2.304 * (channel / 2) as f32,
                    sequence_start_us: start,
                })
            }
            SensorModel::Hdl32e => {
                if bank_base != 0 {
                    return None;
                }
                let start = 46.08 * b as f32;
                Some(Firing {
                    laser: channel,
                    sequence: b,
                    offset_us: start + 1.152 * channel as f32,
                    sequence_start_us: start,
                })
            }
            SensorModel::Hdl64eS2 | SensorModel::Hdl64eS3 => {
                if bank_base > 32 {
                    return None;
                }
                Some(Firing { laser: bank_base + channel, sequence: b, offset_us: 0.0, sequence_start_us: 0.0 })
            }
            SensorModel::Vls128 => {
                let laser = bank_base + channel;
                // Four blocks (one per bank) make one firing sequence.
                let sequence = b / 4;
                let group = laser / 8 + laser / 64;
                let start = 53.3 * sequence as f32 - 8.7;
                Some(Firing { laser, sequence, offset_us: start + 2.665 * group as f32, sequence_start_us: start })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for m in SensorModel::ALL {
            assert_eq!(SensorModel::from_name(m.name()), Some(m));
        }
        assert_eq!(SensorModel::from_name("vlp32c"), Some(SensorModel::Vlp32c));
        assert_eq!(SensorModel::from_name("hdl_32e"), Some(SensorModel::Hdl32e));
        assert_eq!(SensorModel::from_name("foo"), None);
    }

    #[test]
    fn built_in_tables_match_laser_counts() {
        for m in SensorModel::ALL {
            if let Some(v) = m.default_vertical_deg() {
                assert_eq!(v.len(), m.lasers(), "{}", m.name());
            }
            if let Some(r) = m.default_azimuth_offset_deg() {
                assert_eq!(r.len(), m.lasers(), "{}", m.name());
            }
        }
    }

    #[test]
    fn vlp16_timing_matches_manual() {
        let m = SensorModel::Vlp16;
        // Block 0, channel 0: the packet's first firing.
        let f = m.firing(0, 0, 0, false).unwrap();
        assert_eq!((f.laser, f.sequence), (0, 0));
        assert_eq!(f.offset_us, 0.0);
        // Block 0, channel 17: second sequence, laser 1.
        let f = m.firing(0, 0, 17, false).unwrap();
        assert_eq!((f.laser, f.sequence), (1, 1));
        assert!((f.offset_us - (55.296 + 2.304)).abs() < 1e-4);
        // Last point of the packet: sequence 23, laser 15.
        let f = m.firing(11, 0, 31, false).unwrap();
        assert!((f.offset_us - 1306.368).abs() < 1e-3, "{}", f.offset_us);
        // Dual mode: blocks 10 and 11 share the firing of block 5.
        let a = m.firing(10, 0, 5, true).unwrap();
        let b = m.firing(11, 0, 5, true).unwrap();
        assert_eq!(a, b);
        assert!(m.firing(0, 32, 0, false).is_none());
    }

    #[test]
    fn vlp32c_fires_in_pairs() {
        let m = SensorModel::Vlp32c;
        let a = m.firing(3, 0, 6, false).unwrap();
        let b = m.firing(3, 0, 7, false).unwrap();
        assert_eq!(a.offset_us, b.offset_us);
        assert!((a.offset_us - (3.0 * 55.296 + 3.0 * 2.304)).abs() < 1e-3);
        // Manual: last firing pair (lasers 30, 31) of the packet at 642.816 us.
        let f = m.firing(11, 0, 31, false).unwrap();
        assert!((f.offset_us - 642.816).abs() < 1e-3, "{}", f.offset_us);
    }

    #[test]
    fn vls128_groups() {
        let m = SensorModel::Vls128;
        let f = m.firing(0, 0, 0, false).unwrap();
        assert!((f.offset_us + 8.7).abs() < 1e-4);
        // Laser 64 (bank 3, channel 0) is in group 9 (after the first maintenance slot).
        let f = m.firing(2, 64, 0, false).unwrap();
        assert_eq!(f.laser, 64);
        assert!((f.offset_us - (9.0 * 2.665 - 8.7)).abs() < 1e-3);
        let f = m.firing(5, 32, 0, false).unwrap();
        assert_eq!(f.sequence, 1);
    }

    #[test]
    fn product_ids() {
        assert_eq!(SensorModel::from_product_id(ProductId::Vlp32c), Some(SensorModel::Vlp32c));
        assert_eq!(SensorModel::from_product_id(ProductId::Unknown(7)), None);
        assert!(!SensorModel::Hdl64eS3.has_factory_bytes());
        assert!((SensorModel::Hdl32e.packet_period_us(false) - 552.96).abs() < 1e-3);
    }
}
