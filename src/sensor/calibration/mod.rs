//! Per-laser calibration: ROS `velodyne_pointcloud` YAML ([`yaml`], read with `saphyr`),
//! Velodyne/VeloView `db.xml` ([`db_xml`], read with `roxmltree`), or the built-in angles of a
//! [`SensorModel`].
//!
//! A [`Calibration`] exists only once validated: a laser count of 16, 32, 64 or 128, laser ids
//! `0..n` each exactly once, finite values, elevations within +-90 degrees, and
//! `min_intensity <= max_intensity`. Units inside are metres and radians (the ROS convention);
//! `db.xml` files use centimetres and degrees and are converted on load.

mod db_xml;
mod yaml;

use std::path::Path;

use super::model::SensorModel;

/// Why a calibration was rejected.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file could not be read.
    #[error("cannot read calibration file: {0}")]
    Io(#[from] std::io::Error),
    /// The text is not in the expected format.
    #[error("calibration syntax error at line {line}: {message}")]
    Syntax {
        /// 1-based line number (0 when unknown).
        line: usize,
        /// What was wrong.
        message: String,
    },
    /// A required per-laser key is absent.
    #[error("laser entry {index}: missing `{key}`")]
    MissingKey {
        /// Position of the entry in the file.
        index: usize,
        /// The missing key.
        key: &'static str,
    },
    /// The values parse but do not describe a usable sensor.
    #[error("invalid calibration: {0}")]
    Invalid(String),
    /// The model has no fixed angles; a calibration file is required.
    #[error("{0} has no built-in angles; load the unit's calibration file")]
    NoBuiltIn(&'static str),
    /// The file extension is neither `.yaml`/`.yml` nor `.xml`.
    #[error("unknown calibration file type: {0}")]
    UnknownFormat(String),
}

/// Correction values of one laser (metres, radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaserCorrection {
    /// Laser id (position in the packet's firing order).
    pub(crate) laser_id: usize,
    /// Azimuth correction: the laser's azimuth is the encoder azimuth minus this (rad).
    pub rot_correction: f32,
    /// Elevation angle (rad).
    pub vert_correction: f32,
    /// Distance offset added to every return (m).
    pub dist_correction: f32,
    /// Two-point distance correction at the x calibration point (m).
    pub(crate) dist_correction_x: f32,
    /// Two-point distance correction at the y calibration point (m).
    pub(crate) dist_correction_y: f32,
    /// Vertical offset of the laser from the sensor origin (m).
    pub vert_offset_correction: f32,
    /// Horizontal offset of the laser from the sensor origin (m).
    pub(crate) horiz_offset_correction: f32,
    /// Intensity focal distance (m, as in ROS files).
    pub(crate) focal_distance: f32,
    /// Intensity focal slope.
    pub(crate) focal_slope: f32,
    /// Lower clamp of the corrected intensity.
    pub(crate) min_intensity: u8,
    /// Upper clamp of the corrected intensity.
    pub(crate) max_intensity: u8,
    /// Whether the two-point distance correction applies.
    pub(crate) two_pt_correction_available: bool,
}

impl LaserCorrection {
    /// A laser with the given angles (rad) and no other correction.
    pub fn from_angles(laser_id: usize, vert_correction: f32, rot_correction: f32) -> Self {
        LaserCorrection {
            laser_id,
            rot_correction,
            vert_correction,
            dist_correction: 0.0,
            dist_correction_x: 0.0,
            dist_correction_y: 0.0,
            vert_offset_correction: 0.0,
            horiz_offset_correction: 0.0,
            focal_distance: 0.0,
            focal_slope: 0.0,
            min_intensity: 0,
            max_intensity: 255,
            two_pt_correction_available: false,
        }
    }

    fn finite(&self) -> bool {
        [
            self.rot_correction,
            self.vert_correction,
            self.dist_correction,
            self.dist_correction_x,
            self.dist_correction_y,
            self.vert_offset_correction,
            self.horiz_offset_correction,
            self.focal_distance,
            self.focal_slope,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}

/// Laser data precomputed for decoding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LaserTrig {
    /// sin of the elevation.
    pub(crate) sin_vert: f32,
    /// cos of the elevation.
    pub(crate) cos_vert: f32,
    /// Ring: rank of the laser by elevation, 0 = lowest.
    pub(crate) ring: u16,
}

/// A validated calibration for all lasers of one sensor, indexed by laser id.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    lasers: Vec<LaserCorrection>,
    trig: Vec<LaserTrig>,
    distance_resolution_m: f32,
}

