//! Deterministic simulated Velodyne captures, for tests and demos.
//!
//! A seed makes a town ([`world`]), a drive through it that revisits places ([`route`]), and a
//! spinning sensor on the car ([`lidar`]) whose returns are laid out as real data packets
//! ([`encode`]) and written to a pcap with Ethernet/IPv4/UDP headers ([`pcap_out`]), next to the
//! ground-truth poses in KITTI `pose.txt` form. Same seed and settings: the same bytes.
//! The randomness is the crate's own ([`crate::rng`]), one stream per packet, so any packet can be
//! made without making the ones before it.
//!
//! Time: the drive starts at [`SimConfig::start_unix_us`]; packet `n`'s timestamp is
//! `round(n * packet period)` microseconds later (the packet field holds it modulo the hour);
//! its pcap record is stamped one packet period after that (when the sensor sends it). The
//! head passes encoder azimuth 0 at the start and every revolution after, so frame `k` is the
//! revolution from `k / rotation_hz` to `(k + 1) / rotation_hz` and line `k` of the poses
//! file is the sensor pose in the middle of it, relative to line 0's pose.
//!
//! Entry point: [`simulate`] with a [`SimConfig`] (what `bevplace-edge simulate --sensor MODEL
//! --seed N --frames N --out OUT` runs): writes `OUT.pcap` and `OUT_POSES.txt`.

pub(crate) mod encode;
pub(crate) mod lidar;
pub mod pcap_out;
pub(crate) mod route;
pub(crate) mod world;

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::sensor::calibration::{Calibration, CalibrationError};
use crate::sensor::model::SensorModel;
use crate::sensor::packet::{DATA_PACKET_LEN, MICROS_PER_HOUR};

pub(crate) use lidar::{Lidar, LidarConfig, LidarError, SimReturn};
pub(crate) use route::{Pose, Route, RouteConfig};
pub(crate) use world::{TownConfig, World};

use crate::rng::Rng;
use pcap_out::PcapOut;

/// 2024-01-01T00:59:30Z: the default start, 30 s before an hour boundary so that the packet
/// timestamps (microseconds past the hour) wrap during a default drive.
pub(crate) const DEFAULT_START_UNIX_US: u64 = (1_704_067_200 + 3_570) * 1_000_000;

/// Why a simulation could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The model has no built-in angles and no calibration was given, or it is invalid.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// The sensor settings do not fit.
    #[error(transparent)]
    Lidar(#[from] LidarError),
    /// An output file could not be created.
    #[error("cannot create {}: {source}", path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Writing an output file failed.
    #[error("cannot write {}: {error}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why (pcap_file's I/O errors unwrapped: it labels them "Error reading bytes").
        error: std::io::Error,
    },
    /// A setting is out of range.
    #[error("invalid simulation setting: {0}")]
    Config(&'static str),
}

/// The error of a failed write to `path`.
fn write(path: &Path) -> impl Fn(std::io::Error) -> SimError + '_ {
    move |error| SimError::Write { path: path.into(), error }
}

/// Everything a simulation depends on.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Sensor model (`--sensor`).
    pub(crate) model: SensorModel,
    /// Seed of the town and of all noise (`--seed`).
    pub seed: u64,
    /// Revolutions to simulate (`--frames`); `None`: the whole drive (about 1210 at the defaults).
    pub frames: Option<usize>,
    /// First revolution written (frames before it are skipped; poses stay in the drive's frame).
    pub(crate) start_frame: usize,
    /// Output prefix (`--out`): writes `OUT.pcap` and `OUT_POSES.txt`.
    pub out: PathBuf,
    /// Calibration; `None`: the model's built-in angles (VLP-16, Puck Hi-Res, VLP-32C, HDL-32E).
    /// HDL-64E and VLS-128 need the unit's file.
    pub calibration: Option<Calibration>,
    /// Town sizes.
    pub(crate) town: TownConfig,
    /// The drive.
    pub(crate) route: RouteConfig,
    /// Sensor noise, range and rotation rate.
    pub(crate) lidar: LidarConfig,
    /// Start of the drive, microseconds since the Unix epoch.
    pub start_unix_us: u64,
}

impl SimConfig {
    /// Defaults for everything but the model, seed and output prefix.
    pub fn new(model: SensorModel, seed: u64, out: impl Into<PathBuf>) -> SimConfig {
        SimConfig {
            model,
            seed,
            frames: None,
            start_frame: 0,
            out: out.into(),
            calibration: None,
            town: TownConfig::default(),
            route: RouteConfig::default(),
            lidar: LidarConfig::default(),
            start_unix_us: DEFAULT_START_UNIX_US,
        }
    }
}

