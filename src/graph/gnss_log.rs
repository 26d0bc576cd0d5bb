//! GNSS positions for anchoring a map (`map build --gnss`): an NMEA 0183 log (GGA, with the GST of
//! the same time for the accuracy, else HDOP times a UERE) or a CSV `time_s,lat_deg,lon_deg,sigma_m`.
//! A line that cannot be used is counted by its reason and dropped; docs/map.md, "GNSS anchoring".

use std::collections::HashMap;

use crate::output::nmea::checksum;

/// One position of the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Sample {
    /// Time (s) on the log's [`Clock`].
    pub(crate) time_s: f64,
    pub(crate) lat_deg: f64,
    pub(crate) lon_deg: f64,
    /// Height above the ellipsoid (m), when the log gives it (GGA: altitude plus geoid separation).
    pub(crate) alt_m: Option<f64>,
    /// Standard deviations east and north (m).
    pub(crate) sigma_en_m: [f64; 2],
}

/// What a log's times count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Clock {
    /// NMEA: seconds of the UTC day of the first sentence, continued past midnight.
    UtcTimeOfDay,
    /// CSV: the clock of the scans' stamps (seconds).
    Scans,
}

/// Lines of a log that were not used, by reason.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub(crate) struct Dropped {
    /// Not a sentence or a CSV row: a missing `$` or `*hh`, too few fields, a field that is not a number.
    pub(crate) unreadable: usize,
    /// An NMEA sentence whose checksum does not match.
    pub(crate) bad_checksum: usize,
    /// A GGA without a fix (quality 0 or no position).
    pub(crate) no_fix: usize,
    /// A value that is not finite or outside its range (latitude, longitude, time, a sigma <= 0).
    pub(crate) out_of_range: usize,
    /// A GGA with neither a GST of its time nor an HDOP.
    pub(crate) no_accuracy: usize,
    /// A second position of the same time.
    pub(crate) duplicate_time: usize,
}

impl Dropped {
    pub(crate) fn total(&self) -> usize {
        self.unreadable + self.bad_checksum + self.no_fix + self.out_of_range + self.no_accuracy + self.duplicate_time
    }
}

/// A log's positions, in time order.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct GnssLog {
    pub(crate) samples: Vec<Sample>,
    pub(crate) clock: Clock,
    pub(crate) dropped: Dropped,
    /// Positions whose accuracy came from a GST, and from HDOP times the UERE.
    pub(crate) sigma_from_gst: usize,
    pub(crate) sigma_from_hdop: usize,
}

/// Why a log gave no position.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub(crate) enum GnssError {
    #[error("GNSS log: no usable position in {lines} lines (dropped: {dropped:?})")]
    Empty { lines: usize, dropped: Dropped },
}

/// The header a CSV log may start with.
pub(crate) const CSV_HEADER: &str = "time_s,lat_deg,lon_deg,sigma_m";

/// Read a log: NMEA when a line starts with `$`, else CSV (blank lines and `#` comments skipped).
/// `uere_m` turns a GGA's HDOP into a horizontal sigma when no GST gives one.
pub(crate) fn parse(text: &str, uere_m: f64) -> Result<GnssLog, GnssError> {
    let lines = text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#'));
    let nmea = lines.clone().any(|l| l.starts_with('$'));
    let mut dropped = Dropped::default();
    let (mut samples, clock, from_gst, from_hdop) = if nmea {
        let (samples, from_gst, from_hdop) = read_nmea(lines, uere_m, &mut dropped);
        (samples, Clock::UtcTimeOfDay, from_gst, from_hdop)
    } else {
        (read_csv(lines, &mut dropped), Clock::Scans, 0, 0)
    };
    samples.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    let before = samples.len();
    samples.dedup_by(|b, a| (b.time_s - a.time_s).abs() < 1e-3);
    dropped.duplicate_time += before - samples.len();
    if samples.is_empty() {
        return Err(GnssError::Empty { lines: text.lines().count(), dropped });
    }
    Ok(GnssLog { samples, clock, dropped, sigma_from_gst: from_gst, sigma_from_hdop: from_hdop })
}

/// Why a line was not used.
enum Unused {
    /// Not a position sentence (RMC, GSV, ...): ignored, not counted.
    Other,
    Dropped(fn(&mut Dropped) -> &mut usize),
}

const UNREADABLE: Unused = Unused::Dropped(|d| &mut d.unreadable);
const OUT_OF_RANGE: Unused = Unused::Dropped(|d| &mut d.out_of_range);

