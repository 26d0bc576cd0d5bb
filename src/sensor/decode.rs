//! Points from one data packet with a calibration, into a caller-provided buffer.
//!
//! Frame: the ROS `velodyne_pointcloud` convention, x forward (azimuth 0), y left, z up,
//! metres. Velodyne azimuths grow clockwise seen from above, so azimuth 90 degrees is -y.
//!
//! Per return: distance = raw * the model's distance unit ([`SensorModel::distance_resolution_m`];
//! a calibration file's `distance_resolution` is checked against it, not used) + `dist_correction` (zero raw distance: no return,
//! dropped); kept when `min_range < distance < max_range`; the firing azimuth is the block
//! azimuth advanced by the measured rotation rate times the laser's firing delay (see
//! [`SensorModel::firing`]); the laser's azimuth is that minus `rot_correction`; then the
//! manual's equations with vertical/horizontal offsets and the two-point distance correction.

use heapless::Vec as FixedVec;

use super::calibration::Calibration;
use super::model::SensorModel;
use super::packet::{
    DataPacket, PacketError, ReturnMode, AZIMUTH_UNITS, BLOCKS_PER_PACKET, RETURNS_PER_BLOCK, RETURNS_PER_PACKET,
};

/// Fastest plausible rotation, 0.01 degree per microsecond (1 cdeg/us is about 1667 rpm).
const MAX_RATE_CDEG_PER_US: f32 = 1.0;

/// The fixed-capacity buffer one packet decodes into (384 points, no allocation).
pub type PacketPoints = FixedVec<Point, RETURNS_PER_PACKET>;

/// Which echo a point is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReturnKind {
    /// Strongest return (or second strongest, in dual mode, when the strongest is the last).
    Strongest,
    /// Last return.
    Last,
}

/// One decoded point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Forward, metres.
    pub x: f32,
    /// Left, metres.
    pub y: f32,
    /// Up, metres.
    pub z: f32,
    /// Corrected intensity (calibrated reflectivity).
    pub intensity: u8,
    /// Rank of the laser by elevation, 0 = lowest.
    pub ring: u16,
    /// Laser id.
    pub laser: u16,
    /// Corrected distance, metres.
    pub distance: f32,
    /// Encoder azimuth at the firing, degrees in [0, 360) (before the laser's own offset).
    pub azimuth_deg: f32,
    /// Firing time after the packet timestamp, microseconds (may be slightly negative).
    pub time_offset_us: f32,
    /// Echo kind.
    pub return_kind: ReturnKind,
}

/// Which echoes to keep from dual-return packets (single-return packets keep theirs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum DualSelection {
    /// Odd blocks: the strongest (or second strongest) return.
    #[default]
    Strongest,
    /// Even blocks: the last return.
    Last,
    /// Both, dropping a strongest return identical to the last one.
    Both,
}

/// Azimuth sector to keep, 0.01 degree, inclusive; wraps through 0 when `start > end`.
/// Applied to each block's reported azimuth, so a firing is kept or dropped as a whole.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AzimuthWindow {
    /// First azimuth kept.
    pub start_cdeg: u16,
    /// Last azimuth kept.
    pub end_cdeg: u16,
}

impl AzimuthWindow {
    /// Whether `azimuth` (0.01 degree) is inside.
    pub(crate) fn contains(&self, azimuth: u16) -> bool {
        if self.start_cdeg <= self.end_cdeg {
            (self.start_cdeg..=self.end_cdeg).contains(&azimuth)
        } else {
            azimuth >= self.start_cdeg || azimuth <= self.end_cdeg
        }
    }
}

/// Decoder settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecoderConfig {
    /// Returns at or below this distance are dropped (m).
    pub min_range_m: f32,
    /// Returns at or beyond this distance are dropped (m).
    pub max_range_m: f32,
    /// Echo selection for dual-return packets.
    pub dual_selection: DualSelection,
    /// Optional azimuth sector.
    pub azimuth_window: Option<AzimuthWindow>,
    /// Interpolate each firing's azimuth from its delay (true) or use the block azimuth.
    pub interpolate_azimuth: bool,
}

