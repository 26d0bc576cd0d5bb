//! The localizer, composed once: points (or a BEV image) -> BEV image -> tracking, and when the
//! global path runs, descriptor -> match, registration -> global fix -> correction of the tracker.
//!
//! [`Setup`] is the one place the stages are built from the settings ([`Sections`]); every command
//! takes its stages from it. [`Localizer::step`] runs them in order on one thread (`bench --capture`,
//! `eval`, `track-eval`, `map build` use it or its stage functions); `run` takes the same stages onto
//! threads of its own ([`Setup::stages`], src/live/pipeline.rs) and feeds the global fixes back
//! through the same [`TrackStage::correct`].

mod stages;

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

pub(crate) use stages::{BevStage, DescribeStage, LocateStage, StageTimes, TrackStage, Tracked};

use crate::bev::{BevImage, BevParams, BevProjector};
use crate::config::{Config, MapConfig, ModelConfig, SensorConfig, TrackConfig};
use crate::fix::{Fix, NoFixReason};
use crate::locate::{EstimateParams, Locator, LocatorError, PoseParams};
use crate::map::{Map, MapError};
use crate::model::{model_sha256, Descriptor, ModelError, ModelPlan, ModelSpec};
use crate::register::Geometry;
use crate::scan::Point;
use crate::sensor::{AssemblerConfig, Calibration, Decoder, DecoderConfig, ScanAssembler};
use crate::track::{GlobalOutcome, TrackInput, Tracker};

/// Why the localizer could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The sensor section cannot be decoded with (calibration, decoder settings).
    #[error("sensor: {0}")]
    Sensor(String),
    /// The projection is invalid or does not fit the model.
    #[error("bev: {0}")]
    Bev(String),
    /// The model could not be loaded or read.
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
    /// The localizer was asked for a stage it was not set up with.
    #[error("{0}")]
    Missing(&'static str),
}

/// The identity of a model (ONNX file or split model folder) that maps and caches record: the one
/// function every command uses.
pub(crate) fn model_identity(path: &Path) -> Result<[u8; 32], SetupError> {
    model_sha256(path).map_err(|e| {
        SetupError::Model(ModelError::Load { path: path.to_path_buf(), reason: format!("cannot read: {e}") })
    })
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

/// What the localizer is made of: the configuration's sections it reads.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Sections {
    /// The projection (resolved from `[bev]` or stated with the input); `None`: the map's (images of
    /// unstated projection), or none at all for a localizer without a map that is given images.
    pub(crate) bev: Option<BevParams>,
    /// `[model]`.
    pub(crate) model: ModelConfig,
    /// `[map]`; `None` for a localizer without a map (`map build`: projection and description).
    pub(crate) map: Option<MapConfig>,
    /// `[track]`.
    pub(crate) track: TrackConfig,
    /// Where scans come from and how many points they hold at most.
    pub(crate) scans: ScanShape,
}

/// The shape of the scans: how many points a buffer holds, how few a scan may have, and where a
/// sweep starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ScanShape {
    /// Capacity of every point buffer.
    pub(crate) max_points: usize,
    /// Fewest points a scan must have to be localised.
    pub(crate) min_points: usize,
    /// Scans cut by the assembler at this encoder azimuth (degrees, `sensor.cut_deg`): the sweep
    /// starts there. `None`: recorded frames, whose sweep start is `track.sweep_start_deg`.
    pub(crate) cut_deg: Option<f32>,
    /// Whether scans come with their points (false: BEV images alone, tracked on the images).
    pub(crate) points: bool,
}

impl ScanShape {
    /// Scans assembled from the configured sensor.
    pub(crate) fn of_sensor(sensor: &SensorConfig) -> Self {
        ScanShape {
            max_points: sensor.max_points(),
            min_points: sensor.min_points,
            cut_deg: Some(sensor.cut_deg),
            points: true,
        }
    }

    /// Recorded frames of at most `max_points` points (every frame is used).
    pub(crate) fn recorded(max_points: usize) -> Self {
        ScanShape { max_points, min_points: 0, cut_deg: None, points: true }
    }

    /// Recorded BEV images without points.
    pub(crate) fn images() -> Self {
        ScanShape { points: false, ..ScanShape::recorded(0) }
    }
}

impl Sections {
    /// The sections of a whole configuration.
    pub(crate) fn of(config: &Config) -> Result<Self, SetupError> {
        Ok(Sections {
            bev: Some(config.bev.resolve().map_err(|e| SetupError::Bev(e.to_string()))?),
            model: config.model.clone(),
            map: Some(config.map.clone()),
            track: config.track.clone(),
            scans: ScanShape::of_sensor(&config.sensor),
        })
    }
}

