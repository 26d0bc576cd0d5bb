//! One JSON object per fix, one line per datagram, sent over UDP.
//!
//! Fields: `time_unix_us`, `valid`, `reset_counter`, and for a valid fix `quality` ("estimated" or
//! "match_only", "registered"), `local` ([x, y, z] m, map frame), `covariance_xy` (m²), `yaw_rad` and
//! `yaw_std_rad` (when known), for a tracked fix (`quality` "tracked") `velocity_body` ([forward, left]
//! m/s), `yaw_rate` (rad/s, counter-clockwise) and `correction_age_s` (age of the global correction it
//! rests on), and `lat_deg`, `lon_deg`, `alt_m` (ellipsoidal), `alt_msl_m` (when geodetic). A no-fix line
//! carries no position at all.

use super::geodetic::MapFrame;
use crate::fix::{FixQuality, LiveFix};
use serde::Serialize;
use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

/// The serialised view of a fix.
#[derive(Debug, Serialize)]
pub(crate) struct JsonFix {
    /// UTC microseconds since the Unix epoch.
    pub(crate) time_unix_us: u64,
    /// False for no fix.
    pub(crate) valid: bool,
    /// Estimate reset counter.
    pub(crate) reset_counter: u8,
    /// How the fix was produced.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) quality: Option<FixQuality>,
    /// Map frame position, m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) local: Option<[f64; 3]>,
    /// Map frame (x, y) covariance, m².
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) covariance_xy: Option<[[f64; 2]; 2]>,
    /// Map frame yaw, rad.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) yaw_rad: Option<f64>,
    /// Standard deviation of the yaw, rad.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) yaw_std_rad: Option<f64>,
    /// Body-frame velocity (forward, left), m/s, for a tracked fix.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) velocity_body: Option<[f64; 2]>,
    /// Yaw rate (counter-clockwise), rad/s, for a tracked fix.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) yaw_rate: Option<f64>,
    /// Age of the global correction a tracked fix rests on, s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) correction_age_s: Option<f64>,
    /// WGS84 latitude, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) lat_deg: Option<f64>,
    /// WGS84 longitude, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) lon_deg: Option<f64>,
    /// Ellipsoidal height, m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) alt_m: Option<f64>,
    /// Height above mean sea level, m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) alt_msl_m: Option<f64>,
}

impl JsonFix {
    /// The view of `fix` in `frame`.
    pub(crate) fn new(fix: &LiveFix, frame: &MapFrame) -> Self {
        let f = fix.fix.as_ref().ok();
        let g = f.and_then(|f| frame.geodetic(f));
        let track = f.and_then(|f| f.track);
        JsonFix {
            time_unix_us: fix.time_unix_us,
            valid: f.is_some(),
            reset_counter: fix.reset_counter,
            quality: f.map(|f| f.quality),
            local: f.map(|f| [f.position[0], f.position[1], 0.0]),
            covariance_xy: f.map(|f| f.covariance),
            yaw_rad: f.and_then(|f| f.yaw_rad),
            yaw_std_rad: f.and_then(|f| f.yaw_variance).map(|v| v.max(0.0).sqrt()),
            velocity_body: track.map(|t| t.velocity_body),
            yaw_rate: track.map(|t| t.yaw_rate),
            correction_age_s: track.map(|t| t.correction_age_s),
            lat_deg: g.map(|g| g.lat_deg),
            lon_deg: g.map(|g| g.lon_deg),
            alt_m: g.map(|g| g.alt_m),
            alt_msl_m: g.map(|g| g.msl_alt_m()),
        }
    }
}

/// Writes `fix` (in `frame`) as one JSON line (with the trailing newline) into `out`, replacing its
/// contents.
pub(crate) fn write_line(fix: &LiveFix, frame: &MapFrame, out: &mut Vec<u8>) -> io::Result<()> {
    out.clear();
    serde_json::to_writer(&mut *out, &JsonFix::new(fix, frame)).map_err(io::Error::other)?;
    out.push(b'\n');
    Ok(())
}

/// Room for the longest line: 17 numbers of at most 24 characters each (`-2.2250738585072014e-308`),
/// the keys and the punctuation come to about 780 bytes (`longest_line_fits` checks it).
pub(crate) const MAX_LINE: usize = 1024;

