//! `bev`: a BEV image from a KITTI .bin, a .pcd, or the first full revolution of a capture.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;

use crate::bev::{BevParams, BevProjector, Preset};
use crate::config::BevConfig;
use crate::scan::{fill_from_sensor, kitti_bin, pcd, PointCloud};
use crate::sensor::{Capture, PayloadSource};

use super::capture::CaptureArgs;

/// Arguments of `bev`.
#[derive(Args)]
pub(crate) struct BevArgs {
    /// .bin (KITTI), .pcd, or a capture (pcap, pcapng, raw payloads).
    input: PathBuf,
    /// Output PNG.
    #[arg(short, long)]
    output: PathBuf,
    #[command(flatten)]
    projection: ProjectionArgs,
    #[command(flatten)]
    decode: CaptureArgs,
}

/// How point clouds become BEV images (the config's `[bev]` section on the command line).
#[derive(Args, Clone)]
pub(crate) struct ProjectionArgs {
    /// Projection preset: above-ground, kitti-published or published-facts (default: above-ground). With --bev-dir it states
    /// the projection the images were made with.
    #[arg(long)]
    preset: Option<Preset>,
    /// Projection parameters (TOML, the fields of BevParams); overrides --preset.
    #[arg(long)]
    params: Option<PathBuf>,
}

impl ProjectionArgs {
    /// The parameters these options select.
    pub(crate) fn resolve(&self) -> anyhow::Result<BevParams> {
        let params = self.params.as_deref().map(read_params).transpose()?;
        Ok(BevConfig { preset: self.preset.unwrap_or_default(), params }.resolve()?)
    }

    /// The parameters, when any option was given.
    pub(crate) fn stated(&self) -> anyhow::Result<Option<BevParams>> {
        if self.preset.is_none() && self.params.is_none() {
            return Ok(None);
        }
        self.resolve().map(Some)
    }
}

/// Most points of one cloud file.
pub(crate) const MAX_POINTS: usize = 4_000_000;

fn load_cloud(args: &BevArgs, cloud: &mut PointCloud) -> anyhow::Result<()> {
    let ext = args.input.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("bin") => {
            kitti_bin::read(&args.input, cloud)?;
        }
        Some("pcd") => {
            pcd::read(&args.input, cloud)?;
        }
        _ => {
            let mut assembler = args.decode.assembler()?;
            let mut capture = Capture::open(&args.input, args.decode.port)?;
            while let Some(received) = capture.next_payload()? {
                if let Some(scan) = assembler.push(received.payload) {
                    fill_from_sensor(scan.points, cloud);
                    return Ok(());
                }
            }
            let scan = assembler.flush().context("the capture holds no full revolution")?;
            fill_from_sensor(scan.points, cloud);
        }
    }
    Ok(())
}

/// Projection parameters from a TOML file.
fn read_params(path: &Path) -> anyhow::Result<BevParams> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("{}", path.display()))
}

/// Run `bev`.
pub(crate) fn run(args: &BevArgs) -> anyhow::Result<()> {
    let params = args.projection.resolve()?;
    let mut cloud = PointCloud::with_capacity(MAX_POINTS);
    load_cloud(args, &mut cloud)?;
    let mut projector = BevProjector::new(params, cloud.len())?;
    let stats = projector.project(cloud.points());
    projector.image().write_png(&args.output)?;
    println!(
        "{}: {} points, {} cropped, {} ground, {} voxels, {} outside; wrote {}",
        args.input.display(),
        stats.input,
        stats.cropped,
        stats.ground,
        stats.voxels,
        stats.outside,
        args.output.display()
    );
    Ok(())
}
