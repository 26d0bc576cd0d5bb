//! The NMEA RMC sentence that Velodyne position packets carry: UTC time, fix status and date.

/// Why an NMEA sentence could not be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum NmeaError {
    /// The packet holds no sentence (all zero).
    #[error("no NMEA sentence")]
    Empty,
    /// The bytes are not printable ASCII.
    #[error("NMEA sentence is not ASCII")]
    NotAscii,
    /// Not an RMC sentence.
    #[error("not an RMC sentence")]
    NotRmc,
    /// The `*hh` checksum does not match.
    #[error("NMEA checksum mismatch")]
    Checksum,
    /// A field is missing or malformed.
    #[error("malformed RMC field: {0}")]
    Field(&'static str),
}

/// Time and date from a `$GPRMC` (or `$GNRMC`) sentence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rmc {
    /// UTC hour 0..=23.
    pub hour: u8,
    /// UTC minute 0..=59.
    pub minute: u8,
    /// UTC second 0..=60.
    pub second: u8,
    /// Fraction of the second, in microseconds.
    pub(crate) micros: u32,
    /// Status `A` (valid fix); `V` gives false.
    pub valid: bool,
    /// Day of month 1..=31.
    pub day: u8,
    /// Month 1..=12.
    pub month: u8,
    /// Full year (two-digit years are taken as 2000 + yy).
    pub year: u16,
}

impl Rmc {
    /// Microseconds past the UTC hour, comparable with data packet timestamps.
    pub fn micros_past_hour(&self) -> u32 {
        (self.minute as u32 * 60 + self.second as u32) * 1_000_000 + self.micros
    }
}

/// Parses the time, status and date fields of an RMC sentence, checking its checksum if present.
pub(crate) fn parse_rmc(sentence: &str) -> Result<Rmc, NmeaError> {
    let s = sentence.trim_end_matches(['\r', '\n', '\0']);
    if s.is_empty() {
        return Err(NmeaError::Empty);
    }
    if !s.bytes().all(|b| (0x20..0x7f).contains(&b)) {
        return Err(NmeaError::NotAscii);
    }
    let body = s.strip_prefix('$').ok_or(NmeaError::NotRmc)?;
    let (body, checksum) = match body.split_once('*') {
        Some((b, c)) => (b, Some(c)),
        None => (body, None),
    };
    if let Some(c) = checksum {
        let want = u8::from_str_radix(c.get(..2).ok_or(NmeaError::Checksum)?, 16).map_err(|_| NmeaError::Checksum)?;
        let got = body.bytes().fold(0u8, |acc, b| acc ^ b);
        if want != got {
            return Err(NmeaError::Checksum);
        }
    }
    let mut fields = body.split(',');
    let talker = fields.next().unwrap_or("");
    if talker.len() != 5 || !talker.ends_with("RMC") {
        return Err(NmeaError::NotRmc);
    }
    let time = fields.next().ok_or(NmeaError::Field("time"))?;
    let status = fields.next().ok_or(NmeaError::Field("status"))?;
    // latitude, N/S, longitude, E/W, speed, course
    for name in ["lat", "ns", "lon", "ew", "speed", "course"] {
        fields.next().ok_or(NmeaError::Field(name))?;
    }
    let date = fields.next().ok_or(NmeaError::Field("date"))?;

    let (hour, minute, second, micros) = parse_hhmmss(time).ok_or(NmeaError::Field("time"))?;
    let valid = match status {
        "A" => true,
        "V" => false,
        _ => return Err(NmeaError::Field("status")),
    };
    if date.len() != 6 {
        return Err(NmeaError::Field("date"));
    }
    let day = two_digits(&date[0..2]).ok_or(NmeaError::Field("date"))?;
    let month = two_digits(&date[2..4]).ok_or(NmeaError::Field("date"))?;
    let yy = two_digits(&date[4..6]).ok_or(NmeaError::Field("date"))?;
    if !(1..=31).contains(&day) || !(1..=12).contains(&month) {
        return Err(NmeaError::Field("date"));
    }
    Ok(Rmc { hour, minute, second, micros, valid, day, month, year: 2000 + yy as u16 })
}

fn parse_hhmmss(t: &str) -> Option<(u8, u8, u8, u32)> {
    if t.len() < 6 || !t.is_char_boundary(6) {
        return None;
    }
    let hour = two_digits(&t[0..2])?;
    let minute = two_digits(&t[2..4])?;
    let second = two_digits(&t[4..6])?;
    if hour > 23 || minute > 59 || second > 60 {
        return None;
    }
    let rest = &t[6..];
    let micros = if rest.is_empty() {
        0
    } else {
        let frac = rest.strip_prefix('.')?;
        if frac.is_empty() || frac.len() > 6 || !frac.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        let value: u32 = frac.parse().ok()?;
        value * 10u32.pow(6 - frac.len() as u32)
    };
    Some((hour, minute, second, micros))
}

fn two_digits(s: &str) -> Option<u8> {
    let b = s.as_bytes();
    if b.len() != 2 || !b[0].is_ascii_digit() || !b[1].is_ascii_digit() {
        return None;
    }
    Some((b[0] - b'0') * 10 + (b[1] - b'0'))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmc_parsing() {
        let s = "$GPRMC,214106,A,3707.8178,N,12139.2690,W,010.3,188.2,230715,013.8,E,D*05\r\n";
        let rmc = parse_rmc(s).unwrap();
        assert_eq!((rmc.hour, rmc.minute, rmc.second, rmc.micros), (21, 41, 6, 0));
        assert!(rmc.valid);
        assert_eq!((rmc.day, rmc.month, rmc.year), (23, 7, 2015));
        assert_eq!(rmc.micros_past_hour(), (41 * 60 + 6) * 1_000_000);

        let frac = "$GNRMC,000001.25,V,,,,,,,010203,,";
        let rmc = parse_rmc(frac).unwrap();
        assert_eq!((rmc.second, rmc.micros, rmc.valid), (1, 250_000, false));
        assert_eq!((rmc.day, rmc.month, rmc.year), (1, 2, 2003));

        let bad_sum = "$GPRMC,214106,A,3707.8178,N,12139.2690,W,010.3,188.2,230715,013.8,E,D*06";
        assert_eq!(parse_rmc(bad_sum), Err(NmeaError::Checksum));
        assert_eq!(parse_rmc(""), Err(NmeaError::Empty));
        assert_eq!(parse_rmc("$GPGGA,1,2"), Err(NmeaError::NotRmc));
        assert_eq!(parse_rmc("$GPRMC,2141"), Err(NmeaError::Field("status")));
        assert_eq!(parse_rmc("$GPRMC,256106,A,,,,,,,230715"), Err(NmeaError::Field("time")));
        assert_eq!(parse_rmc("$GPRMC,214106,A,,,,,,,231315"), Err(NmeaError::Field("date")));
        assert_eq!(parse_rmc("$GPRMC,é"), Err(NmeaError::NotAscii));
    }
}
