//! The frames a map or an evaluation is made of: BEV PNGs, KITTI .bin scans or a capture's
//! revolutions, described by the model (through the descriptor cache).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use bevplace_edge::bev::{BevImage, BevParams};
use bevplace_edge::dataset::FrameRange;
use bevplace_edge::eval::{describe_images, describe_paths, Described};
use bevplace_edge::scan::{KittiBinFolder, PacketScans, PointCloud, ScanSource};
use bevplace_edge::scan_path::BevStage;
use bevplace_edge::sensor::Capture;

use super::bev::{ProjectionArgs, MAX_POINTS};
use super::capture::CaptureArgs;
use super::eval_bev::open_cache;
use super::ModelArgs;

/// One of the three inputs and how to turn point clouds into BEV images.
#[derive(Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["bev_dir", "bin_dir", "pcap"])))]
pub struct InputArgs {
    /// Folder of BEV PNGs (sorted by name = frame order).
    #[arg(long)]
    bev_dir: Option<PathBuf>,
    /// Folder of KITTI .bin scans (sorted by name = frame order).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// A capture (pcap, pcapng or raw payloads): one frame per revolution.
    #[arg(long)]
    pcap: Option<PathBuf>,
    #[command(flatten)]
    projection: ProjectionArgs,
    #[command(flatten)]
    decode: CaptureArgs,
}

/// Described frames of an input.
pub struct Frames {
    /// The frames used (indices into the input and its poses).
    pub indices: Vec<usize>,
    /// Their descriptors.
    pub described: Described,
    /// Their BEV images, in the same order.
    pub images: Vec<BevImage>,
    /// The projection of the BEV images (`None`: images of unstated projection).
    pub projection: Option<BevParams>,
    /// The input, as a command-line fragment.
    pub source: String,
}

/// PNG files of a folder, sorted by name.
pub fn sorted_pngs(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")))
        .collect();
    paths.sort();
    Ok(paths)
}

fn project_all(source: &mut dyn ScanSource, params: &BevParams, max_points: usize) -> anyhow::Result<Vec<BevImage>> {
    let mut cloud = PointCloud::with_capacity(max_points);
    let mut bev = BevStage::new(params.clone(), max_points, 0)?;
    let mut images = Vec::new();
    while let Some(info) = source.next_scan(&mut cloud)? {
        anyhow::ensure!(info.dropped_points == 0, "scan {} has more than {max_points} points", info.index);
        let image = bev.project(cloud.points()).map_err(|e| anyhow::anyhow!("scan {}: {e:?}", info.index))?;
        images.push(image.clone());
    }
    Ok(images)
}

impl InputArgs {
    /// The projection of the input's BEV images: the one given (default: the default preset) for
    /// point clouds; for `--bev-dir` the one stated with `--preset`/`--params`, else `None`.
    pub fn projection(&self) -> anyhow::Result<Option<BevParams>> {
        if self.bev_dir.is_some() {
            self.projection.stated()
        } else {
            self.projection.resolve().map(Some)
        }
    }

    /// The BEV images of `frames` (default all) of the input, which must have `poses` frames, without
    /// descriptors: their indices, the images and their projection (`--bev-dir` needs `--preset` or
    /// `--params`).
    pub fn images(
        &self,
        frames: Option<FrameRange>,
        poses: usize,
    ) -> anyhow::Result<(Vec<usize>, Vec<BevImage>, BevParams)> {
        let select = |count: usize| -> anyhow::Result<Vec<usize>> {
            anyhow::ensure!(count == poses, "{count} frames but {poses} poses");
            let range = frames.unwrap_or(FrameRange { start: 0, end: count });
            anyhow::ensure!(range.end <= count, "frames {}..{} requested, {count} available", range.start, range.end);
            Ok(range.iter().collect())
        };
        if let Some(dir) = &self.bev_dir {
            let params = self.projection()?.context("--bev-dir needs --preset or --params (the images' projection)")?;
            let paths = sorted_pngs(dir)?;
            let indices = select(paths.len())?;
            let images = indices.iter().map(|&i| BevImage::read_png(&paths[i])).collect::<Result<_, _>>()?;
            return Ok((indices, images, params));
        }
        let params = self.projection.resolve()?;
        let images = if let Some(dir) = &self.bin_dir {
            project_all(&mut KittiBinFolder::open(dir)?, &params, MAX_POINTS)?
        } else {
            let path = self.pcap.as_ref().context("one of --bev-dir, --bin-dir, --pcap is required")?;
            let max_points = self.decode.sensor_config()?.max_points();
            project_all(
                &mut PacketScans::new(Capture::open(path, self.decode.port)?, self.decode.assembler()?),
                &params,
                max_points,
            )?
        };
        let indices = select(images.len())?;
        let images = indices.iter().map(|&i| images[i].clone()).collect();
        Ok((indices, images, params))
    }

    /// Describe every `step`-th frame of `frames` (default all) of the input, which must have
    /// `poses` frames.
    pub fn describe(
        &self,
        model: &ModelArgs,
        cache_dir: &Path,
        frames: Option<FrameRange>,
        step: usize,
        poses: usize,
        progress: impl FnMut(usize, usize),
    ) -> anyhow::Result<Frames> {
        anyhow::ensure!(step > 0, "the frame step must be at least 1");
        let spec = model.spec();
        let mut cache = open_cache(cache_dir, &model.model, spec.descriptor_dim)?;
        let select = |count: usize| -> anyhow::Result<Vec<usize>> {
            anyhow::ensure!(count == poses, "{count} frames but {poses} poses");
            let range = frames.unwrap_or(FrameRange { start: 0, end: count });
            anyhow::ensure!(range.end <= count, "frames {}..{} requested, {count} available", range.start, range.end);
            Ok(range.iter().step_by(step).collect())
        };
        if let Some(dir) = &self.bev_dir {
            let images = sorted_pngs(dir)?;
            let indices = select(images.len())?;
            let chosen: Vec<PathBuf> = indices.iter().map(|&i| images[i].clone()).collect();
            let described = describe_paths(&model.model, &spec, &chosen, &mut cache, false, progress)?;
            let projection = self.projection()?;
            let images = chosen.iter().map(|p| BevImage::read_png(p)).collect::<Result<_, _>>()?;
            let source = format!("--bev-dir {}", dir.display());
            return Ok(Frames { indices, described, images, projection, source });
        }
        let params = self.projection.resolve()?;
        let (images, source) = if let Some(dir) = &self.bin_dir {
            (project_all(&mut KittiBinFolder::open(dir)?, &params, MAX_POINTS)?, format!("--bin-dir {}", dir.display()))
        } else {
            let path = self.pcap.as_ref().context("one of --bev-dir, --bin-dir, --pcap is required")?;
            let sensor = self.decode.sensor_config()?;
            let max_points = sensor.max_points();
            let mut scans = PacketScans::new(Capture::open(path, self.decode.port)?, self.decode.assembler()?);
            (project_all(&mut scans, &params, max_points)?, format!("--pcap {}", path.display()))
        };
        let indices = select(images.len())?;
        let chosen: Vec<BevImage> = indices.iter().map(|&i| images[i].clone()).collect();
        let described = describe_images(&model.model, &spec, &chosen, &mut cache, progress)?;
        Ok(Frames { indices, described, images: chosen, projection: Some(params), source })
    }
}
