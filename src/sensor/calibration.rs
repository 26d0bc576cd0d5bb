//! Per-laser calibration: ROS `velodyne_pointcloud` YAML, Velodyne/VeloView `db.xml`,
//! or the built-in angles of a [`SensorModel`].
//!
//! A [`Calibration`] exists only once validated: a laser count of 16, 32, 64 or 128, laser ids
//! `0..n` each exactly once, finite values, elevations within +-90 degrees, and
//! `min_intensity <= max_intensity`. Units inside are metres and radians (the ROS convention);
//! `db.xml` files use centimetres and degrees and are converted on load.
//!
//! The YAML reader is a small hand parser for the flat subset these files use: top-level
//! `key: value` pairs and a `lasers:` list whose items are either flow mappings
//! (`- {a: 1, b: 2}`, possibly spanning lines) or block mappings (`- a: 1` then indented
//! `b: 2`). Comments start with `#`.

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
    pub laser_id: usize,
    /// Azimuth correction: the laser's azimuth is the encoder azimuth minus this (rad).
    pub rot_correction: f32,
    /// Elevation angle (rad).
    pub vert_correction: f32,
    /// Distance offset added to every return (m).
    pub dist_correction: f32,
    /// Two-point distance correction at the x calibration point (m).
    pub dist_correction_x: f32,
    /// Two-point distance correction at the y calibration point (m).
    pub dist_correction_y: f32,
    /// Vertical offset of the laser from the sensor origin (m).
    pub vert_offset_correction: f32,
    /// Horizontal offset of the laser from the sensor origin (m).
    pub horiz_offset_correction: f32,
    /// Intensity focal distance (m, as in ROS files).
    pub focal_distance: f32,
    /// Intensity focal slope.
    pub focal_slope: f32,
    /// Lower clamp of the corrected intensity.
    pub min_intensity: u8,
    /// Upper clamp of the corrected intensity.
    pub max_intensity: u8,
    /// Whether the two-point distance correction applies.
    pub two_pt_correction_available: bool,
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
pub struct LaserTrig {
    /// sin of the elevation.
    pub sin_vert: f32,
    /// cos of the elevation.
    pub cos_vert: f32,
    /// Ring: rank of the laser by elevation, 0 = lowest.
    pub ring: u16,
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

    /// Parses a ROS `velodyne_pointcloud` calibration YAML.
    pub fn from_ros_yaml(text: &str) -> Result<Calibration, CalibrationError> {
        let doc = parse_flat_yaml(text)?;
        let mut lasers = Vec::with_capacity(doc.items.len());
        for (index, item) in doc.items.iter().enumerate() {
            lasers.push(laser_from_yaml(index, item)?);
        }
        let mut resolution = 0.002;
        for (key, value, line) in &doc.top {
            match key.as_str() {
                "distance_resolution" => resolution = parse_f32(value, *line)?,
                "num_lasers" => {
                    let n = parse_f32(value, *line)?;
                    if n != lasers.len() as f32 {
                        return Err(CalibrationError::Invalid(format!(
                            "num_lasers is {n} but {} lasers are listed",
                            lasers.len()
                        )));
                    }
                }
                _ => log::debug!("calibration: ignoring top-level key `{key}`"),
            }
        }
        Calibration::new(lasers, resolution)
    }