/// Whether a setup loads the model for inference.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Inference {
    /// Load the plan: the localizer describes its scans.
    Load,
    /// Only the model's identity: descriptors come with the scans (the evaluation commands' cache).
    Cached,
    /// No model at all: the map is not checked against one (`map bench`'s synthetic maps).
    Unchecked,
}

/// The loaded model and map the sections name, checked against each other and the projection: the
/// one place the localizer's stages are built.
pub(crate) struct Setup {
    sections: Sections,
    bev: Option<BevParams>,
    plan: Option<ModelPlan>,
    model_sha256: Option<[u8; 32]>,
    map: Option<Arc<Map>>,
}

impl Setup {
    /// Everything a configuration names, the model loaded for inference.
    pub(crate) fn load(config: &Config) -> Result<Self, SetupError> {
        Setup::new(Sections::of(config)?, Inference::Load)
    }

    /// Load the model (once, optimised, unless `inference` is [`Inference::Cached`]), then the map,
    /// refusing a map made with another model or projection, or a projection whose image size the
    /// model does not take.
    pub(crate) fn new(sections: Sections, inference: Inference) -> Result<Self, SetupError> {
        let spec = sections.model.spec();
        let plan = match inference {
            Inference::Load => Some(ModelPlan::load(&sections.model.path, &spec)?),
            Inference::Cached | Inference::Unchecked => None,
        };
        let model_sha256 = match (&plan, inference) {
            (Some(plan), _) => Some(*plan.sha256()),
            (None, Inference::Unchecked) => None,
            (None, _) => Some(model_identity(&sections.model.path)?),
        };
        let map = match &sections.map {
            Some(m) => Some(Arc::new(Map::load(&m.path, model_sha256.as_ref())?)),
            None => None,
        };
        let map_bev = map.as_ref().and_then(|m| m.header().projection.clone());
        let bev = match (&sections.bev, &map, map_bev) {
            (Some(bev), Some(map), Some(_)) => {
                let path = sections.map.as_ref().map_or(String::new(), |m| m.path.display().to_string());
                map.check_projection(bev, &path)?;
                Some(bev.clone())
            }
            (Some(bev), _, _) => Some(bev.clone()),
            (None, _, Some(bev)) => Some(bev),
            (None, Some(_), None) => {
                return Err(SetupError::Bev(
                    "neither the map nor the scans state their projection (registration needs it)".into(),
                ))
            }
            (None, None, None) => None,
        };
        if let Some(bev) = &bev {
            bev.validate().map_err(|e| SetupError::Bev(e.to_string()))?;
            let side = bev.side();
            if inference != Inference::Unchecked && (side != spec.input_height || side != spec.input_width) {
                return Err(SetupError::Bev(format!(
                    "the BEV image is {side}x{side}, the model takes {}x{}",
                    spec.input_height, spec.input_width
                )));
            }
        }
        Ok(Setup { sections, bev, plan, model_sha256, map })
    }

    /// The sections it was built from.
    pub(crate) fn sections(&self) -> &Sections {
        &self.sections
    }

    /// The loaded map.
    pub(crate) fn map(&self) -> Option<&Arc<Map>> {
        self.map.as_ref()
    }

    /// The model's identity ([`model_identity`]; `None` for [`Inference::Unchecked`]).
    pub fn model_sha256(&self) -> Option<&[u8; 32]> {
        self.model_sha256.as_ref()
    }

    /// The projection of the scans' images (`None`: images of unstated projection, no map).
    pub(crate) fn bev(&self) -> Option<&BevParams> {
        self.bev.as_ref()
    }

    fn projection(&self) -> Result<&BevParams, SetupError> {
        self.bev.as_ref().ok_or(SetupError::Missing("the projection of the images is not stated"))
    }

    /// The model's settings.
    pub(crate) fn spec(&self) -> ModelSpec {
        self.sections.model.spec()
    }

    /// A projection stage.
    pub(crate) fn bev_stage(&self) -> Result<BevStage, SetupError> {
        let s = &self.sections;
        let projector = BevProjector::new(self.projection()?.clone(), s.scans.max_points)
            .map_err(|e| SetupError::Bev(e.to_string()))?;
        Ok(BevStage { projector, min_points: s.scans.min_points })
    }

    /// An inference stage with its own run state on the shared plan.
    pub(crate) fn describe_stage(&self) -> Result<DescribeStage, SetupError> {
        let plan = self.plan.as_ref().ok_or(SetupError::Missing("the model was not loaded for inference"))?;
        Ok(DescribeStage { model: plan.instance()? })
    }

