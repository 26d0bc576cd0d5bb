//! PCD files (PCL's point cloud format, v0.7): read `ascii` and `binary` data with fields x, y, z and the optional
//! intensity, ring and time; write `binary` with fields x y z intensity ring time.
//!
//! Field names recognised: `x`, `y`, `z` (required); `intensity`, `i` or `reflectance`; `ring`; `time` or `t`
//! (copied as a number, no unit change). Other fields are skipped. Types F (4 or 8 bytes), U and I (1, 2, 4 or 8
//! bytes) are accepted; for a field with COUNT > 1 the first element is used. `binary_compressed` is refused.

use std::io::Write;
use std::path::Path;

use super::{Point, PointCloud, ScanError};

/// The longest header accepted, bytes (a real header is a few hundred).
const MAX_HEADER_BYTES: usize = 64 * 1024;

/// Read a PCD file into `cloud` (cleared first). Returns the number of points read.
pub(crate) fn read(path: &Path, cloud: &mut PointCloud) -> Result<usize, ScanError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ScanError::Io { path: name.clone(), source })?;
    parse(&bytes, &name, cloud)
}

/// Parse the bytes of a PCD file into `cloud` (cleared first); `name` labels errors. On error the cloud is empty.
pub(crate) fn parse(bytes: &[u8], name: &str, cloud: &mut PointCloud) -> Result<usize, ScanError> {
    cloud.clear();
    let result = parse_into(bytes, name, cloud);
    if result.is_err() {
        cloud.clear();
    }
    result
}

/// Write `cloud` as a binary PCD with fields x y z intensity (F4) ring (U2) time (F4); ring and time are written
/// as 0 when the cloud does not carry them.
pub(crate) fn write(path: &Path, cloud: &PointCloud) -> Result<(), ScanError> {
    let name = path.display().to_string();
    let n = cloud.len();
    let mut bytes = Vec::with_capacity(512 + n * 22);
    bytes.extend_from_slice(
        format!(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity ring time\n\
             SIZE 4 4 4 4 2 4\nTYPE F F F F U F\nCOUNT 1 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\n\
             VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
        )
        .as_bytes(),
    );
    for p in cloud.points() {
        for v in [p.x, p.y, p.z, p.intensity] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&p.ring.to_le_bytes());
        bytes.extend_from_slice(&p.time.to_le_bytes());
    }
    let mut file = std::fs::File::create(path).map_err(|source| ScanError::Io { path: name.clone(), source })?;
    file.write_all(&bytes).map_err(|source| ScanError::Io { path: name, source })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Float,
    Unsigned,
    Signed,
}

/// One field of the header, located in a binary record and in an ASCII line.
#[derive(Debug, Clone, Copy)]
struct Field {
    kind: Kind,
    size: usize,
    /// Byte offset in a binary record.
    offset: usize,
    /// Token index in an ASCII line.
    token: usize,
}

/// Where the fields we keep are.
#[derive(Debug, Default)]
struct Layout {
    x: Option<Field>,
    y: Option<Field>,
    z: Option<Field>,
    intensity: Option<Field>,
    ring: Option<Field>,
    time: Option<Field>,
}

struct Header {
    layout: Layout,
    points: usize,
    binary: bool,
    /// Bytes per binary record.
    record: usize,
    /// Tokens per ASCII line.
    tokens: usize,
    /// Offset of the first data byte.
    data_start: usize,
}