    /// Parses a Velodyne / VeloView `db.xml` (boost serialization archive).
    /// Only lasers marked enabled in `<enabled_>` are kept (all if the list is absent).
    pub fn from_db_xml(text: &str) -> Result<Calibration, CalibrationError> {
        let xml_err = |m: &str| CalibrationError::Syntax { line: 0, message: m.to_string() };
        let points = xml_section(text, "points_").ok_or_else(|| xml_err("no <points_>"))?;
        let resolution = match xml_leaf(text, "distLSB_") {
            Some(v) => parse_f32(v, 0)? / 100.0,
            None => 0.002,
        };
        let list = |tag: &str| -> Result<Option<Vec<f32>>, CalibrationError> {
            match xml_section(text, tag) {
                None => Ok(None),
                Some(sec) => xml_items(sec).map(|v| parse_f32(v, 0)).collect::<Result<Vec<_>, _>>().map(Some),
            }
        };
        let enabled = list("enabled_")?;
        let min_int = list("minIntensity_")?;
        let max_int = list("maxIntensity_")?;

        let mut lasers = Vec::new();
        for (index, px) in xml_sections(points, "px").enumerate() {
            let get = |tag: &'static str| -> Result<Option<f32>, CalibrationError> {
                xml_leaf(px, tag).map(|v| parse_f32(v, 0)).transpose()
            };
            let need = |tag: &'static str| -> Result<f32, CalibrationError> {
                get(tag)?.ok_or(CalibrationError::MissingKey { index, key: tag })
            };
            let id_f = need("id_")?;
            if id_f < 0.0 || id_f.fract() != 0.0 || id_f > 1000.0 {
                return Err(CalibrationError::Invalid(format!("laser id {id_f}")));
            }
            let id = id_f as usize;
            if let Some(en) = &enabled {
                if en.get(id).copied().unwrap_or(0.0) == 0.0 {
                    continue;
                }
            }
            let cm = |v: Option<f32>| v.unwrap_or(0.0) / 100.0;
            let dist_x = get("distCorrectionX_")?;
            let dist_y = get("distCorrectionY_")?;
            let dist = cm(get("distCorrection_")?);
            let horiz = match get("horizOffsetCorrection_")? {
                Some(v) => Some(v),
                // VeloView's VLS-128.xml spells it this way.
                None => get("horizOffsetCorection_")?,
            };
            let intensity = |l: &Option<Vec<f32>>, default: f32| -> Result<u8, CalibrationError> {
                let v = l.as_ref().and_then(|l| l.get(id).copied()).unwrap_or(default);
                to_intensity(v, 0)
            };
            let mut laser = LaserCorrection {
                laser_id: id,
                rot_correction: need("rotCorrection_")?.to_radians(),
                vert_correction: need("vertCorrection_")?.to_radians(),
                dist_correction: dist,
                dist_correction_x: cm(dist_x),
                dist_correction_y: cm(dist_y),
                vert_offset_correction: cm(get("vertOffsetCorrection_")?),
                horiz_offset_correction: cm(horiz),
                focal_distance: cm(get("focalDistance_")?),
                focal_slope: get("focalSlope_")?.unwrap_or(0.0),
                min_intensity: intensity(&min_int, 0.0)?,
                max_intensity: intensity(&max_int, 255.0)?,
                two_pt_correction_available: false,
            };
            laser.two_pt_correction_available = dist_x.is_some()
                && dist_y.is_some()
                && (laser.dist_correction != 0.0 || laser.dist_correction_x != 0.0 || laser.dist_correction_y != 0.0);
            lasers.push(laser);
        }
        Calibration::new(lasers, resolution)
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
    pub fn trig(&self, id: usize) -> Option<&LaserTrig> {
        self.trig.get(id)
    }

    /// Ring (rank by elevation, 0 = lowest) of laser `id`, if present.
    pub fn ring(&self, id: usize) -> Option<u16> {
        self.trig.get(id).map(|t| t.ring)
    }
}

fn to_intensity(v: f32, line: usize) -> Result<u8, CalibrationError> {
    if !(0.0..=255.0).contains(&v) {
        return Err(CalibrationError::Syntax { line, message: format!("intensity {v} outside 0..=255") });
    }
    Ok(v.round() as u8)
}

fn parse_f32(v: &str, line: usize) -> Result<f32, CalibrationError> {
    v.trim()
        .parse::<f64>()
        .map(|x| x as f32)
        .map_err(|_| CalibrationError::Syntax { line, message: format!("not a number: `{}`", v.trim()) })
}

fn parse_bool(v: &str, line: usize) -> Result<bool, CalibrationError> {
    match v.trim() {
        "true" | "True" | "TRUE" | "1" => Ok(true),
        "false" | "False" | "FALSE" | "0" => Ok(false),
        other => Err(CalibrationError::Syntax { line, message: format!("not a boolean: `{other}`") }),
    }
}

/// One `key: value` with its line number.
type Entry = (String, String, usize);

struct FlatYaml {
    top: Vec<Entry>,
    items: Vec<Vec<Entry>>,
}

fn split_kv(s: &str, line: usize) -> Result<(String, String), CalibrationError> {
    let (k, v) = s.split_once(':').ok_or_else(|| CalibrationError::Syntax {
        line,
        message: format!("expected `key: value`, found `{}`", s.trim()),
    })?;
    let key = k.trim().trim_matches(|c| c == '"' || c == '\'');
    if key.is_empty() {
        return Err(CalibrationError::Syntax { line, message: "empty key".into() });
    }
    Ok((key.to_string(), v.trim().to_string()))
}