    /// A matching, estimation and registration stage with its scratch sized for the map.
    pub(crate) fn locate_stage(&self) -> Result<LocateStage, SetupError> {
        let (Some(map), Some(settings)) = (&self.map, &self.sections.map) else {
            return Err(SetupError::Missing("no map"));
        };
        let estimate = EstimateParams {
            accept_feature_distance: settings.accept_feature_distance,
            ..EstimateParams::for_map(map)
        };
        let pose = PoseParams {
            top_k: settings.register_top_k,
            accept: settings.accept_rule(),
            threads: settings.register_threads,
            unregistered_feature_distance: settings.accept_unregistered_feature_distance,
            window_m: map.reference_radius_m(),
        };
        Ok(LocateStage { locator: Locator::new(map.clone(), self.projection()?, estimate, pose)? })
    }

    /// The tracking stage of `[track]` (whether or not `track.enabled`).
    pub(crate) fn track_stage(&self) -> Result<TrackStage, SetupError> {
        let s = &self.sections;
        let odometry = match s.scans.cut_deg {
            Some(cut) => s.track.odometry_for_cut(cut),
            None => s.track.odometry(),
        };
        let points = s.track.point_odometry().filter(|_| s.scans.points).map(|p| (p, s.scans.max_points));
        let tracker = Tracker::new(Geometry::from_bev_params(self.projection()?), odometry, points, s.track.fuse())?;
        Ok(TrackStage { tracker, corrected: None, last: None })
    }

    /// The stages for `run`'s threads: projection (and tracking, when enabled) on one, `workers`
    /// describers, and the locate stage.
    pub(crate) fn stages(&self, workers: usize) -> Result<Stages, SetupError> {
        Ok(Stages {
            bev: self.bev_stage()?,
            track: self.tracking()?,
            describe: (0..workers).map(|_| self.describe_stage()).collect::<Result<_, _>>()?,
            locate: self.locate_stage()?,
        })
    }

    /// The localizer on one thread: the stages this setup can build (inference only when loaded, the
    /// global path only with a map, tracking when enabled).
    pub(crate) fn localizer(&self) -> Result<Localizer, SetupError> {
        Ok(Localizer {
            bev: if self.bev.is_some() { Some(self.bev_stage()?) } else { None },
            track: self.tracking()?,
            describe: if self.plan.is_some() { Some(self.describe_stage()?) } else { None },
            locate: if self.map.is_some() { Some(self.locate_stage()?) } else { None },
            descriptor: Descriptor::zeros(self.sections.model.descriptor_dim),
        })
    }

    fn tracking(&self) -> Result<Option<TrackStage>, SetupError> {
        self.sections.track.enabled.then(|| self.track_stage()).transpose()
    }
}

/// The stages of [`Setup::stages`], for a caller that runs them on threads of its own.
pub(crate) struct Stages {
    /// Projection.
    pub(crate) bev: BevStage,
    /// Tracking, when enabled.
    pub(crate) track: Option<TrackStage>,
    /// One describer per inference worker.
    pub(crate) describe: Vec<DescribeStage>,
    /// Retrieval, estimation and registration.
    pub(crate) locate: LocateStage,
}

/// A scan's data: its points, or (image-only sequences) its BEV image.
#[derive(Clone, Copy)]
pub enum ScanData<'a> {
    /// The points of one revolution.
    Points(&'a [Point]),
    /// A BEV image made with the localizer's projection.
    Image(&'a BevImage),
}

/// One scan entering the localizer.
#[derive(Clone, Copy)]
pub struct Scan<'a> {
    /// Its sequence number.
    pub(crate) index: u64,
    /// Its time by the source's clock (s).
    pub(crate) time_s: f64,
    /// Its points or image.
    pub(crate) data: ScanData<'a>,
    /// Its descriptor when the caller has it already (a cache); else the model computes it.
    pub(crate) descriptor: Option<&'a Descriptor>,
}

/// What one [`Localizer::step`] gave.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Step {
    /// The fix the outputs get: tracked when tracking is on, else the global fix.
    pub(crate) fix: Result<Fix, NoFixReason>,
    /// The global path's result for this scan, when it ran.
    pub(crate) global: Option<Result<Fix, NoFixReason>>,
    /// What the tracker made of that result (`None`: no tracking, or no registered pose).
    pub(crate) outcome: Option<GlobalOutcome>,
    /// The tracker's view of the scan (odometry, breaks), when tracking is on.
    pub(crate) tracked: Option<Tracked>,
}