fn parse_into(bytes: &[u8], name: &str, cloud: &mut PointCloud) -> Result<usize, ScanError> {
    let header = parse_header(bytes, name)?;
    let (Some(x), Some(y), Some(z)) = (header.layout.x, header.layout.y, header.layout.z) else {
        return Err(ScanError::format(name, "PCD lacks one of the fields x, y, z"));
    };
    if header.points > cloud.capacity() {
        return Err(ScanError::TooManyPoints {
            path: name.to_string(),
            points: header.points,
            capacity: cloud.capacity(),
        });
    }
    let layout = &header.layout;
    cloud.set_fields(layout.ring.is_some(), layout.time.is_some());
    let data = &bytes[header.data_start..];
    if header.binary {
        let needed = header
            .points
            .checked_mul(header.record)
            .ok_or_else(|| ScanError::format(name, "PCD point count overflows"))?;
        if data.len() < needed {
            return Err(ScanError::format(
                name,
                format!(
                    "binary data is {} bytes, {} points of {} bytes need {needed}",
                    data.len(),
                    header.points,
                    header.record
                ),
            ));
        }
        for (i, rec) in data.chunks_exact(header.record).take(header.points).enumerate() {
            let get = |f: Field| binary_value(rec, f);
            let point = make_point(get(x), get(y), get(z), layout, get).map_err(|r| point_error(name, i, r))?;
            let _ = cloud.push(point);
        }
    } else {
        let text = std::str::from_utf8(data).map_err(|_| ScanError::format(name, "ASCII data is not UTF-8"))?;
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let mut tokens: heapless::Vec<&str, 64> = heapless::Vec::new();
        for i in 0..header.points {
            let line = lines.next().ok_or_else(|| {
                ScanError::format(name, format!("ASCII data ends after {i} of {} points", header.points))
            })?;
            tokens.clear();
            for t in line.split_ascii_whitespace() {
                if tokens.push(t).is_err() {
                    break;
                }
            }
            if tokens.len() != header.tokens {
                return Err(point_error(name, i, format!("{} values, expected {}", tokens.len(), header.tokens)));
            }
            let mut bad = None;
            let mut get = |f: Field| match tokens[f.token].parse::<f64>() {
                Ok(v) => v,
                Err(_) => {
                    bad.get_or_insert(f.token);
                    f64::NAN
                }
            };
            let point = make_point(get(x), get(y), get(z), layout, get).map_err(|r| point_error(name, i, r))?;
            if let Some(t) = bad {
                return Err(point_error(name, i, format!("value {:?} is not a number", tokens[t])));
            }
            let _ = cloud.push(point);
        }
    }
    Ok(header.points)
}

fn point_error(name: &str, index: usize, reason: impl std::fmt::Display) -> ScanError {
    ScanError::format(name, format!("point {index}: {reason}"))
}

/// Build a point from its coordinates and the optional fields read through `get`.
fn make_point(x: f64, y: f64, z: f64, layout: &Layout, mut get: impl FnMut(Field) -> f64) -> Result<Point, String> {
    let mut point = Point::new(x as f32, y as f32, z as f32, 0.0);
    if let Some(f) = layout.intensity {
        point.intensity = get(f) as f32;
    }
    if let Some(f) = layout.ring {
        let ring = get(f);
        if !(0.0..=u16::MAX as f64).contains(&ring) || ring.fract() != 0.0 {
            return Err(format!("ring {ring} is not an integer in 0..=65535"));
        }
        point.ring = ring as u16;
    }
    if let Some(f) = layout.time {
        point.time = get(f) as f32;
    }
    Ok(point)
}

/// A field's value from a binary record (the record is long enough: the header checked the offsets).
fn binary_value(rec: &[u8], f: Field) -> f64 {
    let b = &rec[f.offset..f.offset + f.size];
    match (f.kind, f.size) {
        (Kind::Float, 4) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        (Kind::Float, _) => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        (Kind::Unsigned, 1) => b[0] as f64,
        (Kind::Unsigned, 2) => u16::from_le_bytes([b[0], b[1]]) as f64,
        (Kind::Unsigned, 4) => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        (Kind::Unsigned, _) => u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64,
        (Kind::Signed, 1) => b[0] as i8 as f64,
        (Kind::Signed, 2) => i16::from_le_bytes([b[0], b[1]]) as f64,
        (Kind::Signed, 4) => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        (Kind::Signed, _) => i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f64,
    }
}

