//! The frames a map or an evaluation is made of: BEV PNGs, KITTI .bin scans or a capture's
//! revolutions, described by the model (through the descriptor cache).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use crate::bev::{BevImage, BevParams};
use crate::dataset::FrameRange;
use crate::eval::{describe_images, describe_paths, Described};
use crate::localizer::{Localizer, ScanData, ScanShape, Setup};
use crate::scan::{PacketScans, PointCloud, PointFolder, ScanSource};
use crate::sensor::Capture;

use super::bev::{ProjectionArgs, MAX_POINTS};
use super::capture::CaptureArgs;
use super::drive::FRAME_S;
use super::eval_bev::open_cache;

/// One of the three inputs and how to turn point clouds into BEV images.
#[derive(Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["bev_dir", "bin_dir", "pcd_dir", "pcap"])))]
pub(crate) struct InputArgs {
    /// Folder of BEV PNGs (sorted by name = frame order).
    #[arg(long)]
    bev_dir: Option<PathBuf>,
    /// Folder of KITTI .bin scans (sorted by name = frame order).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Folder of PCD scans (sorted by name = frame order).
    #[arg(long)]
    pcd_dir: Option<PathBuf>,
    /// A capture (pcap, pcapng or raw payloads): one frame per revolution. Given again, the next
    /// drive: its frames follow the previous one's, and its track starts anew (docs/map.md,
    /// "Extending a map with a second drive").
    #[arg(long)]
    pcap: Vec<PathBuf>,
    #[command(flatten)]
    projection: ProjectionArgs,
    #[command(flatten)]
    decode: CaptureArgs,
}

/// Described frames of an input.
pub(crate) struct Frames {
    /// The frames used (indices into the input and its poses).
    pub(crate) indices: Vec<usize>,
    /// Their descriptors.
    pub(crate) described: Described,
    /// Their BEV images, in the same order.
    pub(crate) images: Vec<BevImage>,
    /// The projection of the BEV images (`None`: images of unstated projection).
    pub(crate) projection: Option<BevParams>,
    /// The input, as a command-line fragment.
    pub(crate) source: String,
    /// Their times (s), as [`Images::times_s`].
    pub(crate) times_s: Vec<f64>,
    /// Where each drive begins, as [`Images::drive_starts`].
    pub(crate) drive_starts: Vec<usize>,
}

/// PNG files of a folder, sorted by name.
pub(crate) fn sorted_pngs(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")))
        .collect();
    paths.sort();
    Ok(paths)
}

/// Every scan of `source` through the localizer's projection, and each scan's stamp (s).
fn project_all(
    source: &mut dyn ScanSource,
    localizer: &mut Localizer,
    max_points: usize,
) -> anyhow::Result<(Vec<BevImage>, Vec<f64>)> {
    let mut cloud = PointCloud::with_capacity(max_points);
    let (mut images, mut stamps) = (Vec::new(), Vec::new());
    while let Some(info) = source.next_scan(&mut cloud)? {
        anyhow::ensure!(info.dropped_points == 0, "scan {} has more than {max_points} points", info.index);
        let image = localizer
            .image(ScanData::Points(cloud.points()))
            .map_err(|e| anyhow::anyhow!("scan {}: {e:?}", info.index))?;
        images.push(image.clone());
        stamps.push(info.timestamp.as_secs_f64());
    }
    Ok((images, stamps))
}

/// The middle of each revolution of a capture: its scan's stamp (the capture time of its last
/// payload) less half the median interval between stamps.
fn revolution_middles(stamps: &[f64]) -> Vec<f64> {
    let mut intervals: Vec<f64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    intervals.sort_by(f64::total_cmp);
    let half = intervals.get(intervals.len() / 2).map_or(0.0, |d| d / 2.0);
    stamps.iter().map(|t| t - half).collect()
}

impl InputArgs {
    /// The projection of the input's BEV images: the one given (default: the default preset) for
    /// point clouds; for `--bev-dir` the one stated with `--preset`/`--params`, else `None`.
    pub(crate) fn projection(&self) -> anyhow::Result<Option<BevParams>> {
        if self.bev_dir.is_some() {
            self.projection.stated()
        } else {
            self.projection.resolve().map(Some)
        }
    }

