//! The scan path, composed once: sensor section -> assembler; points -> BEV image -> descriptor ->
//! match -> position fix. [`ScanPathSetup::load`] is the one place that builds its parts from a
//! configuration; [`ScanPath::step`] runs them in order on one thread (`bench --capture`), and `run`
//! runs the same stage units on threads of their own (src/live/pipeline.rs).

use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::bev::{BevImage, BevParams, BevProjector};
use crate::config::{BevConfig, Config, SensorConfig};
use crate::locate::{Fix, LocateTimes, Locator, LocatorError, NoFix};
use crate::map::{Map, MapError};
use crate::model::{Descriptor, DescriptorModel, ModelError, ModelPlan, ModelSpec};
use crate::scan::{Point, PointCloud};
use crate::sensor::{AssemblerConfig, Calibration, Decoder, DecoderConfig, ScanAssembler};

/// Why the scan path could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The sensor section cannot be decoded with (calibration, decoder settings).
    #[error("sensor: {0}")]
    Sensor(String),
    /// The projection is invalid or does not fit the model.
    #[error("bev: {0}")]
    Bev(String),
    /// The model could not be loaded.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The map could not be loaded or does not fit the model or projection.
    #[error(transparent)]
    Map(#[from] MapError),
    /// The registration settings cannot be used with the map.
    #[error(transparent)]
    Locator(#[from] LocatorError),
    /// The tracker settings cannot be used.
    #[error(transparent)]
    Track(#[from] crate::track::OdometryError),
}

/// The scan assembler a sensor section describes (the one place it is built): for the named
/// model, or taking the model from the stream when none is named.
pub fn assembler(sensor: &SensorConfig) -> Result<ScanAssembler, SetupError> {
    let calibration = match &sensor.calibration {
        Some(path) => {
            Some(Calibration::from_file(path).map_err(|e| SetupError::Sensor(format!("{}: {e}", path.display())))?)
        }
        None => None,
    };
    let config = DecoderConfig {
        min_range_m: sensor.min_range_m,
        max_range_m: sensor.max_range_m,
        dual_selection: sensor.return_mode.selection(),
        azimuth_window: sensor.azimuth_window(),
        interpolate_azimuth: true,
    };
    let base = match sensor.model {
        Some(model) => AssemblerConfig::for_model(model),
        None => AssemblerConfig::for_any_model(),
    };
    let assembly = AssemblerConfig {
        cut_azimuth_deg: sensor.cut_deg,
        min_coverage: sensor.min_coverage,
        refuse_model_mismatch: sensor.refuse_model_mismatch,
        ..base
    };
    let Some(model) = sensor.model else {
        return Ok(ScanAssembler::from_stream(calibration, config, assembly));
    };
    let calibration = match calibration {
        Some(c) => c,
        None => Calibration::builtin(model).map_err(|e| SetupError::Sensor(e.to_string()))?,
    };
    let decoder = Decoder::new(model, calibration, config).map_err(|e| SetupError::Sensor(e.to_string()))?;
    Ok(ScanAssembler::new(decoder, assembly))
}

/// Why a scan gave no position.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum NoFixReason {
    /// No data packet within the silence timeout.
    SensorSilence,
    /// The scan had too few points (how many it had).
    TooFewPoints(usize),
    /// The top-1 match is too far in feature space.
    NotRecognised(f64),
    /// Registration failed and the match is too far in feature space for a position without it.
    Unregistered(f64),
    /// Tracking: no registered global fix has corrected the current track yet (before the first,
    /// after a break of the odometry, or too far since the last).
    NotLocalised,
    /// Trilateration failed.
    Solver(crate::locate::SolveError),
    /// The model failed on the scan.
    Model(String),
}

/// No-fix outputs counted by reason (the run summary's breakdown of its no-fixes).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct NoFixCounts {
    /// [`NoFixReason::SensorSilence`].
    pub sensor_silence: u64,
    /// [`NoFixReason::TooFewPoints`].
    pub too_few_points: u64,
    /// [`NoFixReason::NotRecognised`].
    pub not_recognised: u64,
    /// [`NoFixReason::Unregistered`].
    pub unregistered: u64,
    /// [`NoFixReason::NotLocalised`].
    pub not_localised: u64,
    /// [`NoFixReason::Solver`].
    pub solver: u64,
    /// [`NoFixReason::Model`]: inference failed or gave no valid descriptor.
    pub model_error: u64,
}

