//! The ROS `velodyne_pointcloud` calibration YAML, read with `saphyr` (YAML 1.2): a mapping with
//! `lasers` (a list of per-laser mappings), `num_lasers` and `distance_resolution`; other
//! top-level keys are ignored. A key given twice keeps its last value (files in use do this).
//!
//! Why a crate rather than the hand parser of the flat subset that was here before (measured on
//! x86_64 against that parser, with `roxmltree` replacing the db.xml one at the same time):
//! - results: the same lasers and distance resolution, bit for bit, from all 20 YAML files in
//!   `../shared/datasets/velodyne/calib/` (and from the 14 loadable db.xml files);
//! - `bevplace-edge` release binary: 45,758,832 -> 46,058,344 bytes (+299,512, +0.65 %); stripped
//!   35,525,536 -> 35,786,600 (+261,064, +0.73 %), about 180 kB of it `saphyr`;
//! - 0.86 ms instead of 0.36 ms per file, once at start-up.
//!
//! Under 1 % of the binary and half a millisecond once: no cost that keeping a subset parser of our
//! own is worth. In return: all of YAML (quoting, anchors, block scalars, comments anywhere) and
//! errors at their line.
//! `saphyr` is safe Rust and maintained; `serde_yaml` is deprecated and its forks `serde_yaml_ng`
//! and `serde_norway` wrap libyaml translated to unsafe Rust.

use saphyr::{AnnotatedMapping, MarkedYaml, Scalar, ScanError, YamlData, YamlLoader};
use saphyr_parser::Parser;

use super::{to_intensity, Calibration, CalibrationError, LaserCorrection};

impl Calibration {
    /// Parses a ROS `velodyne_pointcloud` calibration YAML.
    pub(crate) fn from_ros_yaml(text: &str) -> Result<Calibration, CalibrationError> {
        let mut loader = YamlLoader::<MarkedYaml>::default();
        // Files in use repeat keys (ros-drivers' angles-calibrated.yaml lists `vert_offset_correction`
        // twice) and ROS reads them: allowed, the last value wins.
        loader.allow_duplicate_keys(true);
        let scan_error = |e: &ScanError| syntax(e.marker().line(), e.info());
        Parser::new_from_str(text).load(&mut loader, true).map_err(|e| scan_error(&e))?;
        if let Some(e) = loader.error() {
            return Err(scan_error(e));
        }
        let docs = loader.into_documents();
        let doc = match docs.as_slice() {
            [doc] => doc,
            [] => return Err(syntax(0, "no YAML document")),
            [_, second, ..] => return Err(syntax(line(second), "more than one YAML document")),
        };
        let top = doc.data.as_mapping().ok_or_else(|| syntax(line(doc), "expected `key: value` pairs"))?;
        let mut lasers = Vec::new();
        if let Some(list) = entry(top, "lasers") {
            let items = list.data.as_vec().ok_or_else(|| syntax(line(list), "`lasers:` must be followed by a list"))?;
            for (index, item) in items.iter().enumerate() {
                let map = item
                    .data
                    .as_mapping()
                    .ok_or_else(|| syntax(line(item), "a laser entry must be `key: value` pairs"))?;
                lasers.push(laser_from_yaml(index, map)?);
            }
        }
        let mut resolution = 0.002;
        for (key, value) in top {
            match key.data.as_str() {
                Some("lasers") => {}
                Some("distance_resolution") => resolution = number(value)?,
                Some("num_lasers") => {
                    let n = number(value)?;
                    if n != lasers.len() as f32 {
                        return Err(CalibrationError::Invalid(format!(
                            "num_lasers is {n} but {} lasers are listed",
                            lasers.len()
                        )));
                    }
                }
                _ => log::debug!("calibration: ignoring the top-level key at line {}", line(key)),
            }
        }
        Calibration::new(lasers, resolution)
    }
}

type Mapping<'a> = AnnotatedMapping<'a, MarkedYaml<'a>>;

fn syntax(line: usize, message: impl Into<String>) -> CalibrationError {
    CalibrationError::Syntax { line, message: message.into() }
}

/// 1-based line where `node` starts.
fn line(node: &MarkedYaml) -> usize {
    node.span.start.line()
}

/// The value of `key` in `map`.
fn entry<'m, 'a>(map: &'m Mapping<'a>, key: &str) -> Option<&'m MarkedYaml<'a>> {
    map.iter().find(|(k, _)| k.data.as_str() == Some(key)).map(|(_, v)| v)
}

