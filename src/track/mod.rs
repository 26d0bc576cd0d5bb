//! Tracking at sensor rate: scan-to-keyframe odometry on every scan ([`odometry`]) and the late global
//! fixes of the BEVPlace path as corrections of it ([`fuse`]). [`Tracker`] is the one composition,
//! used by `run` and `track-eval` alike.

pub(crate) mod fuse;
pub(crate) mod odometry;

pub use fuse::{FuseParams, Fuser, GlobalCounts, GlobalFix, GlobalOutcome, MapPose};
pub(crate) use odometry::{Odom, Odometry, OdometryError, OdometryParams, TrackLost};

use crate::bev::BevImage;
use crate::register::Geometry;

/// The pose of one scan from the tracker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracked {
    /// The scan's odometry (None when the image was unusable).
    pub odom: Option<Odom>,
    /// Why tracking broke at this scan (a new segment began, or the image was unusable).
    pub(crate) lost: Option<TrackLost>,
    /// The map pose, once the segment has a correction.
    pub(crate) map: Option<MapPose>,
}

/// Odometry and corrections of one sensor.
pub struct Tracker {
    odometry: Odometry,
    fuser: Fuser,
}

impl Tracker {
    /// A tracker for images of `geometry`.
    pub fn new(geometry: Geometry, odometry: OdometryParams, fuse: FuseParams) -> Result<Self, OdometryError> {
        Ok(Tracker { odometry: Odometry::new(geometry, odometry)?, fuser: Fuser::new(fuse) })
    }

    /// Track scan number `scan`, taken at `time_s`.
    pub fn scan(&mut self, scan: u64, time_s: f64, image: &BevImage) -> Tracked {
        match self.odometry.track(image, time_s) {
            Ok(odom) => {
                self.fuser.record(scan, time_s, odom);
                Tracked { odom: Some(odom), lost: odom.lost, map: self.fuser.map_pose(&odom) }
            }
            Err(lost) => Tracked { odom: None, lost: Some(lost), map: None },
        }
    }

    /// The map pose of a scan's odometry under the corrections applied now.
    pub(crate) fn map_pose(&self, odom: &Odom) -> Option<MapPose> {
        self.fuser.map_pose(odom)
    }

    /// Offer a global fix (of an earlier scan).
    pub fn global(&mut self, fix: &GlobalFix) -> GlobalOutcome {
        self.fuser.global(fix)
    }

    /// The next scan starts a new segment (the caller knows of a gap).
    pub(crate) fn reset_odometry(&mut self) {
        self.odometry.reset();
    }

    /// Re-localisations so far.
    pub(crate) fn resets(&self) -> u8 {
        self.fuser.resets()
    }
}

#[cfg(test)]
mod tests;