    /// The shape of the input's scans: recorded frames, every one used; a capture's revolutions
    /// are cut at the sensor's `cut_deg`; a folder of BEV images has no points.
    pub(crate) fn scan_shape(&self) -> anyhow::Result<ScanShape> {
        if self.bev_dir.is_some() {
            return Ok(ScanShape::images());
        }
        if !self.pcap.is_empty() {
            let sensor = self.decode.sensor_config()?;
            return Ok(ScanShape { min_points: 0, ..ScanShape::of_sensor(&sensor) });
        }
        Ok(ScanShape::recorded(MAX_POINTS))
    }

    /// The BEV images of every `step`-th frame of `frames` (default all) of the input, which must
    /// have `poses` frames when poses are given: their indices, the images (point clouds projected by `localizer`), their
    /// paths for a folder of PNGs, and the input as a command-line fragment.
    pub(crate) fn images(
        &self,
        localizer: &mut Localizer,
        frames: Option<FrameRange>,
        step: usize,
        poses: Option<usize>,
    ) -> anyhow::Result<Images> {
        anyhow::ensure!(step > 0, "the frame step must be at least 1");
        let select = |count: usize| -> anyhow::Result<Vec<usize>> {
            if let Some(poses) = poses {
                anyhow::ensure!(count == poses, "{count} frames but {poses} poses");
            }
            let range = frames.unwrap_or(FrameRange { start: 0, end: count });
            anyhow::ensure!(range.end <= count, "frames {}..{} requested, {count} available", range.start, range.end);
            Ok(range.iter().step_by(step).collect())
        };
        if let Some(dir) = &self.bev_dir {
            let all = sorted_pngs(dir)?;
            let indices = select(all.len())?;
            let paths: Vec<PathBuf> = indices.iter().map(|&i| all[i].clone()).collect();
            let images = paths.iter().map(|p| BevImage::read_png(p)).collect::<Result<_, _>>()?;
            let source = format!("--bev-dir {}", dir.display());
            let times_s = indices.iter().map(|&i| i as f64 * FRAME_S).collect();
            return Ok(Images { indices, images, paths: Some(paths), source, times_s, drive_starts: vec![0] });
        }
        let max_points = self.scan_shape()?.max_points;
        let (drives, source) = self.scans()?.context("one of --bev-dir, --bin-dir, --pcd-dir, --pcap is required")?;
        let (mut all, mut times, mut firsts) = (Vec::new(), Vec::new(), Vec::new());
        for mut scans in drives {
            let (images, stamps) = project_all(scans.as_mut(), localizer, max_points)?;
            firsts.push(all.len());
            if self.pcap.is_empty() {
                times.extend((0..images.len()).map(|i| i as f64 * FRAME_S));
            } else {
                times.extend(revolution_middles(&stamps));
            }
            all.extend(images);
        }
        let indices = select(all.len())?;
        let images = indices.iter().map(|&i| all[i].clone()).collect();
        let times_s = indices.iter().map(|&i| times[i]).collect();
        let drive_starts = drive_starts(&indices, &firsts);
        Ok(Images { indices, images, paths: None, source, times_s, drive_starts })
    }

    /// The input's point clouds in frame order, a source per drive, and the input as a
    /// command-line fragment (`None` for BEV PNGs).
    fn scans(&self) -> anyhow::Result<Option<(Drives, String)>> {
        let source: (Drives, String) = if let Some(dir) = &self.bin_dir {
            (vec![Box::new(PointFolder::open(dir)?)], format!("--bin-dir {}", dir.display()))
        } else if let Some(dir) = &self.pcd_dir {
            (vec![Box::new(PointFolder::open_pcd(dir)?)], format!("--pcd-dir {}", dir.display()))
        } else if !self.pcap.is_empty() {
            let mut drives: Vec<Box<dyn ScanSource>> = Vec::new();
            for path in &self.pcap {
                let capture = Capture::open(path, self.decode.port)?;
                drives.push(Box::new(PacketScans::new(capture, self.decode.assembler()?)));
            }
            let names: Vec<String> = self.pcap.iter().map(|p| format!("--pcap {}", p.display())).collect();
            (drives, names.join(" "))
        } else {
            return Ok(None);
        };
        Ok(Some(source))
    }