/// `OUT.pcap` and `OUT_POSES.txt` for the prefix `out`.
pub fn output_paths(out: &Path) -> (PathBuf, PathBuf) {
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    (out.with_file_name(format!("{name}.pcap")), out.with_file_name(format!("{name}_POSES.txt")))
}

/// One simulated data packet.
#[derive(Debug, Clone)]
pub struct SimPacket {
    /// Packet index from the start.
    pub index: u64,
    /// Sensor time of the packet, microseconds after the start of the drive.
    pub time_us: u64,
    /// Capture time of its pcap record, since the Unix epoch.
    pub(crate) capture_time: Duration,
    /// The 1206-byte payload.
    pub payload: [u8; DATA_PACKET_LEN],
    /// The returns it carries, in block and channel order, with their ground truth.
    pub returns: Vec<SimReturn>,
}

/// What [`simulate`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSummary {
    /// The pcap file.
    pub pcap_path: PathBuf,
    /// The poses file.
    pub poses_path: PathBuf,
    /// Revolutions (lines of the poses file).
    pub(crate) frames: usize,
    /// Data packets written.
    pub packets: u64,
    /// Returns (points) in them.
    pub points: u64,
    /// Size of the pcap file in bytes.
    pub pcap_bytes: u64,
}

/// A town, a drive and a sensor, ready to make packets.
#[derive(Debug, Clone)]
pub struct Simulation {
    model: SensorModel,
    seed: u64,
    world: World,
    route: Route,
    lidar: Lidar,
    frames: usize,
    start_frame: usize,
    start_unix_us: u64,
}

impl Simulation {
    /// Builds the town, the drive and the sensor of `config`.
    pub fn new(config: &SimConfig) -> Result<Simulation, SimError> {
        let calibration = match &config.calibration {
            Some(c) => c.clone(),
            None => Calibration::builtin(config.model)?,
        };
        let lidar = Lidar::new(config.model, &calibration, config.lidar)?;
        let t = &config.town;
        if t.blocks_x < 3 || t.blocks_y < 2 || t.blocks_x * t.blocks_y > 400 {
            return Err(SimError::Config("the town needs 3..=400 blocks, at least 3 x 2"));
        }
        if !(t.block_m >= 20.0 && t.street_m >= 14.0 && t.cell_m >= 1.0) {
            return Err(SimError::Config("blocks of 20 m or more, streets of 14 m or more, grid cells of 1 m or more"));
        }
        if !((0.0..=20.0).contains(&t.hill_m) && t.hill_wavelength_m >= 30.0) {
            return Err(SimError::Config("hills of 0 to 20 m, 30 m or more apart"));
        }
        if !(config.route.speed_mps > 0.0 && config.route.speed_mps <= 50.0) {
            return Err(SimError::Config("speed must be in (0, 50] m/s"));
        }
        let world = World::generate(config.seed, config.town);
        let route = Route::new(world.config(), *world.ground(), config.route);
        let total = (route.duration_s() * config.lidar.rotation_hz).floor() as usize;
        let frames = config.frames.unwrap_or(total.saturating_sub(config.start_frame));
        if frames == 0 || frames > 1_000_000 {
            return Err(SimError::Config("frames must be in 1..=1000000"));
        }
        Ok(Simulation {
            model: config.model,
            seed: config.seed,
            world,
            route,
            lidar,
            frames,
            start_frame: config.start_frame,
            start_unix_us: config.start_unix_us,
        })
    }

    /// The sensor model.
    pub fn model(&self) -> SensorModel {
        self.model
    }

    /// The town.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The drive.
    pub fn route(&self) -> &Route {
        &self.route
    }

    /// The sensor.
    pub fn lidar(&self) -> &Lidar {
        &self.lidar
    }

    /// Revolutions simulated.
    pub(crate) fn frames(&self) -> usize {
        self.frames
    }

    /// Packets needed for all frames from the start frame: every revolution, then one packet into
    /// the next so a scan assembler sees the last one end.
    pub(crate) fn packet_count(&self) -> u64 {
        let span_us = self.frames as f64 * self.lidar.revolution_us();
        (span_us / self.lidar.packet_period_us()).ceil() as u64 + 1
    }