impl Default for DecoderConfig {
    fn default() -> Self {
        DecoderConfig {
            min_range_m: 0.4,
            max_range_m: 200.0,
            dual_selection: DualSelection::Strongest,
            azimuth_window: None,
            interpolate_azimuth: true,
        }
    }
}

/// Why a packet (or a decoder) was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The payload is not a valid data packet.
    #[error(transparent)]
    Packet(#[from] PacketError),
    /// The return mode byte is not 0x37, 0x38 or 0x39.
    #[error("unknown return mode byte {0:#04x}")]
    UnknownReturnMode(u8),
    /// The calibration's laser count does not fit the model.
    #[error("calibration has {calibration} lasers, {model} has {expected}")]
    LaserCount {
        /// Model name.
        model: &'static str,
        /// Lasers of the model.
        expected: usize,
        /// Lasers in the calibration.
        calibration: usize,
    },
    /// A configuration value is unusable.
    #[error("invalid decoder configuration: {0}")]
    Config(&'static str),
}

/// What happened to the returns of one packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecodeSummary {
    /// Points written.
    pub points: usize,
    /// Returns with zero distance (no echo).
    pub zero_distance: usize,
    /// Returns outside the range limits.
    pub out_of_range: usize,
    /// Returns in blocks outside the azimuth window.
    pub outside_window: usize,
    /// Dual-mode strongest returns identical to the last return.
    pub duplicate_echo: usize,
    /// Returns not used by the selection (other echo of dual packets, unmapped channels).
    pub skipped: usize,
}

/// Decodes data packets of one sensor. Holds only configuration.
#[derive(Debug, Clone)]
pub struct Decoder {
    model: SensorModel,
    calibration: Calibration,
    config: DecoderConfig,
}

impl Decoder {
    /// Checks that the calibration fits the model and that the configuration is usable.
    pub fn new(model: SensorModel, calibration: Calibration, config: DecoderConfig) -> Result<Decoder, DecodeError> {
        if calibration.num_lasers() != model.lasers() {
            return Err(DecodeError::LaserCount {
                model: model.name(),
                expected: model.lasers(),
                calibration: calibration.num_lasers(),
            });
        }
        if !(config.min_range_m.is_finite() && config.max_range_m.is_finite())
            || config.min_range_m < 0.0
            || config.min_range_m >= config.max_range_m
        {
            return Err(DecodeError::Config("need 0 <= min_range < max_range"));
        }
        if let Some(w) = config.azimuth_window {
            if w.start_cdeg >= AZIMUTH_UNITS || w.end_cdeg >= AZIMUTH_UNITS {
                return Err(DecodeError::Config("azimuth window beyond 35999"));
            }
        }
        let (unit, file_unit) = (model.distance_resolution_m(), calibration.distance_resolution_m());
        if (unit - file_unit).abs() > 1e-6 {
            log::warn!(
                "calibration says distance_resolution {file_unit} m; {} sends {unit} m units: using {unit} m",
                model.name()
            );
        }
        Ok(Decoder { model, calibration, config })
    }

    /// The sensor model.
    pub fn model(&self) -> SensorModel {
        self.model
    }

    /// The calibration.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// The configuration.
    pub fn config(&self) -> &DecoderConfig {
        &self.config
    }

    /// Validates `payload` and decodes it into `out` (cleared first).
    pub fn decode_payload(&self, payload: &[u8], out: &mut PacketPoints) -> Result<DecodeSummary, DecodeError> {
        out.clear();
        let packet = DataPacket::new_checked(payload)?;
        self.decode(&packet, out)
    }

    /// Decodes `packet` into `out` (cleared first). Never allocates.
    pub fn decode(&self, packet: &DataPacket<'_>, out: &mut PacketPoints) -> Result<DecodeSummary, DecodeError> {
        self.decode_at_rate(packet, out, 0.0)
    }