/// Sends fixes as JSON lines to one UDP address; reuses one line buffer (never grown).
pub(crate) struct UdpJsonSender {
    socket: UdpSocket,
    target: SocketAddr,
    frame: MapFrame,
    line: Vec<u8>,
}

impl UdpJsonSender {
    /// Binds `bind` (e.g. "0.0.0.0:0") and sends the fixes, in `frame`, to `target` (port 0 is refused:
    /// nothing listens there).
    pub(crate) fn new(bind: impl ToSocketAddrs, target: SocketAddr, frame: MapFrame) -> io::Result<Self> {
        if target.port() == 0 {
            return Err(io::Error::new(io::ErrorKind::InvalidInput, format!("{target}: port 0 is not a destination")));
        }
        Ok(UdpJsonSender { socket: UdpSocket::bind(bind)?, target, frame, line: Vec::with_capacity(MAX_LINE) })
    }

    /// Sends one datagram holding one line.
    pub(crate) fn send(&mut self, fix: &LiveFix) -> io::Result<()> {
        write_line(fix, &self.frame, &mut self.line)?;
        self.socket.send_to(&self.line, self.target)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fix::testing::{self, live};
    use crate::fix::{Fix, TrackInfo};
    use crate::output::geodetic::{Geodetic, LocalTangentPlane, MapAxes};

    #[test]
    fn longest_line_fits() {
        let x = -2.225_073_858_507_201_4e-308;
        let track = TrackInfo {
            velocity_body: [x; 2],
            velocity_variance: x,
            yaw_rate: x,
            resets: u8::MAX,
            correction_scan: u64::MAX,
            correction_age_s: x,
            since_correction_m: x,
        };
        let far = Fix {
            yaw_variance: Some(f64::MAX),
            track: Some(track),
            ..testing::fix([x; 2], [[x; 2]; 2], Some(x), FixQuality::Tracked)
        };
        let origin = Geodetic { lat_deg: -89.9, lon_deg: -179.999_999_999_9, alt_m: x, geoid_separation_m: 1e300 };
        let frame = MapFrame::on(LocalTangentPlane::new(origin, MapAxes { x_axis_yaw_rad: -0.1 }).unwrap());
        let mut line = Vec::new();
        write_line(&LiveFix { time_unix_us: u64::MAX, ..live(0, far, u8::MAX) }, &frame, &mut line).unwrap();
        assert!(line.len() <= MAX_LINE, "{} bytes", line.len());
    }

    #[test]
    fn port_zero_is_not_a_destination() {
        let err = UdpJsonSender::new("127.0.0.1:0", "127.0.0.1:0".parse().unwrap(), MapFrame::default())
            .err()
            .expect("port 0 accepted");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
    }

    #[test]
    fn loopback_lines() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(std::time::Duration::from_secs(5))).unwrap();
        let origin = Geodetic { lat_deg: 1.5, lon_deg: 2.5, alt_m: 10.0, geoid_separation_m: 4.0 };
        let frame = MapFrame::on(LocalTangentPlane::new(origin, MapAxes::default()).unwrap());
        let mut tx = UdpJsonSender::new("127.0.0.1:0", rx.local_addr().unwrap(), frame).unwrap();
        let at = testing::fix([0.0, 0.0], [[1.0, 0.0], [0.0, 2.0]], Some(0.5), FixQuality::MatchOnly);
        tx.send(&live(42, at, 3)).unwrap();
        tx.send(&testing::no_fix(43)).unwrap();
        let mut buf = [0u8; 1024];
        let n = rx.recv(&mut buf).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&buf[..n]).unwrap();
        assert_eq!(buf[n - 1], b'\n');
        assert_eq!(v["quality"], "match_only");
        assert_eq!(v["reset_counter"], 3);
        assert_eq!(v["local"][2], 0.0);
        assert!((v["alt_msl_m"].as_f64().unwrap() - 6.0).abs() < 1e-6, "{v}");
        let n = rx.recv(&mut buf).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&buf[..n]).unwrap();
        assert_eq!(v, serde_json::json!({"time_unix_us": 43, "valid": false, "reset_counter": 0}));
    }
}