    /// The point clouds of the input's frames, read again in order (`None` for BEV PNGs).
    pub(crate) fn clouds(&self) -> anyhow::Result<Option<FrameClouds>> {
        let max_points = self.scan_shape()?.max_points;
        Ok(self.scans()?.map(|(drives, _)| FrameClouds {
            drives: drives.into(),
            cloud: PointCloud::with_capacity(max_points),
            next: 0,
        }))
    }

    /// Describe every `step`-th frame of `frames` (default all) of the input, which must have
    /// `poses` frames when poses are given, with the setup's model through the descriptor cache.
    pub(crate) fn describe(
        &self,
        setup: &Setup,
        cache_dir: &Path,
        frames: Option<FrameRange>,
        step: usize,
        poses: Option<usize>,
        progress: impl FnMut(usize, usize),
    ) -> anyhow::Result<Frames> {
        let mut localizer = setup.localizer()?;
        let Images { indices, images, paths, source, times_s, drive_starts } =
            self.images(&mut localizer, frames, step, poses)?;
        let model = &setup.sections().model;
        let spec = setup.spec();
        let mut cache = open_cache(cache_dir, &model.path, spec.descriptor_dim)?;
        let described = match &paths {
            Some(paths) => describe_paths(&model.path, &spec, paths, &mut cache, false, progress)?,
            None => describe_images(&model.path, &spec, &images, &mut cache, progress)?,
        };
        Ok(Frames { indices, described, images, projection: setup.bev().cloned(), source, times_s, drive_starts })
    }
}

/// The BEV images of an input's frames.
pub(crate) struct Images {
    /// The frames used (indices into the input and its poses).
    pub(crate) indices: Vec<usize>,
    /// Their BEV images.
    pub(crate) images: Vec<BevImage>,
    /// Their files, for a folder of PNGs.
    pub(crate) paths: Option<Vec<PathBuf>>,
    /// The input, as a command-line fragment.
    pub(crate) source: String,
    /// Their times (s): for a capture the middle of each revolution on the capture's clock (pcap
    /// record times: Unix seconds), for a folder the frame's index times the 10 Hz period.
    pub(crate) times_s: Vec<f64>,
    /// The position in `indices` where each drive's frames begin (`[0]` for one drive; a drive
    /// with no frame in the selection has none).
    pub(crate) drive_starts: Vec<usize>,
}

/// The point clouds of each drive of an input, in order.
type Drives = Vec<Box<dyn ScanSource>>;

/// The positions in `indices` (sorted frame numbers) of the first selected frame of each drive,
/// the drives beginning at frames `firsts`.
fn drive_starts(indices: &[usize], firsts: &[usize]) -> Vec<usize> {
    let mut starts: Vec<usize> = firsts.iter().map(|&f| indices.partition_point(|&i| i < f)).collect();
    starts.dedup();
    starts.retain(|&s| s < indices.len());
    if starts.first() != Some(&0) {
        starts.insert(0, 0);
    }
    starts
}

/// An input's point clouds, read in frame order, drive after drive.
pub(crate) struct FrameClouds {
    drives: std::collections::VecDeque<Box<dyn ScanSource>>,
    cloud: PointCloud,
    next: usize,
}

/// The points of frame `index` when the input has points (`clouds`), else `None`.
pub(crate) fn frame_points(
    clouds: &mut Option<FrameClouds>,
    index: usize,
) -> anyhow::Result<Option<&[crate::scan::Point]>> {
    clouds.as_mut().map(|c| c.get(index)).transpose()
}

impl FrameClouds {
    /// The points of frame `index` (frames are asked for in increasing order).
    pub(crate) fn get(&mut self, index: usize) -> anyhow::Result<&[crate::scan::Point]> {
        anyhow::ensure!(index + 1 >= self.next, "frame {index} asked for after frame {}", self.next - 1);
        while self.next <= index {
            let drive = self.drives.front_mut().with_context(|| format!("no frame {index}"))?;
            let Some(info) = drive.next_scan(&mut self.cloud)? else {
                self.drives.pop_front();
                continue;
            };
            anyhow::ensure!(info.dropped_points == 0, "scan {} has more points than the buffer", info.index);
            self.next += 1;
        }
        Ok(self.cloud.points())
    }
}
