//! The odometry over a whole drive: every frame through the localizer's tracker, in order, on a
//! 10 Hz clock (`track-eval --odometry-only`, `map build` without poses).

use std::time::Instant;

use anyhow::Context;

use crate::bev::BevImage;
use crate::localizer::{Localizer, Tracked};
use crate::track::lidar::PointStats;
use crate::track::TrackInput;

use super::input::{frame_points, FrameClouds};

/// Frame period of the replay (KITTI records at 10 Hz).
pub(crate) const FRAME_S: f64 = 0.1;

/// One frame of a tracked drive.
pub(crate) struct DriveStep {
    pub(crate) tracked: Tracked,
    /// Its tracking time (ms).
    pub(crate) ms: f64,
    /// The point registration's work, in iterations over the registered set (`None`: tracked on
    /// the image).
    pub(crate) iterations: Option<f64>,
}

/// Track frames `indices` of the input (their `images`, and their points from `clouds` when the
/// input has points) with `localizer`'s tracker, a step per frame; the track starts anew at each
/// of `drive_starts` (positions in `indices`). `progress(done)` is called after each frame.
pub(crate) fn track_drive(
    localizer: &mut Localizer,
    clouds: &mut Option<FrameClouds>,
    indices: &[usize],
    images: &[BevImage],
    drive_starts: &[usize],
    mut progress: impl FnMut(usize),
) -> anyhow::Result<Vec<DriveStep>> {
    let mut out = Vec::with_capacity(indices.len());
    for (k, (&frame, image)) in indices.iter().zip(images).enumerate() {
        if k > 0 && drive_starts.contains(&k) {
            localizer.break_track();
        }
        let t = Instant::now();
        let input = TrackInput { image, points: frame_points(clouds, frame)? };
        let tracked = localizer.track(k as u64, k as f64 * FRAME_S, input).context("tracking is on")?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        out.push(DriveStep { tracked, ms, iterations: point_iterations(localizer, clouds) });
        progress(k + 1);
    }
    Ok(out)
}

/// The point odometry's state, when the drive is tracked on points.
pub(crate) fn point_stats(localizer: &Localizer, clouds: &Option<FrameClouds>) -> Option<PointStats> {
    clouds.as_ref()?;
    localizer.tracking()?.point_stats()
}

/// The last scan's point registration work, when the drive is tracked on points.
pub(crate) fn point_iterations(localizer: &Localizer, clouds: &Option<FrameClouds>) -> Option<f64> {
    point_stats(localizer, clouds).map(|p| p.iterations)
}