impl NoFixCounts {
    /// Count one no-fix.
    pub fn record(&mut self, reason: &NoFixReason) {
        let count = match reason {
            NoFixReason::SensorSilence => &mut self.sensor_silence,
            NoFixReason::TooFewPoints(_) => &mut self.too_few_points,
            NoFixReason::NotRecognised(_) => &mut self.not_recognised,
            NoFixReason::Unregistered(_) => &mut self.unregistered,
            NoFixReason::NotLocalised => &mut self.not_localised,
            NoFixReason::Solver(_) => &mut self.solver,
            NoFixReason::Model(_) => &mut self.model_error,
        };
        *count += 1;
    }
}

impl From<NoFix> for NoFixReason {
    fn from(e: NoFix) -> Self {
        match e {
            NoFix::NotRecognised(d) => NoFixReason::NotRecognised(d),
            NoFix::Unregistered(d) => NoFixReason::Unregistered(d),
            NoFix::Solver(s) => NoFixReason::Solver(s),
            NoFix::WrongDescriptor { .. } => NoFixReason::Model(e.to_string()),
        }
    }
}

/// Stage 1: points -> BEV image.
pub struct BevStage {
    projector: BevProjector,
    min_points: usize,
}

impl BevStage {
    /// A projector for clouds of at most `max_points`; scans under `min_points` give no fix.
    pub fn new(params: BevParams, max_points: usize, min_points: usize) -> Result<Self, SetupError> {
        let projector = BevProjector::new(params, max_points).map_err(|e| SetupError::Bev(e.to_string()))?;
        Ok(BevStage { projector, min_points })
    }

    /// The projection parameters.
    pub fn params(&self) -> &BevParams {
        self.projector.params()
    }

    /// Project `points`; the image stays in the stage ([`BevStage::image`]).
    pub fn project(&mut self, points: &[Point]) -> Result<&BevImage, NoFixReason> {
        if points.len() < self.min_points {
            return Err(NoFixReason::TooFewPoints(points.len()));
        }
        self.projector.project(points);
        Ok(self.projector.image())
    }

    /// The last projected image.
    pub fn image(&self) -> &BevImage {
        self.projector.image()
    }
}

/// Stage 2: BEV image -> descriptor (one per inference worker, all on one plan).
pub struct DescribeStage {
    model: DescriptorModel,
}

impl DescribeStage {
    /// The descriptor of `image` into `out`; a failed inference or an output that is not a finite
    /// unit-norm descriptor is [`NoFixReason::Model`].
    pub fn describe(&mut self, image: &BevImage, out: &mut Descriptor) -> Result<(), NoFixReason> {
        self.model.describe_into(image, out).map_err(|e| NoFixReason::Model(e.to_string()))
    }
}

/// Stage 3: image and descriptor -> fix, against the map (retrieval, estimation, registration).
pub struct LocateStage {
    locator: Locator,
}

impl LocateStage {
    /// The fix of a scan; its parts are timed into `times`.
    pub fn locate(
        &mut self,
        image: &BevImage,
        descriptor: &Descriptor,
        times: &mut StageTimes,
    ) -> Result<Fix, NoFixReason> {
        self.locator.locate(image, descriptor.values(), &mut times.locate).map_err(NoFixReason::from)
    }
}

/// Time spent in each stage of one [`ScanPath::step`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Projection.
    pub bev: Duration,
    /// Inference.
    pub inference: Duration,
    /// Retrieval, estimation and registration.
    pub locate: LocateTimes,
}

/// The loaded model and map a configuration names, checked against each other and the projection.
pub struct ScanPathSetup {
    config: Config,
    bev: BevParams,
    plan: ModelPlan,
    map: Arc<Map>,
}

