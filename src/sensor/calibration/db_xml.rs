//! The Velodyne / VeloView `db.xml` calibration (a boost serialization archive), read with
//! `roxmltree`.
//!
//! Why a crate rather than the substring search that was here before (measured on x86_64
//! against it, with `saphyr` replacing the YAML parser at the same time; see [`super::yaml`]):
//! - results: the same lasers and distance resolution, bit for bit, from all 14 loadable db.xml
//!   files in `../shared/datasets/velodyne/calib/`, and the same two rejected (an empty file;
//!   VeloView's VLS-128.xml, which lists laser id 68 twice);
//! - `bevplace-edge` binary: about 80 kB of the +261,064 bytes (stripped) the two crates add;
//! - 0.55 ms instead of 0.41 ms per file, once at start-up.
//!
//! In return: real XML (comments, CDATA, entities, attributes) and errors at their line. Of the
//! candidates, `quick-xml` streams events; a read-only tree (`roxmltree`) fits a file read once.

use roxmltree::{Document, Node, ParsingOptions};

use super::{to_intensity, Calibration, CalibrationError, LaserCorrection};

impl Calibration {
    /// Parses a Velodyne / VeloView `db.xml` (boost serialization archive).
    /// Only lasers marked enabled in `<enabled_>` are kept (all if the list is absent).
    pub(crate) fn from_db_xml(text: &str) -> Result<Calibration, CalibrationError> {
        // The archives start with `<!DOCTYPE boost_serialization>`.
        let options = ParsingOptions { allow_dtd: true, ..ParsingOptions::default() };
        let doc = Document::parse_with_options(text, options)
            .map_err(|e| CalibrationError::Syntax { line: e.pos().row as usize, message: e.to_string() })?;
        let line = |n: Node| doc.text_pos_at(n.range().start).row as usize;
        // The number in a leaf element; `None` for an element with children.
        let number = |n: Node| -> Result<Option<f32>, CalibrationError> {
            if n.children().any(|c| c.is_element()) {
                return Ok(None);
            }
            let text = n.text().unwrap_or("").trim();
            match text.parse::<f64>() {
                Ok(v) => Ok(Some(v as f32)),
                Err(_) => Err(CalibrationError::Syntax { line: line(n), message: format!("not a number: `{text}`") }),
            }
        };
        let root = doc.root();
        let points = first(root, "points_")
            .ok_or_else(|| CalibrationError::Syntax { line: 0, message: "no <points_>".into() })?;
        let resolution = match first(root, "distLSB_") {
            Some(n) => number(n)?.map_or(0.002, |v| v / 100.0),
            None => 0.002,
        };
        let list = |tag: &str| -> Result<Option<Vec<f32>>, CalibrationError> {
            let Some(section) = first(root, tag) else { return Ok(None) };
            let mut values = Vec::new();
            for item in section.children().filter(|c| c.has_tag_name("item")) {
                values.extend(number(item)?);
            }
            Ok(Some(values))
        };
        let enabled = list("enabled_")?;
        let min_int = list("minIntensity_")?;
        let max_int = list("maxIntensity_")?;

        let mut lasers = Vec::new();
        for (index, px) in points.descendants().filter(|n| n.has_tag_name("px")).enumerate() {
            let get = |tag: &'static str| -> Result<Option<f32>, CalibrationError> {
                first(px, tag).map_or(Ok(None), number)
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
                to_intensity(v).map_err(|message| CalibrationError::Syntax { line: line(px), message })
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

/// The first element named `tag` at or below `node`, in document order.
fn first<'a, 'input>(node: Node<'a, 'input>, tag: &str) -> Option<Node<'a, 'input>> {
    node.descendants().find(|n| n.has_tag_name(tag))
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
        let line = s[..s.find("<id_>3</id_>").unwrap()].lines().count() + 1;
        match Calibration::from_db_xml(&s.replace("<id_>3</id_>", "<id_>x</id_>")) {
            Err(CalibrationError::Syntax { line: l, message }) => {
                assert_eq!((l, message.as_str()), (line, "not a number: `x`"));
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            Calibration::from_db_xml(&s.replace("</points_>", "")),
            Err(CalibrationError::Syntax { line: 2.., .. })
        ));
        assert!(matches!(Calibration::from_db_xml("\u{0}<<>>garbage"), Err(CalibrationError::Syntax { .. })));
    }
}