    /// [`Decoder::decode`], with `prior_rate` (0.01 degree per microsecond, measured across packets)
    /// for the firings whose rotation rate the packet itself cannot give (a VLS-128 dual-return
    /// packet holds one firing sequence).
    pub fn decode_at_rate(
        &self,
        packet: &DataPacket<'_>,
        out: &mut PacketPoints,
        prior_rate: f32,
    ) -> Result<DecodeSummary, DecodeError> {
        out.clear();
        let mode = if self.model.has_factory_bytes() {
            match packet.return_mode() {
                ReturnMode::Unknown(b) => return Err(DecodeError::UnknownReturnMode(b)),
                m => m,
            }
        } else {
            ReturnMode::Strongest
        };
        let dual = mode == ReturnMode::Dual;
        let in_use = packet.blocks_in_use().min(self.model.blocks_in_use(dual));

        let mut azimuth = [0u16; BLOCKS_PER_PACKET];
        let mut base = [0usize; BLOCKS_PER_PACKET];
        let mut start_us = [0f32; BLOCKS_PER_PACKET];
        for (i, block) in packet.blocks().enumerate().take(in_use) {
            azimuth[i] = block.azimuth();
            base[i] = block.bank().laser_base();
            start_us[i] = self.model.firing(i, base[i], 0, dual).map_or(0.0, |f| f.sequence_start_us);
        }
        let rate = if self.config.interpolate_azimuth && self.model.has_firing_timing() {
            let prior = if (0.0..=MAX_RATE_CDEG_PER_US).contains(&prior_rate) { prior_rate } else { 0.0 };
            rotation_rates(&azimuth[..in_use], &start_us[..in_use], prior)
        } else {
            [0.0; BLOCKS_PER_PACKET]
        };

        let cal = &self.calibration;
        let res = self.model.distance_resolution_m();
        let mut summary =
            DecodeSummary { skipped: RETURNS_PER_BLOCK * (BLOCKS_PER_PACKET - in_use), ..Default::default() };
        for (i, block) in packet.blocks().enumerate().take(in_use) {
            let kind = match mode {
                ReturnMode::Last => ReturnKind::Last,
                ReturnMode::Dual if i % 2 == 0 => ReturnKind::Last,
                _ => ReturnKind::Strongest,
            };
            if dual {
                let keep = match self.config.dual_selection {
                    DualSelection::Strongest => kind == ReturnKind::Strongest,
                    DualSelection::Last => kind == ReturnKind::Last,
                    DualSelection::Both => true,
                };
                if !keep {
                    summary.skipped += RETURNS_PER_BLOCK;
                    continue;
                }
            }
            if let Some(w) = self.config.azimuth_window {
                if !w.contains(azimuth[i]) {
                    summary.outside_window += RETURNS_PER_BLOCK;
                    continue;
                }
            }
            // The last-return block this strongest block pairs with (dual, both echoes).
            let partner = if dual && self.config.dual_selection == DualSelection::Both && i % 2 == 1 {
                packet.block(i - 1)
            } else {
                None
            };
            for (c, ret) in block.returns().enumerate() {
                let Some(firing) = self.model.firing(i, base[i], c, dual) else {
                    summary.skipped += 1;
                    continue;
                };
                let (Some(laser), Some(trig)) = (cal.laser(firing.laser), cal.trig(firing.laser)) else {
                    summary.skipped += 1;
                    continue;
                };
                if ret.distance == 0 {
                    summary.zero_distance += 1;
                    continue;
                }
                if let Some(other) = partner.and_then(|p| p.channel(c)) {
                    if other.distance == ret.distance {
                        summary.duplicate_echo += 1;
                        continue;
                    }
                }
                let distance = ret.distance as f32 * res + laser.dist_correction;
                if !(distance > self.config.min_range_m && distance < self.config.max_range_m) {
                    summary.out_of_range += 1;
                    continue;
                }
                let delay = firing.offset_us - start_us[i];
                let mut az_cdeg = azimuth[i] as f32 + rate[i] * delay;
                if az_cdeg >= AZIMUTH_UNITS as f32 {
                    az_cdeg -= AZIMUTH_UNITS as f32;
                }
                let azimuth_deg = az_cdeg * 0.01;
                let (sin_a, cos_a) = (azimuth_deg.to_radians() - laser.rot_correction).sin_cos();
                let (sin_v, cos_v) = (trig.sin_vert, trig.cos_vert);
                let h = laser.horiz_offset_correction;
                let vo = laser.vert_offset_correction;

                let (mut corr_x, mut corr_y) = (0.0, 0.0);
                if laser.two_pt_correction_available {
                    let xy = distance * cos_v - vo * sin_v;
                    let xx = (xy * sin_a - h * cos_a).abs();
                    let yy = (xy * cos_a + h * sin_a).abs();
                    let dc = laser.dist_correction;
                    corr_x = (dc - laser.dist_correction_x) * (xx - 2.4) / (25.04 - 2.4) + laser.dist_correction_x - dc;
                    corr_y =
                        (dc - laser.dist_correction_y) * (yy - 1.93) / (25.04 - 1.93) + laser.dist_correction_y - dc;
                }
                let dist_x = distance + corr_x;
                let dist_y = distance + corr_y;
                // Velodyne frame: x right, y forward.
                let vx = (dist_x * cos_v - vo * sin_v) * sin_a - h * cos_a;
                let vy = (dist_y * cos_v - vo * sin_v) * cos_a + h * sin_a;
                let z = dist_y * sin_v + vo * cos_v;

                let point = Point {
                    x: vy,
                    y: -vx,
                    z,
                    intensity: corrected_intensity(
                        ret.intensity,
                        ret.distance,
                        laser.focal_distance,
                        laser.focal_slope,
                        laser.min_intensity,
                        laser.max_intensity,
                    ),
                    ring: trig.ring,
                    laser: firing.laser as u16,
                    distance,
                    azimuth_deg,
                    time_offset_us: firing.offset_us,
                    return_kind: kind,
                };
                if out.push(point).is_err() {
                    // Cannot happen: at most 384 returns per packet.
                    break;
                }
                summary.points += 1;
            }
        }
        Ok(summary)
    }
}

