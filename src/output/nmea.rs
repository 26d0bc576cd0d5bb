//! NMEA 0183 GGA, RMC, GST and HDT sentences, for autopilots and tools that take a serial GPS.
//!
//! Fix quality tells the truth: GGA quality 0 / RMC status V / mode N for no fix (or no geodetic position);
//! GGA quality 1 (autonomous fix) with RMC mode A for an [`FixQuality::Registered`],
//! [`FixQuality::Estimated`] or [`FixQuality::Tracked`] fix, and GGA quality 6
//! (estimated) with RMC mode E for an [`FixQuality::MatchOnly`] fix. RTK or DGPS is never claimed. HDOP is
//! a pseudo-DOP, the DRMS horizontal sigma in metres over a 1 m range error. Speed and course are unknown and
//! left empty. GST carries the 1-sigma error ellipse and the latitude and longitude sigmas from the
//! covariance; its RMS and altitude sigma are empty. Times are UTC from `time_unix_us`.

use super::geodetic::MapFrame;
use super::terms::{drms_m, error_ellipse, UtcTime};
use crate::fix::{FixQuality, LiveFix};
use core::fmt::Write;

/// One sentence, `$...*hh\r\n`; NMEA caps them at 82 characters, the buffer leaves room.
pub(crate) type Sentence = heapless::String<96>;

/// NMEA output settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NmeaConfig {
    /// Talker id, e.g. "GP" or "GN".
    pub talker: [u8; 2],
    /// Satellites-in-use field of GGA. 0 by default (none are used); receivers that gate on it need it set.
    pub satellites_reported: u8,
    /// The map frame: its origin for the positions, its axes for the covariance in north/east.
    pub frame: MapFrame,
}

impl Default for NmeaConfig {
    fn default() -> Self {
        NmeaConfig { talker: *b"GP", satellites_reported: 0, frame: MapFrame::default() }
    }
}

/// Writes NMEA sentences for fixes.
pub struct NmeaEncoder {
    config: NmeaConfig,
}

impl NmeaEncoder {
    /// A new encoder.
    pub fn new(config: NmeaConfig) -> Self {
        NmeaEncoder { config }
    }

    /// GGA: time, position, fix quality, satellites, pseudo-HDOP, MSL altitude and geoid separation.
    pub fn gga(&self, fix: &LiveFix) -> Sentence {
        let t = UtcTime::from_unix_us(fix.time_unix_us);
        let mut body = Sentence::new();
        push(&mut body, format_args!("{}GGA,", self.talker()));
        push_time(&mut body, &t);
        match self.config.frame.located(fix) {
            Some((f, g)) => {
                push_lat_lon(&mut body, g.lat_deg, g.lon_deg);
                let quality = match f.quality {
                    FixQuality::Registered | FixQuality::Estimated | FixQuality::Tracked => 1,
                    FixQuality::MatchOnly => 6,
                };
                push(
                    &mut body,
                    format_args!(
                        ",{},{:02},{:.1},{:.2},M,{:.2},M,,",
                        quality,
                        self.config.satellites_reported.min(99),
                        drms_m(&f.covariance),
                        g.msl_alt_m(),
                        g.geoid_separation_m
                    ),
                );
            }
            None => push(&mut body, format_args!(",,,,,0,00,,,M,,M,,")),
        }
        finish(&body)
    }

    /// RMC: time, status A/V, position, empty speed and course, date and mode indicator.
    pub fn rmc(&self, fix: &LiveFix) -> Sentence {
        let t = UtcTime::from_unix_us(fix.time_unix_us);
        let mut body = Sentence::new();
        push(&mut body, format_args!("{}RMC,", self.talker()));
        push_time(&mut body, &t);
        let date = format_args!("{:02}{:02}{:02}", t.day, t.month, t.year.rem_euclid(100));
        match self.config.frame.located(fix) {
            Some((f, g)) => {
                push(&mut body, format_args!(",A"));
                push_lat_lon(&mut body, g.lat_deg, g.lon_deg);
                let mode = match f.quality {
                    FixQuality::Registered | FixQuality::Estimated | FixQuality::Tracked => 'A',
                    FixQuality::MatchOnly => 'E',
                };
                push(&mut body, format_args!(",,,{date},,,{mode}"));
            }
            None => push(&mut body, format_args!(",V,,,,,,,{date},,,N")),
        }
        finish(&body)
    }

    /// GST: error ellipse (σ major, σ minor, major-axis bearing in degrees from true north) and σ lat,
    /// σ lon in metres; all empty for no fix.
    pub fn gst(&self, fix: &LiveFix) -> Sentence {
        let t = UtcTime::from_unix_us(fix.time_unix_us);
        let mut body = Sentence::new();
        push(&mut body, format_args!("{}GST,", self.talker()));
        push_time(&mut body, &t);
        if let Some(f) = self.config.frame.placed(fix) {
            let ne = self.config.frame.axes.cov_map_to_ne(&f.covariance);
            // The ellipse angle from north towards east is a bearing.
            let (major, minor, angle) = error_ellipse(&ne);
            let bearing = angle.to_degrees().rem_euclid(180.0);
            push(
                &mut body,
                format_args!(
                    ",,{:.3},{:.3},{:.1},{:.3},{:.3},",
                    major,
                    minor,
                    bearing,
                    ne[0][0].max(0.0).sqrt(),
                    ne[1][1].max(0.0).sqrt()
                ),
            );
        } else {
            push(&mut body, format_args!(",,,,,,,"));
        }
        finish(&body)
    }

