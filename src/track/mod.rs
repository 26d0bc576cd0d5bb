//! Tracking at sensor rate: scan-to-keyframe odometry on every scan ([`odometry`]) and the late global
//! fixes of the BEVPlace path as corrections of it ([`fuse`]). [`Tracker`] is the one composition,
//! used by `run` and `track-eval` alike.

pub(crate) mod duty;
pub(crate) mod fuse;
pub(crate) mod lidar;
pub(crate) mod odometry;

pub(crate) use duty::GlobalSchedule;
pub use fuse::{FuseParams, Fuser, GlobalCounts, GlobalFix, GlobalOutcome, MapPose};
pub use lidar::PointParams;
pub(crate) use odometry::{Odom, Odometry, OdometryError, OdometryParams, TrackLost};

use crate::bev::BevImage;
use crate::register::Geometry;
use crate::scan::Point;
use lidar::PointOdometry;

/// The pose of one scan from the tracker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracked {
    /// The scan's odometry (None when the scan was unusable).
    pub odom: Option<Odom>,
    /// Why tracking broke at this scan (a new segment began, or the scan was unusable).
    pub(crate) lost: Option<TrackLost>,
    /// The map pose, once the segment has a correction.
    pub(crate) map: Option<MapPose>,
}

/// What a scan offers the tracker: its BEV image, and its points when it has them.
#[derive(Clone, Copy)]
pub struct TrackInput<'a> {
    /// The scan's BEV image.
    pub image: &'a BevImage,
    /// Its points (none for image-only sequences).
    pub points: Option<&'a [Point]>,
}

/// Odometry and corrections of one sensor: on the scans' points, or on their images.
pub struct Tracker {
    odometry: Odometer,
    fuser: Fuser,
}

/// The odometry a tracker runs.
enum Odometer {
    Points(Box<PointOdometry>),
    Images(Box<Odometry>),
}

impl Tracker {
    /// A tracker of scans with their points, given `points` (its settings and the most points a
    /// scan has), else of images of `geometry`. A tracker of points takes a scan without points
    /// as one with none (lost).
    pub fn new(
        geometry: Geometry,
        odometry: OdometryParams,
        points: Option<(PointParams, usize)>,
        fuse: FuseParams,
    ) -> Result<Self, OdometryError> {
        let odometry = match points {
            Some((params, max_points)) => {
                Odometry::check(&odometry)?;
                Odometer::Points(Box::new(
                    PointOdometry::new(params, odometry.sweep, odometry.max_gap_s, max_points)
                        .ok_or_else(|| OdometryError::unusable(&params))?,
                ))
            }
            None => Odometer::Images(Box::new(Odometry::new(geometry, odometry)?)),
        };
        Ok(Tracker { odometry, fuser: Fuser::new(fuse) })
    }

    /// Track scan number `scan`, taken at `time_s`: on its points when it has them and the tracker
    /// tracks points, else on its image. Points whose times are all zero have none of their own
    /// (their time follows from the sweep).
    pub fn scan(&mut self, scan: u64, time_s: f64, input: TrackInput) -> Tracked {
        let result = match &mut self.odometry {
            Odometer::Points(odometry) => {
                let points = input.points.unwrap_or_default();
                let has_time = points.iter().any(|p| p.time != 0.0);
                odometry.track(points, has_time, time_s)
            }
            Odometer::Images(odometry) => odometry.track(input.image, time_s),
        };
        match result {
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
        match &mut self.odometry {
            Odometer::Points(odometry) => odometry.reset(),
            Odometer::Images(odometry) => odometry.reset(),
        }
    }

    /// The point odometry's state (`None`: scans are tracked on their images).
    pub(crate) fn point_stats(&self) -> Option<lidar::PointStats> {
        match &self.odometry {
            Odometer::Points(odometry) => Some(odometry.stats()),
            Odometer::Images(_) => None,
        }
    }

    /// Re-localisations so far.
    pub(crate) fn resets(&self) -> u8 {
        self.fuser.resets()
    }
}

#[cfg(test)]
mod tests;