/// A scalar as written, for messages.
fn shown(node: &MarkedYaml) -> String {
    match &node.data {
        YamlData::Value(Scalar::String(s)) => s.to_string(),
        YamlData::Value(Scalar::Boolean(b)) => b.to_string(),
        YamlData::Value(Scalar::Integer(i)) => i.to_string(),
        YamlData::Value(Scalar::FloatingPoint(f)) => f.to_string(),
        YamlData::Value(Scalar::Null) => "null".into(),
        YamlData::Sequence(_) => "a list".into(),
        YamlData::Mapping(_) => "a mapping".into(),
        _ => "?".into(),
    }
}

fn number(node: &MarkedYaml) -> Result<f32, CalibrationError> {
    match &node.data {
        YamlData::Value(Scalar::Integer(i)) => Ok(*i as f64 as f32),
        YamlData::Value(Scalar::FloatingPoint(f)) => Ok(f.0 as f32),
        _ => Err(syntax(line(node), format!("not a number: `{}`", shown(node)))),
    }
}

/// `true`/`false` (any YAML 1.2 spelling), or 1/0 as some files write it.
fn boolean(node: &MarkedYaml) -> Result<bool, CalibrationError> {
    match &node.data {
        YamlData::Value(Scalar::Boolean(b)) => Ok(*b),
        YamlData::Value(Scalar::Integer(1)) => Ok(true),
        YamlData::Value(Scalar::Integer(0)) => Ok(false),
        _ => Err(syntax(line(node), format!("not a boolean: `{}`", shown(node)))),
    }
}