    /// HDT: true heading in degrees, only for a valid fix with a heading (None otherwise: HDT has no
    /// "unknown" form).
    pub(crate) fn hdt(&self, fix: &LiveFix) -> Option<Sentence> {
        let yaw = self.config.frame.placed(fix)?.yaw_rad?;
        let heading = self.config.frame.axes.yaw_map_to_ned(yaw).to_degrees().rem_euclid(360.0);
        let mut body = Sentence::new();
        push(&mut body, format_args!("{}HDT,{heading:.2},T", self.talker()));
        Some(finish(&body))
    }

    fn talker(&self) -> &str {
        core::str::from_utf8(&self.config.talker).unwrap_or("GP")
    }
}

/// XOR of the bytes between `$` and `*`.
pub(crate) fn checksum(body: &str) -> u8 {
    body.bytes().fold(0, |acc, b| acc ^ b)
}

fn push(s: &mut Sentence, args: core::fmt::Arguments<'_>) {
    // Every sentence built here is shorter than the buffer; a failure would only truncate it.
    let _ = s.write_fmt(args);
}

fn push_time(s: &mut Sentence, t: &UtcTime) {
    push(s, format_args!("{:02}{:02}{:02}.{:02}", t.hour, t.minute, t.second, t.micros / 10_000));
}

/// `ddmm.mmmmm,N,dddmm.mmmmm,E` (1e-5 minute is about 2 cm).
fn push_lat_lon(s: &mut Sentence, lat_deg: f64, lon_deg: f64) {
    let (lat_d, lat_m) = degrees_minutes(lat_deg.abs());
    let (lon_d, lon_m) = degrees_minutes(lon_deg.abs());
    let ns = if lat_deg < 0.0 { 'S' } else { 'N' };
    let ew = if lon_deg < 0.0 { 'W' } else { 'E' };
    push(s, format_args!(",{lat_d:02}{lat_m:08.5},{ns},{lon_d:03}{lon_m:08.5},{ew}"));
}

/// Whole degrees and minutes, with the minutes rounded to 5 decimals first so "60.00000" cannot appear.
fn degrees_minutes(deg: f64) -> (u32, f64) {
    let total = (deg * 60.0 * 1e5).round() / 1e5;
    let d = (total / 60.0).floor();
    (d as u32, total - d * 60.0)
}

fn finish(body: &Sentence) -> Sentence {
    let mut out = Sentence::new();
    push(&mut out, format_args!("${}*{:02X}\r\n", body, checksum(body)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fix::testing::{self, live};
    use crate::fix::Fix;
    use crate::output::geodetic::{Geodetic, LocalTangentPlane, MapAxes};

    const TIME_US: u64 = 1_709_251_198_250_000;

    fn config() -> NmeaConfig {
        let origin = Geodetic { lat_deg: -33.5, lon_deg: -70.25, alt_m: 600.0, geoid_separation_m: 30.0 };
        NmeaConfig {
            frame: MapFrame::on(LocalTangentPlane::new(origin, MapAxes::default()).unwrap()),
            ..Default::default()
        }
    }

    /// A fix at the origin.
    fn fix() -> Fix {
        testing::fix([0.0, 0.0], [[0.04, 0.0], [0.0, 0.09]], None, FixQuality::Estimated)
    }

    #[test]
    fn gga_fields_and_checksum() {
        let s = NmeaEncoder::new(config()).gga(&live(TIME_US, fix(), 0));
        assert!(s.starts_with("$GPGGA,235958.25,3330.00000,S,07015.00000,W,1,00,0.4,570.00,M,30.00,M,,*"), "{s}");
        let star = s.find('*').unwrap();
        assert_eq!(u8::from_str_radix(&s[star + 1..star + 3], 16).unwrap(), checksum(&s[1..star]));
        assert!(s.ends_with("\r\n") && s.len() <= 82);
    }

    #[test]
    fn no_fix_is_quality_zero() {
        let enc = NmeaEncoder::new(config());
        let no = testing::no_fix(TIME_US);
        assert!(enc.gga(&no).starts_with("$GPGGA,235958.25,,,,,0,00,,,M,,M,,*"));
        assert!(enc.rmc(&no).starts_with("$GPRMC,235958.25,V,,,,,,,290224,,,N*"));
        assert!(enc.gst(&no).starts_with("$GPGST,235958.25,,,,,,,*"));
        // Valid but without a geodetic position is no fix too.
        let without_origin = NmeaEncoder::new(NmeaConfig::default());
        assert!(without_origin.gga(&live(TIME_US, fix(), 0)).contains(",0,00,"));
    }

    #[test]
    fn rmc_and_gst() {
        let enc = NmeaEncoder::new(config());
        let rmc = enc.rmc(&live(TIME_US, Fix { quality: FixQuality::MatchOnly, ..fix() }, 0));
        assert!(rmc.starts_with("$GPRMC,235958.25,A,3330.00000,S,07015.00000,W,,,290224,,,E*"), "{rmc}");
        // Map y (north) sigma 0.3 is the major axis, bearing 0.
        let gst = enc.gst(&live(TIME_US, fix(), 0));
        assert!(gst.starts_with("$GPGST,235958.25,,0.300,0.200,0.0,0.300,0.200,*"), "{gst}");
    }

    #[test]
    fn minutes_never_reach_sixty() {
        let (d, m) = degrees_minutes(10.999_999_999_9);
        assert_eq!((d, m), (11, 0.0));
    }
}