/// A GGA's content.
struct Gga {
    time_s: f64,
    lat_deg: f64,
    lon_deg: f64,
    alt_m: Option<f64>,
    hdop: Option<f64>,
}

fn read_nmea<'a>(
    lines: impl Iterator<Item = &'a str>,
    uere_m: f64,
    dropped: &mut Dropped,
) -> (Vec<Sample>, usize, usize) {
    let mut fixes: Vec<Gga> = Vec::new();
    // GST sigmas (east, north) by the time of day in milliseconds.
    let mut gst: HashMap<i64, [f64; 2]> = HashMap::new();
    for line in lines {
        let outcome = sentence_fields(line).and_then(|fields| match fields[0].get(2..) {
            Some("GGA") => gga(&fields).map(|g| fixes.push(g)),
            Some("GST") => gst_sigmas(&fields).map(|(t, sigma)| {
                gst.insert(millis(t), sigma);
            }),
            _ => Err(Unused::Other),
        });
        if let Err(Unused::Dropped(counter)) = outcome {
            *counter(dropped) += 1;
        }
    }
    let (mut samples, mut from_gst, mut from_hdop) = (Vec::with_capacity(fixes.len()), 0, 0);
    let (mut day_s, mut previous) = (0.0, f64::NEG_INFINITY);
    for g in fixes {
        // Past midnight (a time of day more than 12 h before the last one): the next day.
        if g.time_s + day_s < previous - 43_200.0 {
            day_s += 86_400.0;
        }
        let time_s = g.time_s + day_s;
        previous = time_s;
        let sigma_en_m = match (gst.get(&millis(g.time_s)), g.hdop) {
            (Some(sigma), _) => {
                from_gst += 1;
                *sigma
            }
            (None, Some(hdop)) => {
                from_hdop += 1;
                [hdop * uere_m / std::f64::consts::SQRT_2; 2]
            }
            (None, None) => {
                dropped.no_accuracy += 1;
                continue;
            }
        };
        samples.push(Sample { time_s, lat_deg: g.lat_deg, lon_deg: g.lon_deg, alt_m: g.alt_m, sigma_en_m });
    }
    (samples, from_gst, from_hdop)
}

fn millis(time_s: f64) -> i64 {
    (time_s * 1e3).round() as i64
}

/// The comma-separated fields of `$body*hh` with a matching checksum.
fn sentence_fields(line: &str) -> Result<Vec<&str>, Unused> {
    let rest = line.strip_prefix('$').ok_or(UNREADABLE)?;
    let (body, sum) = rest.rsplit_once('*').ok_or(UNREADABLE)?;
    let sum = (sum.len() == 2).then(|| u8::from_str_radix(sum, 16).ok()).flatten().ok_or(UNREADABLE)?;
    if !body.is_ascii() {
        return Err(UNREADABLE);
    }
    if checksum(body) != sum {
        return Err(Unused::Dropped(|d| &mut d.bad_checksum));
    }
    Ok(body.split(',').collect())
}

/// GGA: time, latitude, N/S, longitude, E/W, quality, satellites, HDOP, altitude, M, geoid
/// separation, M, ...
fn gga(f: &[&str]) -> Result<Gga, Unused> {
    if f.len() < 12 {
        return Err(UNREADABLE);
    }
    let time_s = time_of_day(f[1])?;
    if number(f[6])? == 0.0 || f[2].is_empty() || f[4].is_empty() {
        return Err(Unused::Dropped(|d| &mut d.no_fix));
    }
    let lat_deg = angle(f[2], f[3], "N", "S", 90.0)?;
    let lon_deg = angle(f[4], f[5], "E", "W", 180.0)?;
    let optional = |s: &str| if s.is_empty() { Ok(None) } else { number(s).map(Some) };
    let (alt, separation) = (optional(f[9])?, optional(f[11])?);
    let hdop = optional(f[8])?.filter(|h| *h > 0.0);
    if [alt, separation, hdop].iter().flatten().any(|v| !v.is_finite()) {
        return Err(OUT_OF_RANGE);
    }
    Ok(Gga { time_s, lat_deg, lon_deg, alt_m: alt.map(|a| a + separation.unwrap_or(0.0)), hdop })
}

/// GST: time, rms, semi-major, semi-minor, orientation, latitude sigma, longitude sigma, altitude
/// sigma; the time and the (east, north) sigmas.
fn gst_sigmas(f: &[&str]) -> Result<(f64, [f64; 2]), Unused> {
    if f.len() < 8 {
        return Err(UNREADABLE);
    }
    let time_s = time_of_day(f[1])?;
    let (north, east) = (number(f[6])?, number(f[7])?);
    if !(north > 0.0 && east > 0.0 && north.is_finite() && east.is_finite()) {
        return Err(OUT_OF_RANGE);
    }
    Ok((time_s, [east, north]))
}

