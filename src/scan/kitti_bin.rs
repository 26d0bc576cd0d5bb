//! KITTI velodyne scans: little-endian float32 records of x, y, z, reflectance (16 bytes each), no header.

use std::io::Write;
use std::path::Path;

use super::{Point, PointCloud, ScanError};

/// Bytes per point record.
pub(crate) const RECORD_BYTES: usize = 16;

/// Read a `.bin` scan into `cloud` (cleared first). Returns the number of points read.
pub fn read(path: &Path, cloud: &mut PointCloud) -> Result<usize, ScanError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ScanError::Io { path: name.clone(), source })?;
    parse(&bytes, &name, cloud)
}

/// Parse the bytes of a `.bin` scan into `cloud` (cleared first); `name` labels errors. A length that is not a
/// multiple of 16 bytes, or more points than the cloud's capacity, is an error and leaves the cloud empty.
pub(crate) fn parse(bytes: &[u8], name: &str, cloud: &mut PointCloud) -> Result<usize, ScanError> {
    cloud.clear();
    if !bytes.len().is_multiple_of(RECORD_BYTES) {
        return Err(ScanError::format(
            name,
            format!(
                "{} bytes is not a multiple of {RECORD_BYTES} (x, y, z, reflectance as float32); {} bytes left over",
                bytes.len(),
                bytes.len() % RECORD_BYTES
            ),
        ));
    }
    let points = bytes.len() / RECORD_BYTES;
    if points > cloud.capacity() {
        return Err(ScanError::TooManyPoints { path: name.to_string(), points, capacity: cloud.capacity() });
    }
    for record in bytes.chunks_exact(RECORD_BYTES) {
        let f = |i: usize| f32::from_le_bytes([record[i], record[i + 1], record[i + 2], record[i + 3]]);
        // Capacity was checked above, so this cannot fail.
        let _ = cloud.push(Point::new(f(0), f(4), f(8), f(12)));
    }
    Ok(points)
}

/// Write `cloud` as a KITTI `.bin` scan (ring and time are not part of the format and are dropped).
pub fn write(path: &Path, cloud: &PointCloud) -> Result<(), ScanError> {
    let name = path.display().to_string();
    let mut bytes = Vec::with_capacity(cloud.len() * RECORD_BYTES);
    for p in cloud.points() {
        for v in [p.x, p.y, p.z, p.intensity] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    let mut file = std::fs::File::create(path).map_err(|source| ScanError::Io { path: name.clone(), source })?;
    file.write_all(&bytes).map_err(|source| ScanError::Io { path: name, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(v: [f32; 4]) -> Vec<u8> {
        v.iter().flat_map(|f| f.to_le_bytes()).collect()
    }

    #[test]
    fn parses_records_in_order() {
        let mut bytes = record([1.0, -2.0, 3.5, 0.25]);
        bytes.extend(record([f32::NAN, 0.0, 0.0, 1.0]));
        let mut cloud = PointCloud::with_capacity(4);
        assert_eq!(parse(&bytes, "t", &mut cloud).unwrap(), 2);
        assert_eq!(cloud.points()[0], Point::new(1.0, -2.0, 3.5, 0.25));
        assert!(cloud.points()[1].x.is_nan());
        assert!(!cloud.has_ring() && !cloud.has_time());
    }

    #[test]
    fn rejects_partial_record() {
        let mut bytes = record([1.0, 2.0, 3.0, 4.0]);
        bytes.extend_from_slice(&[0, 0, 0]);
        let mut cloud = PointCloud::with_capacity(4);
        let err = parse(&bytes, "t.bin", &mut cloud).unwrap_err();
        assert!(matches!(err, ScanError::Format { .. }));
        assert!(err.to_string().contains("19 bytes is not a multiple of 16"), "{err}");
        assert!(cloud.is_empty());
    }

    #[test]
    fn empty_file_is_empty_cloud_and_overflow_is_refused() {
        let mut cloud = PointCloud::with_capacity(1);
        assert_eq!(parse(&[], "t", &mut cloud).unwrap(), 0);
        let bytes = [record([0.0; 4]), record([0.0; 4])].concat();
        assert!(matches!(parse(&bytes, "t", &mut cloud), Err(ScanError::TooManyPoints { points: 2, .. })));
        assert!(cloud.is_empty());
    }

    #[test]
    fn write_read_round_trip() {
        let dir = std::env::temp_dir().join(format!("kitti-bin-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.bin");
        let mut cloud = PointCloud::with_capacity(3);
        cloud.push(Point::new(1.0, 2.0, 3.0, 0.5)).unwrap();
        cloud.push(Point::new(-1.0, -2.0, -3.0, 0.0)).unwrap();
        write(&path, &cloud).unwrap();
        let mut back = PointCloud::with_capacity(3);
        assert_eq!(read(&path, &mut back).unwrap(), 2);
        assert_eq!(back, cloud);
        assert!(matches!(read(&dir.join("missing.bin"), &mut back), Err(ScanError::Io { .. })));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