/// Rotation rate (0.01 degree per microsecond) for each block in use, from the azimuth change to
/// the next later firing in the packet; the last firings reuse the previous rate, and a packet
/// with a single firing time takes `prior`.
fn rotation_rates(azimuth: &[u16], start_us: &[f32], prior: f32) -> [f32; BLOCKS_PER_PACKET] {
    let mut rate = [f32::NAN; BLOCKS_PER_PACKET];
    let n = azimuth.len().min(start_us.len()).min(BLOCKS_PER_PACKET);
    for i in 0..n {
        let next = (i + 1..n).find(|&j| start_us[j] > start_us[i] + 1e-3);
        if let Some(j) = next {
            let diff = (azimuth[j] as u32 + AZIMUTH_UNITS as u32 - azimuth[i] as u32) % AZIMUTH_UNITS as u32;
            let r = diff as f32 / (start_us[j] - start_us[i]);
            if (0.0..=MAX_RATE_CDEG_PER_US).contains(&r) {
                rate[i] = r;
            }
        }
    }
    // Fill gaps (last firings, implausible jumps) with the nearest earlier rate, else 0.
    let mut last = rate.iter().copied().find(|r| !r.is_nan()).unwrap_or(prior);
    for r in rate.iter_mut() {
        if r.is_nan() {
            *r = last;
        } else {
            last = *r;
        }
    }
    rate
}