fn number(s: &str) -> Result<f64, Unused> {
    s.parse::<f64>().map_err(|_| UNREADABLE)
}

/// `hhmmss[.ss]` to seconds of the day.
fn time_of_day(s: &str) -> Result<f64, Unused> {
    if s.len() < 6 || !s.is_char_boundary(2) || !s.is_char_boundary(4) {
        return Err(UNREADABLE);
    }
    let (h, m, sec) = (number(&s[..2])?, number(&s[2..4])?, number(&s[4..])?);
    if !(h < 24.0 && m < 60.0 && (0.0..61.0).contains(&sec) && h >= 0.0 && m >= 0.0) {
        return Err(OUT_OF_RANGE);
    }
    Ok(h * 3600.0 + m * 60.0 + sec)
}

/// `(d)ddmm.mmmm` and its hemisphere to signed degrees, within `limit`.
fn angle(value: &str, hemisphere: &str, positive: &str, negative: &str, limit: f64) -> Result<f64, Unused> {
    let v = number(value)?;
    let sign = match hemisphere {
        h if h == positive => 1.0,
        h if h == negative => -1.0,
        _ => return Err(UNREADABLE),
    };
    let degrees = (v / 100.0).trunc();
    let minutes = v - degrees * 100.0;
    let deg = degrees + minutes / 60.0;
    if !(v.is_finite() && v >= 0.0 && minutes < 60.0 && deg <= limit) {
        return Err(OUT_OF_RANGE);
    }
    Ok(sign * deg)
}

