//! The stages of the scan path, each owning its buffers: projection, tracking, description, location.
//! [`super::Localizer`] runs them in order on one thread; `run` runs the same stages on threads of its
//! own (src/live/pipeline.rs). They are built only by [`super::Setup`].

use std::time::Duration;

use crate::bev::{BevImage, BevParams, BevProjector};
use crate::fix::NoFixReason;
use crate::fix::{Fix, FixQuality, TrackInfo};
use crate::locate::{LocateTimes, Locator};
use crate::model::{Descriptor, DescriptorModel};
use crate::scan::Point;
use crate::track::{GlobalFix, GlobalOutcome, Odom, TrackInput, TrackLost, Tracker};

/// Points -> BEV image.
pub(crate) struct BevStage {
    pub(super) projector: BevProjector,
    pub(super) min_points: usize,
}

impl BevStage {
    /// The projection parameters.
    pub(crate) fn params(&self) -> &BevParams {
        self.projector.params()
    }

    /// Project `points`; the image stays in the stage ([`BevStage::image`]).
    pub(crate) fn project(&mut self, points: &[Point]) -> Result<&BevImage, NoFixReason> {
        self.usable(points.len())?;
        self.projector.project(points);
        Ok(self.projector.image())
    }

    /// Whether a scan of `points` points is projected at all (else: too few points).
    pub(crate) fn usable(&self, points: usize) -> Result<(), NoFixReason> {
        if points < self.min_points {
            return Err(NoFixReason::TooFewPoints(points));
        }
        Ok(())
    }

    /// The last projected image.
    pub(crate) fn image(&self) -> &BevImage {
        self.projector.image()
    }
}

/// BEV image -> descriptor (one per inference worker, all on one plan).
pub(crate) struct DescribeStage {
    pub(super) model: DescriptorModel,
}

impl DescribeStage {
    /// The descriptor of `image` into `out`; a failed inference or an output that is not a finite
    /// unit-norm descriptor is [`NoFixReason::Model`].
    pub(crate) fn describe(&mut self, image: &BevImage, out: &mut Descriptor) -> Result<(), NoFixReason> {
        self.model.describe_into(image, out).map_err(|e| NoFixReason::Model(e.to_string()))
    }
}

/// Image and descriptor -> global fix, against the map (retrieval, estimation, registration).
pub(crate) struct LocateStage {
    pub(super) locator: Locator,
}

impl LocateStage {
    /// The fix of a scan; its parts are timed into `times`.
    pub fn locate(
        &mut self,
        image: &BevImage,
        descriptor: &[f32],
        times: &mut LocateTimes,
    ) -> Result<Fix, NoFixReason> {
        self.locator.locate(image, descriptor, times).map_err(NoFixReason::from)
    }
}

/// What tracking one scan gave.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracked {
    /// The tracked fix, or why there is none.
    pub(crate) fix: Result<Fix, NoFixReason>,
    /// The scan's odometry (None when the image was unusable).
    pub odom: Option<Odom>,
    /// Why tracking broke at this scan.
    pub(crate) lost: Option<TrackLost>,
}

/// Every scan through the odometry; global fixes correct it ([`TrackStage::correct`], the one
/// function the global path's results come back through).
pub(crate) struct TrackStage {
    pub(super) tracker: Tracker,
    /// The scan and time of the global fix last applied.
    pub(super) corrected: Option<(u64, f64)>,
    /// The last scan tracked and its time.
    pub(super) last: Option<(Odom, f64)>,
}

impl TrackStage {
    /// Track scan number `scan`, taken at `time_s` (the scans' own clock): its fix from the
    /// corrections applied so far.
    pub(crate) fn track(&mut self, scan: u64, time_s: f64, input: TrackInput) -> Tracked {
        let tracked = self.tracker.scan(scan, time_s, input);
        self.last = tracked.odom.map(|o| (o, time_s));
        Tracked { fix: self.fix(), odom: tracked.odom, lost: tracked.lost }
    }

    /// The fix of the last tracked scan under the corrections applied now.
    pub(crate) fn fix(&self) -> Result<Fix, NoFixReason> {
        let (odom, time_s) = self.last.as_ref().ok_or(NoFixReason::NotLocalised)?;
        let m = self.tracker.map_pose(odom).ok_or(NoFixReason::NotLocalised)?;
        let corrected_at = self.corrected.map_or(*time_s, |(_, t)| t);
        Ok(Fix {
            position: [m.pose.x, m.pose.y],
            covariance: m.covariance,
            yaw_rad: Some(m.pose.yaw),
            yaw_variance: Some(m.yaw_variance),
            quality: FixQuality::Tracked,
            matched: None,
            track: Some(TrackInfo {
                velocity_body: [odom.velocity[0], odom.velocity[1]],
                velocity_variance: odom.velocity_variance,
                yaw_rate: odom.velocity[2],
                resets: m.resets,
                correction_scan: m.correction_scan,
                correction_age_s: (time_s - corrected_at).max(0.0),
                since_correction_m: m.since_correction_m,
            }),
        })
    }

    /// Offer the global path's result for scan `scan`, taken at `time_s`: `None` when it holds no
    /// registered pose (nothing to correct with), else what the tracker made of it.
    pub(crate) fn correct(
        &mut self,
        scan: u64,
        time_s: f64,
        global: &Result<Fix, NoFixReason>,
    ) -> Option<GlobalOutcome> {
        let fix = GlobalFix::registered(scan, global.as_ref().ok()?)?;
        let outcome = self.tracker.global(&fix);
        if outcome.corrected() {
            self.corrected = Some((scan, time_s));
        }
        Some(outcome)
    }

    /// The next scan starts a new track whatever its timestamp says (the caller knows of a gap).
    pub(crate) fn break_track(&mut self) {
        self.tracker.reset_odometry();
        self.last = None;
    }

    /// Re-localisations so far.
    pub(crate) fn resets(&self) -> u8 {
        self.tracker.resets()
    }

    /// The point odometry's state (`None`: scans are tracked on their images).
    pub(crate) fn point_stats(&self) -> Option<crate::track::lidar::PointStats> {
        self.tracker.point_stats()
    }
}

/// Time spent in each stage of one [`super::Localizer::step`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct StageTimes {
    /// Projection.
    pub(crate) bev: Duration,
    /// Tracking.
    pub(crate) track: Duration,
    /// Inference.
    pub(crate) inference: Duration,
    /// Retrieval, estimation and registration.
    pub(crate) locate: LocateTimes,
}