fn parse_flow(body: &str, line: usize, item: &mut Vec<Entry>) -> Result<(), CalibrationError> {
    for part in body.split(',') {
        if part.trim().is_empty() {
            continue;
        }
        let (k, v) = split_kv(part, line)?;
        item.push((k, v, line));
    }
    Ok(())
}

fn parse_flat_yaml(text: &str) -> Result<FlatYaml, CalibrationError> {
    let mut doc = FlatYaml { top: Vec::new(), items: Vec::new() };
    let mut in_lasers = false;
    // Open flow mapping: text collected so far and the line it started on.
    let mut flow: Option<(String, usize)> = None;
    for (idx, raw) in text.lines().enumerate() {
        let line_no = idx + 1;
        let line = match raw.find('#') {
            Some(p) => &raw[..p],
            None => raw,
        };
        if line.trim().is_empty() {
            continue;
        }
        if let Some((buf, start)) = flow.as_mut() {
            buf.push_str(line);
            buf.push(' ');
            if let Some(end) = buf.find('}') {
                if !buf[end + 1..].trim().is_empty() {
                    return Err(CalibrationError::Syntax { line: line_no, message: "text after `}`".into() });
                }
                let body = buf[..end].to_string();
                let start = *start;
                let item = doc.items.last_mut().ok_or_else(|| CalibrationError::Syntax {
                    line: start,
                    message: "flow mapping outside a list item".into(),
                })?;
                parse_flow(&body, start, item)?;
                flow = None;
            }
            continue;
        }
        let indent = line.len() - line.trim_start().len();
        let t = line.trim();
        if t == "-" || t.starts_with("- ") {
            if !in_lasers {
                return Err(CalibrationError::Syntax { line: line_no, message: "list item outside `lasers:`".into() });
            }
            doc.items.push(Vec::new());
            let rest = t[1..].trim();
            if let Some(body) = rest.strip_prefix('{') {
                match body.find('}') {
                    Some(end) => {
                        if !body[end + 1..].trim().is_empty() {
                            return Err(CalibrationError::Syntax { line: line_no, message: "text after `}`".into() });
                        }
                        if let Some(item) = doc.items.last_mut() {
                            parse_flow(&body[..end], line_no, item)?;
                        }
                    }
                    None => flow = Some((format!("{body} "), line_no)),
                }
            } else if !rest.is_empty() {
                let (k, v) = split_kv(rest, line_no)?;
                if let Some(item) = doc.items.last_mut() {
                    item.push((k, v, line_no));
                }
            }
            continue;
        }
        let (k, v) = split_kv(t, line_no)?;
        if indent == 0 {
            if k == "lasers" {
                if !v.is_empty() {
                    return Err(CalibrationError::Syntax {
                        line: line_no,
                        message: "`lasers:` must be followed by a list".into(),
                    });
                }
                in_lasers = true;
            } else {
                in_lasers = false;
                doc.top.push((k, v, line_no));
            }
        } else {
            // Continuation of a block-style list item.
            match doc.items.last_mut() {
                Some(item) if in_lasers => item.push((k, v, line_no)),
                _ => {
                    return Err(CalibrationError::Syntax {
                        line: line_no,
                        message: "indented key outside a list item".into(),
                    })
                }
            }
        }
    }
    if let Some((_, start)) = flow {
        return Err(CalibrationError::Syntax { line: start, message: "unterminated `{`".into() });
    }
    Ok(doc)
}

fn laser_from_yaml(index: usize, item: &[Entry]) -> Result<LaserCorrection, CalibrationError> {
    let find = |key: &str| item.iter().find(|(k, _, _)| k == key);
    let num = |key: &'static str| -> Result<Option<f32>, CalibrationError> {
        find(key).map(|(_, v, l)| parse_f32(v, *l)).transpose()
    };
    let need = |key: &'static str| -> Result<f32, CalibrationError> {
        num(key)?.ok_or(CalibrationError::MissingKey { index, key })
    };
    let id = need("laser_id")?;
    if id < 0.0 || id.fract() != 0.0 || id > 1000.0 {
        return Err(CalibrationError::Invalid(format!("laser entry {index}: laser_id {id}")));
    }
    let intensity = |key: &'static str, default: u8| -> Result<u8, CalibrationError> {
        match find(key) {
            Some((_, v, l)) => to_intensity(parse_f32(v, *l)?, *l),
            None => Ok(default),
        }
    };
    let two_pt = match find("two_pt_correction_available") {
        Some((_, v, l)) => parse_bool(v, *l)?,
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

/// Finds `<tag ...>` and returns the text up to the matching `</tag>` (first occurrence).
fn xml_section<'a>(text: &'a str, tag: &str) -> Option<&'a str> {
    xml_sections(text, tag).next()
}

