//! The odometry over a whole drive: every frame through the localizer's tracker, in order, on a
//! 10 Hz clock (`track-eval --odometry-only`, `map build` without poses).

use std::time::Instant;

use anyhow::Context;

use crate::bev::BevImage;
use crate::localizer::{Localizer, Tracked};
use crate::track::TrackInput;

use super::input::{frame_points, FrameClouds};

/// Frame period of the replay (KITTI records at 10 Hz).
pub(crate) const FRAME_S: f64 = 0.1;

/// Track frames `indices` of the input (their `images`, and their points from `clouds` when the
/// input has points) with `localizer`'s tracker: each frame's result and its tracking time (ms).
/// `progress(done)` is called after each frame.
pub(crate) fn track_drive(
    localizer: &mut Localizer,
    clouds: &mut Option<FrameClouds>,
    indices: &[usize],
    images: &[BevImage],
    mut progress: impl FnMut(usize),
) -> anyhow::Result<Vec<(Tracked, f64)>> {
    let mut out = Vec::with_capacity(indices.len());
    for (k, (&frame, image)) in indices.iter().zip(images).enumerate() {
        let t = Instant::now();
        let input = TrackInput { image, points: frame_points(clouds, frame)? };
        let tracked = localizer.track(k as u64, k as f64 * FRAME_S, input).context("tracking is on")?;
        out.push((tracked, t.elapsed().as_secs_f64() * 1e3));
        progress(k + 1);
    }
    Ok(out)
}