fn parse_header(bytes: &[u8], name: &str) -> Result<Header, ScanError> {
    let mut names: Vec<&str> = Vec::new();
    let mut sizes: Vec<usize> = Vec::new();
    let mut types: Vec<&str> = Vec::new();
    let mut counts: Option<Vec<usize>> = None;
    let (mut width, mut height, mut points): (Option<usize>, Option<usize>, Option<usize>) = (None, None, None);
    let mut pos = 0;
    loop {
        if pos >= bytes.len() || pos > MAX_HEADER_BYTES {
            return Err(ScanError::format(name, "PCD header has no DATA line"));
        }
        let end = bytes[pos..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |e| pos + e);
        let line = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| ScanError::format(name, "PCD header is not text"))?
            .trim();
        pos = (end + 1).min(bytes.len());
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_ascii_whitespace();
        let key = words.next().unwrap_or_default().to_ascii_uppercase();
        let values: Vec<&str> = words.collect();
        let number = |v: &str| -> Result<usize, ScanError> {
            v.parse::<usize>().map_err(|_| ScanError::format(name, format!("{key}: {v:?} is not a count")))
        };
        let single = |values: &[&str]| -> Result<usize, ScanError> {
            match values {
                [v] => number(v),
                _ => Err(ScanError::format(name, format!("{key} needs one value"))),
            }
        };
        match key.as_str() {
            "FIELDS" => names = values.clone(),
            "SIZE" => sizes = values.iter().map(|v| number(v)).collect::<Result<_, _>>()?,
            "TYPE" => types = values.clone(),
            "COUNT" => counts = Some(values.iter().map(|v| number(v)).collect::<Result<_, _>>()?),
            "WIDTH" => width = Some(single(&values)?),
            "HEIGHT" => height = Some(single(&values)?),
            "POINTS" => points = Some(single(&values)?),
            "DATA" => {
                let binary = match values.first().map(|v| v.to_ascii_lowercase()).as_deref() {
                    Some("ascii") => false,
                    Some("binary") => true,
                    Some("binary_compressed") => {
                        return Err(ScanError::format(name, "DATA binary_compressed is not supported"))
                    }
                    other => return Err(ScanError::format(name, format!("unknown DATA kind {other:?}"))),
                };
                let counts = counts.unwrap_or_else(|| vec![1; names.len()]);
                return finish_header(name, &names, &sizes, &types, &counts, (width, height, points), binary, pos);
            }
            _ => {} // VERSION, VIEWPOINT and unknown keys do not change how points are read.
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn finish_header(
    name: &str,
    names: &[&str],
    sizes: &[usize],
    types: &[&str],
    counts: &[usize],
    (width, height, points): (Option<usize>, Option<usize>, Option<usize>),
    binary: bool,
    data_start: usize,
) -> Result<Header, ScanError> {
    if names.is_empty() || sizes.len() != names.len() || types.len() != names.len() || counts.len() != names.len() {
        return Err(ScanError::format(
            name,
            format!(
                "PCD header lists {} FIELDS, {} SIZE, {} TYPE and {} COUNT values; they must match",
                names.len(),
                sizes.len(),
                types.len(),
                counts.len()
            ),
        ));
    }
    let from_dims = match (width, height) {
        (Some(w), Some(h)) => {
            Some(w.checked_mul(h).ok_or_else(|| ScanError::format(name, "WIDTH x HEIGHT overflows"))?)
        }
        (Some(w), None) => Some(w),
        _ => None,
    };
    let points = match (points, from_dims) {
        (Some(p), Some(d)) if p != d => {
            return Err(ScanError::format(name, format!("POINTS {p} disagrees with WIDTH x HEIGHT = {d}")))
        }
        (Some(p), _) | (None, Some(p)) => p,
        (None, None) => return Err(ScanError::format(name, "PCD header has neither POINTS nor WIDTH")),
    };
    let mut layout = Layout::default();
    let (mut offset, mut token) = (0usize, 0usize);
    for i in 0..names.len() {
        let (size, count) = (sizes[i], counts[i]);
        let kind = match (types[i].to_ascii_uppercase().as_str(), size) {
            ("F", 4 | 8) => Kind::Float,
            ("U", 1 | 2 | 4 | 8) => Kind::Unsigned,
            ("I", 1 | 2 | 4 | 8) => Kind::Signed,
            (t, s) => return Err(ScanError::format(name, format!("field {}: unsupported type {t}{s}", names[i]))),
        };
        if count == 0 || count > 64 {
            return Err(ScanError::format(name, format!("field {}: COUNT {count} outside 1..=64", names[i])));
        }
        let field = Field { kind, size, offset, token };
        let slot = match names[i].to_ascii_lowercase().as_str() {
            "x" => Some(&mut layout.x),
            "y" => Some(&mut layout.y),
            "z" => Some(&mut layout.z),
            "intensity" | "i" | "reflectance" => Some(&mut layout.intensity),
            "ring" => Some(&mut layout.ring),
            "time" | "t" => Some(&mut layout.time),
            _ => None,
        };
        if let Some(slot) = slot {
            if slot.is_some() {
                return Err(ScanError::format(name, format!("field {} appears twice", names[i])));
            }
            *slot = Some(field);
        }
        offset += size * count;
        token += count;
    }
    if token > 64 {
        return Err(ScanError::format(name, format!("{token} values per point; at most 64 are supported")));
    }
    Ok(Header { layout, points, binary, record: offset, tokens: token, data_start })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud() -> PointCloud {
        PointCloud::with_capacity(16)
    }

    #[test]
    fn ascii_with_optional_fields_and_extra_field() {
        let text = "# comment\nVERSION 0.7\nFIELDS x y z intensity ring time rgb\nSIZE 4 4 4 4 2 4 4\n\
                    TYPE F F F F U F F\nCOUNT 1 1 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n\
                    POINTS 2\nDATA ascii\n1.5 -2 3 10 5 0.25 0\nnan 0 0 0 31 0.5 0\n";
        let mut c = cloud();
        assert_eq!(parse(text.as_bytes(), "t", &mut c).unwrap(), 2);
        assert!(c.has_ring() && c.has_time());
        let p = c.points()[0];
        assert_eq!((p.x, p.y, p.z, p.intensity, p.ring, p.time), (1.5, -2.0, 3.0, 10.0, 5, 0.25));
        assert!(c.points()[1].x.is_nan());
        assert_eq!(c.points()[1].ring, 31);
    }

    #[test]
    fn binary_xyz_only_and_types() {
        let mut bytes = b"FIELDS x y z ring\nSIZE 4 8 2 1\nTYPE F F I U\nWIDTH 1\nHEIGHT 1\nDATA binary\n".to_vec();
        bytes.extend(1.0f32.to_le_bytes());
        bytes.extend((-2.5f64).to_le_bytes());
        bytes.extend((-3i16).to_le_bytes());
        bytes.push(7);
        let mut c = cloud();
        assert_eq!(parse(&bytes, "t", &mut c).unwrap(), 1);
        let p = c.points()[0];
        assert_eq!((p.x, p.y, p.z, p.ring), (1.0, -2.5, -3.0, 7));
        assert!(c.has_ring() && !c.has_time());
    }

    #[test]
    fn write_read_round_trip() {
        let dir = std::env::temp_dir().join(format!("pcd-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.pcd");
        let mut c = cloud();
        c.set_fields(true, true);
        c.push(Point { x: 1.0, y: 2.0, z: 3.0, intensity: 4.0, ring: 5, time: 6.0 }).unwrap();
        c.push(Point { x: -1.0, y: -2.0, z: -3.0, intensity: 0.0, ring: 65535, time: 1e-6 }).unwrap();
        write(&path, &c).unwrap();
        let mut back = cloud();
        assert_eq!(read(&path, &mut back).unwrap(), 2);
        assert_eq!(back, c);
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn hostile_headers_and_truncation_are_errors() {
        let cases: &[&[u8]] = &[
            b"",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\n",
            b"FIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nDATA ascii\n1 2\n",
            b"FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3\n",
            b"FIELDS x y z\nSIZE 4 4 3\nTYPE F F F\nWIDTH 1\nDATA binary\n",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nPOINTS 3\nDATA ascii\n",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 18446744073709551615\nHEIGHT 2\nDATA binary\n",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nDATA binary\n\x00\x00\x00\x00",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nDATA ascii\n1 2 3\n",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 x\n",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n1 2 3 4\n",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA binary_compressed\n",
            b"FIELDS x y z ring\nSIZE 4 4 4 4\nTYPE F F F F\nWIDTH 1\nDATA ascii\n1 2 3 -1\n",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 0\nWIDTH 1\nDATA ascii\n1 2 3\n",
            b"FIELDS x x y z\nSIZE 4 4 4 4\nTYPE F F F F\nWIDTH 1\nDATA ascii\n1 1 2 3\n",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n\xff\xfe\n",
        ];
        for (i, bytes) in cases.iter().enumerate() {
            let mut c = cloud();
            let res = parse(bytes, "t", &mut c);
            assert!(matches!(res, Err(ScanError::Format { .. })), "case {i}: {res:?}");
            assert!(c.is_empty(), "case {i}");
        }
        let many = b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 17\nDATA binary\n";
        assert!(matches!(parse(many, "t", &mut cloud()), Err(ScanError::TooManyPoints { points: 17, .. })));
    }

    #[test]
    fn every_truncation_of_a_valid_file_is_handled() {
        let dir = std::env::temp_dir().join(format!("pcd-trunc-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.pcd");
        let mut c = cloud();
        c.push(Point::new(1.0, 2.0, 3.0, 4.0)).unwrap();
        c.push(Point::new(5.0, 6.0, 7.0, 8.0)).unwrap();
        write(&path, &c).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        for len in 0..bytes.len() {
            assert!(parse(&bytes[..len], "t", &mut cloud()).is_err(), "truncated to {len}");
        }
        assert_eq!(parse(&bytes, "t", &mut cloud()).unwrap(), 2);
        std::fs::remove_dir_all(dir).unwrap();
    }
}