fn read_csv<'a>(lines: impl Iterator<Item = &'a str>, dropped: &mut Dropped) -> Vec<Sample> {
    let mut samples = Vec::new();
    for line in lines {
        if line.replace(' ', "") == CSV_HEADER {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let values: Option<Vec<f64>> =
            (fields.len() == 4).then(|| fields.iter().map(|f| f.parse().ok()).collect()).flatten();
        let Some([time_s, lat_deg, lon_deg, sigma]) = values.as_deref().and_then(|v| <[f64; 4]>::try_from(v).ok())
        else {
            dropped.unreadable += 1;
            continue;
        };
        let ok = time_s.is_finite()
            && (-90.0..=90.0).contains(&lat_deg)
            && (-180.0..=180.0).contains(&lon_deg)
            && sigma > 0.0
            && sigma.is_finite();
        if !ok {
            dropped.out_of_range += 1;
            continue;
        }
        samples.push(Sample { time_s, lat_deg, lon_deg, alt_m: None, sigma_en_m: [sigma; 2] });
    }
    samples
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `$body*hh` with the right checksum.
    fn sentence(body: &str) -> String {
        format!("${body}*{:02X}", checksum(body))
    }

    const GGA: &str = "GPGGA,123519.00,4807.03800,N,01131.00000,E,1,08,0.9,545.4,M,46.9,M,,";
    const GST: &str = "GPGST,123519.00,1.2,1.5,1.0,30.0,0.80,0.60,2.0";

    #[test]
    fn gga_with_its_gst() {
        let text = format!("{}\r\n{}\r\n", sentence(GGA), sentence(GST));
        let log = parse(&text, 3.0).unwrap();
        assert_eq!(log.clock, Clock::UtcTimeOfDay);
        assert_eq!(log.samples.len(), 1);
        let s = log.samples[0];
        assert!((s.time_s - (12.0 * 3600.0 + 35.0 * 60.0 + 19.0)).abs() < 1e-9);
        assert!((s.lat_deg - (48.0 + 7.038 / 60.0)).abs() < 1e-12);
        assert!((s.lon_deg - (11.0 + 31.0 / 60.0)).abs() < 1e-12);
        assert!((s.alt_m.unwrap() - (545.4 + 46.9)).abs() < 1e-9, "altitude plus geoid separation");
        // GST: latitude sigma is north, longitude sigma east.
        assert_eq!(s.sigma_en_m, [0.6, 0.8]);
        assert_eq!((log.sigma_from_gst, log.sigma_from_hdop), (1, 0));
    }

    #[test]
    fn hdop_times_the_uere_without_a_gst_and_the_southern_western_signs() {
        let gga = "GNGGA,000001.50,3351.60000,S,15112.60000,W,2,10,1.4,10.0,M,,M,,";
        let log = parse(&sentence(gga), 3.0).unwrap();
        let s = log.samples[0];
        assert!((s.lat_deg + (33.0 + 51.6 / 60.0)).abs() < 1e-12 && (s.lon_deg + (151.0 + 12.6 / 60.0)).abs() < 1e-12);
        assert_eq!(s.alt_m, Some(10.0), "no geoid separation: the altitude as given");
        // HDOP 1.4 x 3 m is the horizontal (2D) rms; each axis has 1 / sqrt(2) of it.
        let axis = 1.4 * 3.0 / 2f64.sqrt();
        assert!(s.sigma_en_m.iter().all(|v| (v - axis).abs() < 1e-12), "{:?}", s.sigma_en_m);
        assert_eq!((log.sigma_from_gst, log.sigma_from_hdop), (0, 1));
    }

    #[test]
    fn bad_lines_are_counted_and_dropped() {
        let good = sentence(GGA);
        let bad_checksum = format!("${GGA}*{:02X}", checksum(GGA) ^ 0x5A);
        let corrupt = sentence(GGA).replace("4807.03800", "48O7.03800");
        let lines = [
            good.clone(),
            bad_checksum,
            sentence(&GGA.replace("123519.00", "123520.00")).replacen('$', "", 1),
            good[..20].to_string(),
            corrupt.clone(),
            sentence(&GGA.replace("123519.00", "123521.00").replace(",1,08,", ",0,08,")),
            sentence(&GGA.replace("123519.00", "123522.00").replace("4807.03800", "9107.03800")),
            sentence(&GGA.replace("123519.00", "123523.00").replace("01131.00000", "nan")),
            sentence(&GGA.replace("123519.00", "123524.00").replace(",0.9,", ",,")),
            sentence(&GGA.replace("123519.00", "126524.00")),
            good.clone(),
            sentence("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W"),
            String::from("\u{0}\u{ff}garbage"),
        ];
        let log = parse(&lines.join("\n"), 3.0).unwrap();
        assert_eq!(log.samples.len(), 1);
        let d = &log.dropped;
        assert_eq!(d.bad_checksum, 1 + 1, "the changed checksum and the corrupted latitude");
        assert_eq!(d.unreadable, 3, "no $, cut short, garbage");
        assert_eq!(d.no_fix, 1);
        assert_eq!(d.out_of_range, 3, "latitude 91, NaN longitude, 65 minutes");
        assert_eq!(d.no_accuracy, 1);
        assert_eq!(d.duplicate_time, 1);
        assert_eq!(d.total(), 11, "the RMC is not a position, and not counted as dropped");
    }

    #[test]
    fn midnight_continues_the_day() {
        let a = sentence(&GGA.replace("123519.00", "235959.90"));
        let b = sentence(&GGA.replace("123519.00", "000000.10"));
        let log = parse(&format!("{a}\n{b}\n"), 3.0).unwrap();
        let t: Vec<f64> = log.samples.iter().map(|s| s.time_s).collect();
        assert!((t[0] - 86_399.9).abs() < 1e-9 && (t[1] - 86_400.1).abs() < 1e-9, "{t:?}");
    }

    #[test]
    fn csv_rows_in_time_order() {
        let text = format!(
            "{CSV_HEADER}\n# a comment\n1704070771.0,47.1,8.2,2.0\n1704070770.5,47.0,8.1,1.5\n\
             1704070772.0,47.2,8.3,0\n1704070773.0,NaN,8.3,2\nx,1,2\n1704070774.0,47.2,8.3,2,9\n"
        );
        let log = parse(&text, 3.0).unwrap();
        assert_eq!(log.clock, Clock::Scans);
        let t: Vec<f64> = log.samples.iter().map(|s| s.time_s).collect();
        assert_eq!(t, [1_704_070_770.5, 1_704_070_771.0]);
        assert_eq!(log.samples[0].sigma_en_m, [1.5, 1.5]);
        assert_eq!(log.samples[0].alt_m, None);
        assert_eq!(log.dropped.out_of_range, 2, "sigma 0 and NaN");
        assert_eq!(log.dropped.unreadable, 2, "too few and too many fields");
    }

    #[test]
    fn nothing_usable_is_an_error() {
        assert!(matches!(parse("", 3.0), Err(GnssError::Empty { lines: 0, .. })));
        let err = parse(&format!("{}\n", sentence(&GGA.replace(",1,08,", ",0,08,"))), 3.0).unwrap_err();
        assert!(err.to_string().contains("no_fix: 1"), "{err}");
    }
}