/// Intensity with the focal-distance correction (HDL-64E) and the laser's clamp.
/// `focal_distance` is in metres as in ROS files; the formula uses centimetres.
fn corrected_intensity(raw: u8, raw_distance: u16, focal_distance: f32, focal_slope: f32, min: u8, max: u8) -> u8 {
    let mut value = raw as f32;
    if focal_slope != 0.0 {
        let f = 1.0 - focal_distance * 100.0 / 13100.0;
        let focal_offset = 256.0 * f * f;
        let s = 1.0 - raw_distance as f32 / 65535.0;
        value += focal_slope * (focal_offset - 256.0 * s * s).abs();
    }
    value.clamp(min as f32, max as f32) as u8
}

#[cfg(test)]
mod tests {
    use super::super::packet::{BLOCK_LEN, DATA_PACKET_LEN};
    use super::*;

    fn vlp16_packet(mode: u8, az0: u16, step: u16, distance: u16) -> Vec<u8> {
        let mut p = vec![0u8; DATA_PACKET_LEN];
        for b in 0..BLOCKS_PER_PACKET {
            let o = b * BLOCK_LEN;
            p[o..o + 2].copy_from_slice(&0xEEFFu16.to_le_bytes());
            let step_b = if mode == 0x39 { b / 2 } else { b } as u16;
            let az = (az0 as u32 + step as u32 * step_b as u32) % 36000;
            p[o + 2..o + 4].copy_from_slice(&(az as u16).to_le_bytes());
            for c in 0..RETURNS_PER_BLOCK {
                let d = distance + if mode == 0x39 && b % 2 == 1 && c > 0 { 10 } else { 0 };
                p[o + 4 + 3 * c..o + 6 + 3 * c].copy_from_slice(&d.to_le_bytes());
                p[o + 6 + 3 * c] = 100;
            }
        }
        p[1204] = mode;
        p[1205] = 0x22;
        p
    }

    fn decoder(config: DecoderConfig) -> Decoder {
        let cal = Calibration::builtin(SensorModel::Vlp16).unwrap();
        Decoder::new(SensorModel::Vlp16, cal, config).unwrap()
    }

    #[test]
    fn geometry_follows_ros_convention() {
        let cfg = DecoderConfig { interpolate_azimuth: false, ..DecoderConfig::default() };
        let dec = decoder(cfg);
        let mut out = PacketPoints::new();
        // Azimuth 0: forward. 5000 * 2 mm = 10 m.
        let p = vlp16_packet(0x37, 0, 0, 5000);
        let s = dec.decode_payload(&p, &mut out).unwrap();
        assert_eq!(s.points, 384);
        let first = out[0]; // laser 0, -15 degrees
        assert!((first.x - 10.0 * 15f32.to_radians().cos()).abs() < 1e-4);
        assert!(first.y.abs() < 1e-4);
        assert!((first.z + 10.0 * 15f32.to_radians().sin()).abs() < 1e-4);
        assert_eq!(first.ring, 0);
        assert_eq!(first.return_kind, ReturnKind::Strongest);
        // Azimuth 90 (clockwise from above): to the right, -y.
        let p = vlp16_packet(0x38, 9000, 0, 5000);
        dec.decode_payload(&p, &mut out).unwrap();
        let q = out[1]; // laser 1, +1 degree
        assert!(q.x.abs() < 1e-3 && (q.y + 10.0 * 1f32.to_radians().cos()).abs() < 1e-3);
        assert_eq!(q.return_kind, ReturnKind::Last);
        assert_eq!(q.ring, 8);
    }

    #[test]
    fn azimuth_interpolation_and_timing() {
        let dec = decoder(DecoderConfig::default());
        let mut out = PacketPoints::new();
        // 40 cdeg per block = two sequences of 110.592 us.
        let p = vlp16_packet(0x37, 35_900, 40, 5000);
        dec.decode_payload(&p, &mut out).unwrap();
        let rate = 40.0 / 110.592;
        // Block 0, channel 16: second sequence, 55.296 us later.
        let p16 = out[16];
        assert!((p16.azimuth_deg - (359.0 + rate * 55.296 * 0.01)).abs() < 1e-3);
        assert!((p16.time_offset_us - 55.296).abs() < 1e-3);
        // Block 3 wraps through 0.
        assert!((out[3 * 32].azimuth_deg - 0.2).abs() < 1e-3);
        // The last block reuses the previous rate.
        let last = out[383];
        let expect = (359.0 + 0.4 * 11.0 + rate * (55.296 + 2.304 * 15.0) * 0.01) % 360.0;
        assert!((last.azimuth_deg - expect).abs() < 1e-3, "{}", last.azimuth_deg);
    }