fn laser_from_yaml(index: usize, item: &Mapping) -> Result<LaserCorrection, CalibrationError> {
    let num = |key: &'static str| -> Result<Option<f32>, CalibrationError> { entry(item, key).map(number).transpose() };
    let need = |key: &'static str| -> Result<f32, CalibrationError> {
        num(key)?.ok_or(CalibrationError::MissingKey { index, key })
    };
    let id = need("laser_id")?;
    if id < 0.0 || id.fract() != 0.0 || id > 1000.0 {
        return Err(CalibrationError::Invalid(format!("laser entry {index}: laser_id {id}")));
    }
    let intensity = |key: &'static str, default: u8| -> Result<u8, CalibrationError> {
        match entry(item, key) {
            Some(v) => to_intensity(number(v)?).map_err(|m| syntax(line(v), m)),
            None => Ok(default),
        }
    };
    let two_pt = match entry(item, "two_pt_correction_available") {
        Some(v) => boolean(v)?,
        None => false,
    };
    Ok(LaserCorrection {
        laser_id: id as usize,
        rot_correction: need("rot_correction")?,
        vert_correction: need("vert_correction")?,
        dist_correction: num("dist_correction")?.unwrap_or(0.0),
        dist_correction_x: num("dist_correction_x")?.unwrap_or(0.0),
        dist_correction_y: num("dist_correction_y")?.unwrap_or(0.0),
        vert_offset_correction: num("vert_offset_correction")?.unwrap_or(0.0),
        horiz_offset_correction: num("horiz_offset_correction")?.unwrap_or(0.0),
        focal_distance: num("focal_distance")?.unwrap_or(0.0),
        focal_slope: num("focal_slope")?.unwrap_or(0.0),
        min_intensity: intensity("min_intensity", 0)?,
        max_intensity: intensity("max_intensity", 255)?,
        two_pt_correction_available: two_pt,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn yaml_for(n: usize, flow: bool) -> String {
        let mut s = String::from("# comment\nlasers:\n");
        for i in 0..n {
            let v = -0.2 + 0.01 * i as f32;
            if flow {
                s += &format!(
                    "- {{dist_correction: 0.1, laser_id: {i}, rot_correction: 0.0,\n  vert_correction: {v}, min_intensity: 10.0}}\n"
                );
            } else {
                s += &format!(
                    "- laser_id: {i}\n  rot_correction: -0.01\n  vert_correction: {v} # note\n  two_pt_correction_available: true\n"
                );
            }
        }
        s += &format!("num_lasers: {n}\ndistance_resolution: 0.004\n");
        s
    }

    #[test]
    fn yaml_flow_and_block_styles() {
        let c = Calibration::from_ros_yaml(&yaml_for(16, true)).unwrap();
        assert_eq!(c.num_lasers(), 16);
        assert_eq!(c.distance_resolution_m(), 0.004);
        let l = c.laser(3).unwrap();
        assert!((l.dist_correction - 0.1).abs() < 1e-6);
        assert_eq!(l.min_intensity, 10);
        assert_eq!(l.max_intensity, 255);
        assert_eq!(c.ring(0), Some(0));
        assert_eq!(c.ring(15), Some(15));

        let c = Calibration::from_ros_yaml(&yaml_for(32, false)).unwrap();
        assert!(c.laser(31).unwrap().two_pt_correction_available);
        assert!((c.laser(0).unwrap().rot_correction + 0.01).abs() < 1e-6);
    }

    #[test]
    fn yaml_multiline_flow_items() {
        let mut s = String::from("lasers:\n");
        for i in (0..16).rev() {
            s += &format!(
                "    - {{\n        laser_id: {i},\n        rot_correction: 0.0,\n        vert_correction: {},\n    }}\n",
                0.01 * i as f32
            );
        }
        let c = Calibration::from_ros_yaml(&s).unwrap();
        assert_eq!(c.num_lasers(), 16);
        assert_eq!(c.laser(5).unwrap().laser_id, 5);
        assert_eq!(c.distance_resolution_m(), 0.002);
    }

    #[test]
    fn yaml_rejects_bad_input() {
        assert!(Calibration::from_ros_yaml("").is_err());
        assert!(Calibration::from_ros_yaml("lasers:\n- {laser_id: 0").is_err());
        // 15 lasers.
        let s = yaml_for(16, true).replace("- {dist_correction: 0.1, laser_id: 15", "- {x: 1");
        assert!(matches!(Calibration::from_ros_yaml(&s), Err(CalibrationError::MissingKey { key: "laser_id", .. })));
        // Duplicate id.
        let s = yaml_for(16, true).replace("laser_id: 15", "laser_id: 14");
        assert!(matches!(Calibration::from_ros_yaml(&s), Err(CalibrationError::Invalid(_))));
        // num_lasers mismatch.
        let s = yaml_for(16, true).replace("num_lasers: 16", "num_lasers: 32");
        assert!(Calibration::from_ros_yaml(&s).is_err());
        // Non-finite and non-numeric values.
        let s = yaml_for(16, true).replace("vert_correction: -0.2,", "vert_correction: nan,");
        assert!(Calibration::from_ros_yaml(&s).is_err());
        let s = yaml_for(16, true).replace("vert_correction: -0.2,", "vert_correction: abc,");
        assert!(matches!(Calibration::from_ros_yaml(&s), Err(CalibrationError::Syntax { .. })));
        let s = yaml_for(16, true).replace("min_intensity: 10.0", "min_intensity: 300");
        assert!(Calibration::from_ros_yaml(&s).is_err());
        assert!(Calibration::from_ros_yaml("- {laser_id: 0}").is_err());
        assert!(Calibration::from_ros_yaml("  indented: 1").is_err());
        assert!(Calibration::from_ros_yaml("\u{0}\u{1}garbage").is_err());
    }

    #[test]
    fn yaml_errors_name_their_line() {
        // Line 5: the first laser's `vert_correction`.
        let s = yaml_for(16, false).replacen("vert_correction: -0.2 # note", "vert_correction: abc", 1);
        match Calibration::from_ros_yaml(&s) {
            Err(CalibrationError::Syntax { line: 5, message }) => assert_eq!(message, "not a number: `abc`"),
            other => panic!("{other:?}"),
        }
        let s =
            yaml_for(16, false).replacen("two_pt_correction_available: true", "two_pt_correction_available: yes", 1);
        assert!(matches!(Calibration::from_ros_yaml(&s), Err(CalibrationError::Syntax { line: 6, .. })));
        assert!(matches!(
            Calibration::from_ros_yaml("num_lasers: 16\nlasers: [1, 2"),
            Err(CalibrationError::Syntax { line: 2.., .. })
        ));
    }

    #[test]
    fn yaml_repeated_keys_keep_the_last_value() {
        let s = yaml_for(16, false).replacen(
            "  rot_correction: -0.01\n",
            "  rot_correction: -0.01\n  rot_correction: 0.02\n",
            1,
        );
        let c = Calibration::from_ros_yaml(&s).unwrap();
        assert_eq!(c.laser(0).unwrap().rot_correction, 0.02);
        assert_eq!(c.laser(1).unwrap().rot_correction, -0.01);
    }
}
