//! The ROS `velodyne_pointcloud` calibration YAML.
//!
//! A small hand parser for the flat subset these files use: top-level `key: value` pairs and a
//! `lasers:` list whose items are either flow mappings (`- {a: 1, b: 2}`, possibly spanning
//! lines) or block mappings (`- a: 1` then indented `b: 2`). Comments start with `#`.

use super::{parse_f32, to_intensity, Calibration, CalibrationError, LaserCorrection};

impl Calibration {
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
}