/// All non-overlapping `<tag ...>...</tag>` bodies in order (no same-tag nesting).
fn xml_sections<'a>(text: &'a str, tag: &str) -> impl Iterator<Item = &'a str> + 'a {
    let open = format!("<{tag}");
    let close = format!("</{tag}>");
    let mut rest = text;
    std::iter::from_fn(move || loop {
        let start = rest.find(open.as_str())?;
        let tail = &rest[start + open.len()..];
        let next = tail.chars().next();
        if matches!(next, Some('>') | Some(' ') | Some('\t') | Some('\n') | Some('\r')) {
            let open_end = tail.find('>')?;
            let body_start = &tail[open_end + 1..];
            let end = body_start.find(close.as_str())?;
            rest = &body_start[end + close.len()..];
            return Some(&body_start[..end]);
        }
        rest = tail;
    })
}

/// Text of the first `<tag>text</tag>` whose text has no markup.
fn xml_leaf<'a>(text: &'a str, tag: &str) -> Option<&'a str> {
    let v = xml_section(text, tag)?;
    if v.contains('<') {
        None
    } else {
        Some(v.trim())
    }
}

/// Texts of the leaf `<item>v</item>` entries of a list section.
fn xml_items(section: &str) -> impl Iterator<Item = &str> {
    xml_sections(section, "item").filter(|v| !v.contains('<')).map(str::trim)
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
    fn db_xml() {
        let mut s = String::from(
            "<?xml version=\"1.0\"?>\n<DB class_id=\"0\">\n<distLSB_>0.4</distLSB_>\n<enabled_>\n<count>64</count>\n",
        );
        for i in 0..64 {
            s += if i < 32 { "<item>1</item>\n" } else { "<item>0</item>\n" };
        }
        s += "</enabled_>\n<minIntensity_>\n<count>64</count>\n<item_version>0</item_version>\n";
        for _ in 0..64 {
            s += "<item>5</item>\n";
        }
        s += "</minIntensity_>\n<points_ class_id=\"7\">\n<count>64</count>\n";
        for i in 0..64 {
            s += &format!(
                "<item><px object_id=\"_{i}\">\n<id_>{i}</id_>\n<rotCorrection_>-1.4</rotCorrection_>\n<vertCorrection_>{}</vertCorrection_>\n<distCorrection_>150</distCorrection_>\n<distCorrectionX_>160</distCorrectionX_>\n<distCorrectionY_>155</distCorrectionY_>\n<vertOffsetCorrection_>20</vertOffsetCorrection_>\n<horizOffsetCorrection_>2.6</horizOffsetCorrection_>\n<focalDistance_>1200</focalDistance_>\n<focalSlope_>1.4</focalSlope_>\n</px></item>\n",
                -25.0 + i as f32
            );
        }
        s += "</points_>\n</DB>\n";
        let c = Calibration::from_db_xml(&s).unwrap();
        assert_eq!(c.num_lasers(), 32);
        assert!((c.distance_resolution_m() - 0.004).abs() < 1e-7);
        let l = c.laser(1).unwrap();
        assert!((l.rot_correction - (-1.4f32).to_radians()).abs() < 1e-6);
        assert!((l.vert_correction - (-24.0f32).to_radians()).abs() < 1e-6);
        assert!((l.dist_correction - 1.5).abs() < 1e-6);
        assert!((l.dist_correction_x - 1.6).abs() < 1e-6);
        assert!((l.vert_offset_correction - 0.2).abs() < 1e-6);
        assert!((l.horiz_offset_correction - 0.026).abs() < 1e-6);
        assert!((l.focal_distance - 12.0).abs() < 1e-5);
        assert_eq!(l.min_intensity, 5);
        assert!(l.two_pt_correction_available);

        assert!(Calibration::from_db_xml("").is_err());
        assert!(Calibration::from_db_xml("<points_><px><id_>0</id_></px></points_>").is_err());
        assert!(Calibration::from_db_xml(&s.replace("<id_>3</id_>", "<id_>x</id_>")).is_err());
    }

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
