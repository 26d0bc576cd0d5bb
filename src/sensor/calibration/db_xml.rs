//! The Velodyne / VeloView `db.xml` calibration (a boost serialization archive).

use super::{parse_f32, to_intensity, Calibration, CalibrationError, LaserCorrection};

impl Calibration {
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
}