impl ScanPathSetup {
    /// Load the model (once, optimised), then the map, refusing a map made with another model or
    /// projection, or a projection whose image size the model does not take.
    pub fn load(config: &Config) -> Result<Self, SetupError> {
        let bev = resolve_bev(&config.bev)?;
        let spec = ModelSpec {
            input_height: config.model.input_height,
            input_width: config.model.input_width,
            descriptor_dim: config.model.descriptor_dim,
            threads: config.model.threads,
        };
        let side = bev.side();
        if side != spec.input_height || side != spec.input_width {
            return Err(SetupError::Bev(format!(
                "the BEV image is {side}x{side}, the model takes {}x{}",
                spec.input_height, spec.input_width
            )));
        }
        let plan = ModelPlan::load(&config.model.path, &spec)?;
        let map = Map::load(&config.map.path, Some(plan.sha256()))?;
        map.check_projection(&bev, &config.map.path.display().to_string())?;
        crate::memory::steady();
        Ok(ScanPathSetup { config: config.clone(), bev, plan, map: Arc::new(map) })
    }

    /// The configuration it was built from.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The loaded map.
    pub fn map(&self) -> &Arc<Map> {
        &self.map
    }

    /// The model's plan.
    pub fn plan(&self) -> &ModelPlan {
        &self.plan
    }

    /// The assembler of the configured sensor.
    pub fn assembler(&self) -> Result<ScanAssembler, SetupError> {
        assembler(&self.config.sensor)
    }

    /// Capacity of every point buffer.
    pub fn max_points(&self) -> usize {
        self.config.sensor.max_points()
    }

    /// A projection stage.
    pub fn bev_stage(&self) -> Result<BevStage, SetupError> {
        BevStage::new(self.bev.clone(), self.max_points(), self.config.sensor.min_points)
    }

    /// An inference stage with its own run state on the shared plan.
    pub fn describe_stage(&self) -> Result<DescribeStage, SetupError> {
        Ok(DescribeStage { model: self.plan.instance()? })
    }

    /// A matching, estimation and registration stage with its scratch sized for the map.
    pub fn locate_stage(&self) -> Result<LocateStage, SetupError> {
        let locator = Locator::new(
            self.map.clone(),
            &self.bev,
            self.config.estimate_params(&self.map),
            self.config.pose_params(&self.map),
        )?;
        Ok(LocateStage { locator })
    }

    /// The tracker of the `[track]` section for this projection.
    pub fn tracker(&self) -> Result<crate::track::Tracker, SetupError> {
        let geometry = crate::register::Geometry::from_bev_params(&self.bev);
        let t = &self.config.track;
        Ok(crate::track::Tracker::new(geometry, t.odometry_for_cut(self.config.sensor.cut_deg), t.fuse())?)
    }

    /// The whole path on one thread.
    pub fn scan_path(&self) -> Result<ScanPath, SetupError> {
        Ok(ScanPath {
            bev: self.bev_stage()?,
            describe: self.describe_stage()?,
            locate: self.locate_stage()?,
            descriptor: Descriptor::zeros(self.plan.spec().descriptor_dim),
        })
    }
}

/// A section's projection, checked.
pub fn resolve_bev(bev: &BevConfig) -> Result<BevParams, SetupError> {
    bev.resolve().map_err(|e| SetupError::Bev(e.to_string()))
}

/// The scan path's stages on one thread, with their buffers.
pub struct ScanPath {
    bev: BevStage,
    describe: DescribeStage,
    locate: LocateStage,
    descriptor: Descriptor,
}

impl ScanPath {
    /// One scan's points -> its fix (or why there is none), each stage timed into `times`.
    pub fn step(&mut self, cloud: &PointCloud, times: &mut StageTimes) -> Result<Fix, NoFixReason> {
        *times = StageTimes::default();
        let t = Instant::now();
        let image = self.bev.project(cloud.points());
        times.bev = t.elapsed();
        let image = image?;
        let t = Instant::now();
        let described = self.describe.describe(image, &mut self.descriptor);
        times.inference = t.elapsed();
        described?;
        self.locate.locate(self.bev.image(), &self.descriptor, times)
    }
}