    /// Index of the first packet written: the one holding the start frame's first firing.
    pub(crate) fn first_packet(&self) -> u64 {
        (self.start_frame as f64 * self.lidar.revolution_us() / self.lidar.packet_period_us()).floor() as u64
    }

    /// Sensor time of packet `n`, microseconds after the start.
    pub(crate) fn packet_time_us(&self, n: u64) -> u64 {
        (n as f64 * self.lidar.packet_period_us()).round() as u64
    }

    /// Packet `n` (any `n`; its randomness depends only on the seed and `n`).
    pub fn packet(&self, n: u64) -> SimPacket {
        let time_us = self.packet_time_us(n);
        let abs_us = self.start_unix_us + time_us;
        let stamp = (abs_us % MICROS_PER_HOUR as u64) as u32;
        let mut rng = Rng::stream(self.seed, n.wrapping_add(1));
        let (content, returns) = self.lidar.packet(&self.world, &self.route, time_us as f64, stamp, &mut rng);
        let capture_us = abs_us + self.lidar.packet_period_us().round() as u64;
        SimPacket {
            index: n,
            time_us,
            capture_time: Duration::from_micros(capture_us),
            payload: encode::encode_packet(self.model, &content),
            returns,
        }
    }

    /// The ground-truth pose of each frame: the middle of its revolution.
    pub fn frame_poses(&self) -> Vec<Pose> {
        let rev_s = 1.0 / self.lidar.config().rotation_hz;
        (self.start_frame..self.start_frame + self.frames)
            .map(|k| self.route.pose_at((k as f64 + 0.5) * rev_s))
            .collect()
    }

    /// Writes all packets to `pcap` and the frame poses (KITTI form) to `poses`.
    pub(crate) fn write(&self, pcap: &Path, poses: &Path) -> Result<SimSummary, SimError> {
        let create = |path: &Path| File::create(path).map_err(|source| SimError::Create { path: path.into(), source });
        let pcap_write = |e: pcap_file::PcapError| match e {
            pcap_file::PcapError::IoError(error) => write(pcap)(error),
            other => write(pcap)(std::io::Error::other(other.to_string())),
        };
        let mut out = PcapOut::new(BufWriter::new(create(pcap)?)).map_err(pcap_write)?;
        let mut points = 0u64;
        let packets = self.packet_count();
        let first = self.first_packet();
        for n in first..first + packets {
            let p = self.packet(n);
            points += p.returns.len() as u64;
            out.write_datagram(p.capture_time, &p.payload).map_err(pcap_write)?;
        }
        out.finish().map_err(pcap_write)?;
        let mut w = BufWriter::new(create(poses)?);
        let frame0 = self.route.pose_at(0.5 / self.lidar.config().rotation_hz);
        Route::write_kitti(&self.frame_poses(), &frame0, &mut w).and_then(|()| w.flush()).map_err(write(poses))?;
        Ok(SimSummary {
            pcap_path: pcap.to_path_buf(),
            poses_path: poses.to_path_buf(),
            frames: self.frames,
            packets,
            points,
            pcap_bytes: std::fs::metadata(pcap).map_err(write(pcap))?.len(),
        })
    }
}

/// Simulates `config` and writes `OUT.pcap` and `OUT_POSES.txt` (see [`output_paths`]),
/// creating the folder they go in if needed.
pub fn simulate(config: &SimConfig) -> Result<SimSummary, SimError> {
    let sim = Simulation::new(config)?;
    let (pcap, poses) = output_paths(&config.out);
    if let Some(dir) = pcap.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| SimError::Create { path: dir.into(), source })?;
    }
    log::info!(
        "simulating {} frames of {} (seed {}): {} packets",
        sim.frames(),
        config.model.name(),
        config.seed,
        sim.packet_count()
    );
    sim.write(&pcap, &poses)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_and_config_checks() {
        let (a, b) = output_paths(Path::new("runs/town"));
        assert_eq!(a, PathBuf::from("runs/town.pcap"));
        assert_eq!(b, PathBuf::from("runs/town_POSES.txt"));
        assert!(Simulation::new(&SimConfig::new(SensorModel::Vls128, 1, "x")).is_err());
        let mut c = SimConfig::new(SensorModel::Vlp16, 1, "x");
        c.frames = Some(0);
        assert!(Simulation::new(&c).is_err());
        let sim = Simulation::new(&SimConfig::new(SensorModel::Vlp16, 1, "x")).unwrap();
        assert!(sim.frames() > 1000, "{}", sim.frames());
    }
}