impl Calibration {
    /// Validates `lasers` (any order) and builds the calibration.
    pub fn new(mut lasers: Vec<LaserCorrection>, distance_resolution_m: f32) -> Result<Calibration, CalibrationError> {
        let n = lasers.len();
        if ![16, 32, 64, 128].contains(&n) {
            return Err(CalibrationError::Invalid(format!("{n} lasers (expected 16, 32, 64 or 128)")));
        }
        if !(distance_resolution_m.is_finite() && distance_resolution_m > 0.0 && distance_resolution_m <= 0.01) {
            return Err(CalibrationError::Invalid(format!("distance resolution {distance_resolution_m} m")));
        }
        lasers.sort_by_key(|l| l.laser_id);
        for (i, l) in lasers.iter().enumerate() {
            if l.laser_id != i {
                return Err(CalibrationError::Invalid(format!(
                    "laser ids are not 0..{n} each once (position {i} has id {})",
                    l.laser_id
                )));
            }
            if !l.finite() {
                return Err(CalibrationError::Invalid(format!("laser {i}: non-finite value")));
            }
            if l.vert_correction.abs() > core::f32::consts::FRAC_PI_2 {
                return Err(CalibrationError::Invalid(format!("laser {i}: elevation {} rad", l.vert_correction)));
            }
            if l.rot_correction.abs() > core::f32::consts::PI {
                return Err(CalibrationError::Invalid(format!(
                    "laser {i}: azimuth correction {} rad",
                    l.rot_correction
                )));
            }
            if l.min_intensity > l.max_intensity {
                return Err(CalibrationError::Invalid(format!("laser {i}: min_intensity > max_intensity")));
            }
        }
        // Rings: rank by elevation (ties broken by laser id).
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| lasers[a].vert_correction.total_cmp(&lasers[b].vert_correction).then(a.cmp(&b)));
        let mut trig = vec![LaserTrig { sin_vert: 0.0, cos_vert: 1.0, ring: 0 }; n];
        for (ring, &laser) in order.iter().enumerate() {
            let v = lasers[laser].vert_correction;
            trig[laser] = LaserTrig { sin_vert: v.sin(), cos_vert: v.cos(), ring: ring as u16 };
        }
        Ok(Calibration { lasers, trig, distance_resolution_m })
    }

    /// The model's built-in angles (VLP-16, Puck Hi-Res, VLP-32C, HDL-32E).
    pub fn builtin(model: SensorModel) -> Result<Calibration, CalibrationError> {
        let vert = model.default_vertical_deg().ok_or(CalibrationError::NoBuiltIn(model.name()))?;
        let rot = model.default_azimuth_offset_deg();
        let lasers = vert
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let r = rot.map_or(0.0, |r| r[i]);
                LaserCorrection::from_angles(i, v.to_radians(), r.to_radians())
            })
            .collect();
        Calibration::new(lasers, model.distance_resolution_m())
    }

    /// Loads a `.yaml`/`.yml` (ROS) or `.xml` (db.xml) file.
    pub fn from_file(path: &Path) -> Result<Calibration, CalibrationError> {
        let text = std::fs::read_to_string(path)?;
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        match ext.as_str() {
            "yaml" | "yml" => Calibration::from_ros_yaml(&text),
            "xml" => Calibration::from_db_xml(&text),
            _ => Err(CalibrationError::UnknownFormat(path.display().to_string())),
        }
    }

    /// Number of lasers.
    pub fn num_lasers(&self) -> usize {
        self.lasers.len()
    }

    /// Size of one distance unit in metres.
    pub fn distance_resolution_m(&self) -> f32 {
        self.distance_resolution_m
    }

    /// All lasers, indexed by laser id.
    pub fn lasers(&self) -> &[LaserCorrection] {
        &self.lasers
    }

    /// Laser `id`, if present.
    pub fn laser(&self, id: usize) -> Option<&LaserCorrection> {
        self.lasers.get(id)
    }

    /// Precomputed trigonometry and ring of laser `id`, if present.
    pub(crate) fn trig(&self, id: usize) -> Option<&LaserTrig> {
        self.trig.get(id)
    }

    /// Ring (rank by elevation, 0 = lowest) of laser `id`, if present.
    pub fn ring(&self, id: usize) -> Option<u16> {
        self.trig.get(id).map(|t| t.ring)
    }
}

/// `v` rounded to an intensity, or what is wrong with it.
fn to_intensity(v: f32) -> Result<u8, String> {
    if !(0.0..=255.0).contains(&v) {
        return Err(format!("intensity {v} outside 0..=255"));
    }
    Ok(v.round() as u8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_models() {
        let c = Calibration::builtin(SensorModel::Vlp16).unwrap();
        assert_eq!(c.num_lasers(), 16);
        // Laser 0 is -15 degrees: the lowest ring; laser 15 (+15) the highest.
        assert_eq!(c.ring(0), Some(0));
        assert_eq!(c.ring(1), Some(8));
        assert_eq!(c.ring(15), Some(15));
        let c = Calibration::builtin(SensorModel::Vlp32c).unwrap();
        assert_eq!(c.distance_resolution_m(), 0.004);
        assert_eq!(c.ring(0), Some(0));
        assert_eq!(c.ring(29), Some(31));
        assert!(Calibration::builtin(SensorModel::Hdl32e).is_ok());
        assert!(Calibration::builtin(SensorModel::Vlp16HiRes).is_ok());
        assert!(matches!(Calibration::builtin(SensorModel::Hdl64eS2), Err(CalibrationError::NoBuiltIn(_))));
    }
}
