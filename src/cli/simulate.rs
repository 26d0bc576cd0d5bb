//! `simulate`: a deterministic simulated Velodyne capture (pcap) and its ground-truth poses.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;

use crate::sensor::calibration::Calibration;
use crate::sensor::model::SensorModel;
use crate::sim::{SimConfig, Simulation};

/// Arguments of `simulate`.
#[derive(Args)]
pub(crate) struct SimulateArgs {
    /// Sensor model: VLP-16, VLP-16-HiRes, VLP-32C, HDL-32E (HDL-64E-S2/S3, VLS-128 need --calibration).
    #[arg(long, default_value = "VLP-16")]
    sensor: String,
    /// Seed of the town and of all noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Revolutions (10 Hz) to simulate; default: the whole drive (about 1210).
    #[arg(long)]
    frames: Option<usize>,
    /// First revolution written (the poses stay in the whole drive's frame).
    #[arg(long, default_value_t = 0)]
    start_frame: usize,
    /// Output capture (pcap).
    #[arg(short, long)]
    output: PathBuf,
    /// Output ground-truth poses (KITTI pose.txt layout).
    #[arg(long)]
    poses: PathBuf,
    /// Calibration file (ROS YAML or db.xml) instead of the model's built-in angles.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Rolling hills of this amplitude (m, 150 m wavelength) on the ground; the car pitches and
    /// rolls with them (0: a plane, the car level).
    #[arg(long, default_value_t = 0.0)]
    hills: f64,
    /// Height of the sensor above the ground (m, 0.2 to 50): a rover's 0.5, KITTI's car 1.73, a mast
    /// or a low drone higher.
    #[arg(long, default_value_t = 1.73)]
    mount_height: f64,
}

/// Run `simulate`.
pub(crate) fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    let model = SensorModel::from_name(&args.sensor).with_context(|| format!("unknown sensor `{}`", args.sensor))?;
    let mut config = SimConfig::new(model, args.seed, &args.output);
    config.frames = args.frames;
    config.start_frame = args.start_frame;
    config.town.hill_m = args.hills;
    if !(0.2..=50.0).contains(&args.mount_height) {
        anyhow::bail!("--mount-height {} m: must be 0.2 to 50", args.mount_height);
    }
    config.route.mount_height_m = args.mount_height;
    if let Some(path) = &args.calibration {
        config.calibration = Some(Calibration::from_file(path).with_context(|| path.display().to_string())?);
    }
    let start = Instant::now();
    for path in [&args.output, &args.poses] {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
        }
    }
    let summary = Simulation::new(&config)?.write(&args.output, &args.poses)?;
    println!(
        "{}: {} frames, {} packets, {} points, {:.1} MB in {:.1} s",
        model.name(),
        summary.frames,
        summary.packets,
        summary.points,
        summary.pcap_bytes as f64 / 1e6,
        start.elapsed().as_secs_f64()
    );
    println!("wrote {} and {}", summary.pcap_path.display(), summary.poses_path.display());
    Ok(())
}