    #[test]
    fn filters_and_dual_returns() {
        let mut out = PacketPoints::new();
        let cfg = DecoderConfig { min_range_m: 0.4, max_range_m: 5.0, ..DecoderConfig::default() };
        // 10 m: all out of range.
        let s = decoder(cfg).decode_payload(&vlp16_packet(0x37, 0, 40, 5000), &mut out).unwrap();
        assert_eq!((s.points, s.out_of_range), (0, 384));
        // Zero distance: dropped.
        let s = decoder(DecoderConfig::default()).decode_payload(&vlp16_packet(0x37, 0, 40, 0), &mut out).unwrap();
        assert_eq!((s.points, s.zero_distance), (0, 384));
        // Window on block azimuth.
        let cfg = DecoderConfig {
            azimuth_window: Some(AzimuthWindow { start_cdeg: 35_000, end_cdeg: 100 }),
            ..DecoderConfig::default()
        };
        let s = decoder(cfg).decode_payload(&vlp16_packet(0x37, 35_950, 40, 5000), &mut out).unwrap();
        // Blocks at 359.5, 359.9, 0.3, 0.7 are inside; 1.1 onwards outside.
        assert_eq!((s.points, s.outside_window), (128, 256));

        // Dual: even blocks last, odd blocks strongest; odd channel 0 duplicates the last.
        let dual = vlp16_packet(0x39, 0, 40, 5000);
        let s = decoder(DecoderConfig::default()).decode_payload(&dual, &mut out).unwrap();
        assert_eq!(s.points, 192);
        assert!(out.iter().all(|p| p.return_kind == ReturnKind::Strongest));
        let cfg = DecoderConfig { dual_selection: DualSelection::Both, ..DecoderConfig::default() };
        let s = decoder(cfg).decode_payload(&dual, &mut out).unwrap();
        assert_eq!((s.points, s.duplicate_echo), (384 - 6, 6));
        // Both echoes of one firing share time and azimuth.
        assert_eq!(out[1].time_offset_us, out[32].time_offset_us);
    }

    #[test]
    fn bad_input_is_an_error() {
        let dec = decoder(DecoderConfig::default());
        let mut out = PacketPoints::new();
        assert!(matches!(
            dec.decode_payload(&[0u8; 100], &mut out),
            Err(DecodeError::Packet(PacketError::WrongLength { .. }))
        ));
        let mut p = vlp16_packet(0x37, 0, 40, 5000);
        p[1204] = 0x00;
        assert_eq!(dec.decode_payload(&p, &mut out), Err(DecodeError::UnknownReturnMode(0)));
        assert!(dec.decode_payload(&[0xFF; 1206], &mut out).is_err());
        let cal = Calibration::builtin(SensorModel::Vlp16).unwrap();
        assert!(Decoder::new(SensorModel::Vlp32c, cal.clone(), DecoderConfig::default()).is_err());
        let cfg = DecoderConfig { min_range_m: 5.0, max_range_m: 1.0, ..DecoderConfig::default() };
        assert!(Decoder::new(SensorModel::Vlp16, cal, cfg).is_err());
    }

    #[test]
    fn intensity_correction() {
        assert_eq!(corrected_intensity(50, 1000, 0.0, 0.0, 0, 255), 50);
        assert_eq!(corrected_intensity(50, 1000, 0.0, 0.0, 60, 255), 60);
        assert_eq!(corrected_intensity(250, 1000, 12.0, 1.4, 0, 255), 255);
        assert!(corrected_intensity(10, 30_000, 12.0, 1.0, 0, 255) > 10);
    }
}