/// The localizer's stages on one thread, with their buffers.
pub(crate) struct Localizer {
    bev: Option<BevStage>,
    track: Option<TrackStage>,
    describe: Option<DescribeStage>,
    locate: Option<LocateStage>,
    descriptor: Descriptor,
}

impl Localizer {
    /// One scan through every stage, the global path included: projection, tracking, description,
    /// location, correction; each stage timed into `times`.
    pub(crate) fn step(&mut self, scan: &Scan, times: &mut StageTimes) -> Step {
        *times = StageTimes::default();
        let t = Instant::now();
        let image = image(&mut self.bev, scan.data);
        times.bev = t.elapsed();
        let image = match image {
            Ok(image) => image,
            Err(reason) => return Step { fix: Err(reason), global: None, outcome: None, tracked: None },
        };
        let t = Instant::now();
        let points = match scan.data {
            ScanData::Points(points) => Some(points),
            ScanData::Image(_) => None,
        };
        let input = TrackInput { image, points };
        let tracked = self.track.as_mut().map(|track| track.track(scan.index, scan.time_s, input));
        times.track = t.elapsed();
        let global = global(&mut self.describe, &mut self.locate, &mut self.descriptor, image, scan.descriptor, times);
        let outcome = self.track.as_mut().and_then(|track| track.correct(scan.index, scan.time_s, &global));
        let fix = match &self.track {
            Some(track) => track.fix(),
            None => global.clone(),
        };
        Step { fix, global: Some(global), outcome, tracked }
    }

    /// The BEV image of a scan: projected from its points (kept in the projection stage), or its own.
    pub(crate) fn image<'a>(&'a mut self, data: ScanData<'a>) -> Result<&'a BevImage, NoFixReason> {
        image(&mut self.bev, data)
    }

    /// Track a scan without running the global path (which runs later, or elsewhere).
    pub(crate) fn track(&mut self, scan: u64, time_s: f64, input: TrackInput) -> Option<Tracked> {
        self.track.as_mut().map(|track| track.track(scan, time_s, input))
    }

    /// The global path for one image: its descriptor (given, or from the model), then the map.
    pub(crate) fn global(
        &mut self,
        image: &BevImage,
        descriptor: Option<&Descriptor>,
        times: &mut StageTimes,
    ) -> Result<Fix, NoFixReason> {
        global(&mut self.describe, &mut self.locate, &mut self.descriptor, image, descriptor, times)
    }

    /// The locate stage's locator, for the evaluation commands that read its distances.
    pub(crate) fn locator(&mut self) -> Option<&mut Locator> {
        self.locate.as_mut().map(|locate| &mut locate.locator)
    }

    /// Feed the global path's result for scan `scan` (taken at `time_s`) back to the tracker.
    pub(crate) fn correct(
        &mut self,
        scan: u64,
        time_s: f64,
        global: &Result<Fix, NoFixReason>,
    ) -> Option<GlobalOutcome> {
        self.track.as_mut().and_then(|track| track.correct(scan, time_s, global))
    }

    /// The next scan starts a new track (another drive follows, or the caller knows of a gap).
    pub(crate) fn break_track(&mut self) {
        if let Some(track) = self.track.as_mut() {
            track.break_track();
        }
    }

    /// The tracking stage, when tracking is on.
    pub(crate) fn tracking(&self) -> Option<&TrackStage> {
        self.track.as_ref()
    }
}

fn image<'a>(bev: &'a mut Option<BevStage>, data: ScanData<'a>) -> Result<&'a BevImage, NoFixReason> {
    match data {
        ScanData::Points(points) => match bev.as_mut() {
            Some(bev) => bev.project(points),
            None => Err(NoFixReason::NotSetUp("the projection of the scans is not stated")),
        },
        ScanData::Image(image) => Ok(image),
    }
}

fn global(
    describe: &mut Option<DescribeStage>,
    locate: &mut Option<LocateStage>,
    own: &mut Descriptor,
    image: &BevImage,
    descriptor: Option<&Descriptor>,
    times: &mut StageTimes,
) -> Result<Fix, NoFixReason> {
    let locate = locate.as_mut().ok_or(NoFixReason::NotSetUp("no map"))?;
    let descriptor = match descriptor {
        Some(d) => d,
        None => {
            let describe = describe.as_mut().ok_or(NoFixReason::NotSetUp("no model loaded for inference"))?;
            let t = Instant::now();
            let described = describe.describe(image, own);
            times.inference = t.elapsed();
            described?;
            own
        }
    };
    locate.locate(image, descriptor.values(), &mut times.locate)
}
