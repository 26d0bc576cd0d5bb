//! The map file rejects every corruption and every truncation with a clear error.

use bevplace_edge::bev::BevImage;
use bevplace_edge::map::DistanceMapping;
use bevplace_edge::map::{build_map, BuildInput, Encoding, GeodeticOrigin, Map, MapBody, MapError, MapQuery};
use bevplace_edge::model::Descriptor;

fn small_map(encoding: Encoding) -> MapBody {
    build_small(encoding, None, |_| {}).unwrap()
}

/// A small map of 24 entries (descriptors projected onto `dims` axes), its descriptors changed by
/// `tamper` before building.
fn build_small(
    encoding: Encoding,
    dims: Option<usize>,
    tamper: impl FnOnce(&mut Vec<Descriptor>),
) -> Result<MapBody, String> {
    let positions: Vec<[f64; 2]> = (0..24).map(|i| [i as f64 * 1.5, (i as f64 * 0.3).sin() * 4.0]).collect();
    let mut descriptors: Vec<Descriptor> = (0..24)
        .map(|i| {
            let v: Vec<f32> = (0..16).map(|k| ((i as f32 * 0.2 + k as f32) * 0.7).sin()).collect();
            let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
            Descriptor::from_values(v.iter().map(|x| x / n).collect())
        })
        .collect();
    tamper(&mut descriptors);
    let images: Vec<BevImage> = (0..24)
        .map(|i| {
            let mut image = BevImage::zeros(31, 31);
            image.pixels_mut()[i * 37 % 961] = 26 + i as u8;
            image.pixels_mut()[(i * 101 + 5) % 961] = 255;
            image
        })
        .collect();
    let input = BuildInput {
        positions: &positions,
        z_yaw: None,
        descriptors: &descriptors,
        images: &images,
        encoding,
        dims,
        model_sha256: [7; 32],
        projection: Some(bevplace_edge::bev::BevParams::default()),
        frame: "test".into(),
        origin: Some(GeodeticOrigin { lat_deg: 48.1, lon_deg: 11.5, alt_m: 520.0, heading_deg: 0.0 }),
        reference_radius_m: 5.0,
        built_by: "tests/it/map_file.rs".into(),
    };
    build_map(&input).map(|(body, _)| body)
}

#[test]
fn round_trip_every_encoding() {
    for enc in [Encoding::F32, Encoding::F16, Encoding::Int8] {
        for dims in [None, Some(4)] {
            let body = build_small(enc, dims, |_| {}).unwrap();
            assert_eq!(body.header.stored_dim(), dims.unwrap_or(16));
            let bytes = body.to_bytes().unwrap();
            assert_eq!(MapBody::from_bytes(&bytes, "mem").unwrap(), body);
        }
    }
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("mapfile-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A map read from a file keeps its images in the file; they decode to what was built, and
/// distances through the stored projection are those of the projected descriptors.
#[test]
fn a_loaded_map_reads_its_images_from_the_file() {
    let body = build_small(Encoding::F32, Some(4), |_| {}).unwrap();
    let dir = temp_dir("load");
    let path = dir.join("m.map");
    body.write(&path).unwrap();
    let map = Map::load(&path, Some(&[7; 32])).unwrap();
    assert_eq!(map.images().resident_bytes(), 8 * 25, "only the offsets are in memory");
    let side = map.images().side();
    let (mut a, mut b) = (BevImage::zeros(side, side), BevImage::zeros(side, side));
    let mut stream = Vec::with_capacity(map.images().max_stream_len());
    for i in 0..24 {
        map.images().decode_into(i, &mut stream, &mut a).unwrap();
        body.images.decode_into(i, &mut Vec::new(), &mut b).unwrap();
        assert_eq!(a, b, "image {i}");
    }
    let query: Vec<f32> = (0..16).map(|k| ((2.1 + k as f32) * 0.7).sin() / 2.9).collect();
    let mut out = Vec::new();
    map.distances_squared(&query, &mut MapQuery::for_map(&map), &mut out);
    let (projected, residual) =
        body.header.compression.as_ref().unwrap().project_descriptor(&Descriptor::from_values(query));
    for (i, d) in out.iter().enumerate() {
        let want = projected.distance_squared(&body.descriptors.decode(i, 4)) + residual + body.residuals[i];
        assert!((d - want).abs() <= 1e-4 * want.max(1e-3), "entry {i}: {d} vs {want}");
    }
    // Written again from the file-backed body: the same bytes.
    assert_eq!(MapBody::read(&path).unwrap().to_bytes().unwrap(), body.to_bytes().unwrap());
    std::fs::remove_dir_all(dir).unwrap();
}

/// A NaN, all-zero or unnormalised descriptor is not built into a map (as a descriptor cache filled
/// by an older build could hold).
#[test]
fn descriptors_that_are_not_finite_unit_vectors_are_refused() {
    type Tamper = fn(&mut Vec<Descriptor>);
    let cases: [(&str, Tamper); 3] = [
        ("NaN", |d| d[3].values_mut()[5] = f32::NAN),
        ("zeros", |d| d[7] = Descriptor::zeros(16)),
        ("unnormalised", |d| d[0].values_mut().iter_mut().for_each(|v| *v *= 2.0)),
    ];
    for (name, tamper) in cases {
        let err = build_small(Encoding::F32, None, tamper).err().unwrap_or_else(|| panic!("{name}: map built"));
        println!("{name}: {err}");
        assert!(err.contains("not a valid descriptor"), "{name}: {err}");
    }
}

/// Descriptors that do not spread (one descriptor for every scan, or nearly) build no map: their
/// feature distances say nothing about where a scan is (docs/map.md, "Descriptor spread").
#[test]
fn descriptors_that_do_not_spread_are_refused() {
    let spread = |d: &Vec<Descriptor>| {
        let pairs: Vec<f32> =
            (0..d.len()).flat_map(|i| (0..i).map(move |j| (i, j))).map(|(i, j)| d[i].distance_squared(&d[j])).collect();
        let mut pairs: Vec<f32> = pairs.into_iter().map(f32::sqrt).collect();
        pairs.sort_by(f32::total_cmp);
        pairs[pairs.len() / 2]
    };
    let mut own = 0.0;
    build_small(Encoding::F32, None, |d| own = spread(d)).unwrap();
    println!("the small map's own spread: {own:.3}");
    type Tamper = fn(&mut Vec<Descriptor>);
    let cases: [(&str, Tamper, &str); 2] = [
        ("one descriptor", |d| d.iter_mut().for_each(|x| *x = d0(16)), "is 0.0000"),
        ("nearly one", |d| d.iter_mut().enumerate().for_each(|(i, x)| *x = near_d0(16, i, 0.02)), "at least 0.1"),
    ];
    for (name, tamper, says) in cases {
        for dims in [None, Some(4)] {
            let err = build_small(Encoding::Int8, dims, tamper).err().unwrap_or_else(|| panic!("{name}: map built"));
            println!("{name}, dims {dims:?}: {err}");
            assert!(err.contains("do not spread") && err.contains(says) && err.contains("no map written"), "{err}");
        }
    }
}

/// The unit vector along the first axis.
fn d0(dim: usize) -> Descriptor {
    Descriptor::from_values((0..dim).map(|k| if k == 0 { 1.0 } else { 0.0 }).collect())
}

/// [`d0`] moved by `by` along axis `1 + i % (dim - 1)`, normalised.
fn near_d0(dim: usize, i: usize, by: f32) -> Descriptor {
    let mut v = d0(dim).values().to_vec();
    v[1 + i % (dim - 1)] = by;
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    Descriptor::from_values(v.iter().map(|x| x / n).collect())
}

/// Both readers (bytes in memory, and a file whose images stay on disk) reject every corruption of a
/// projected map.
#[test]
fn every_flipped_byte_of_a_file_is_rejected() {
    let bytes = build_small(Encoding::Int8, Some(3), |_| {}).unwrap().to_bytes().unwrap();
    let dir = temp_dir("flip");
    let path = dir.join("bad.map");
    for i in 0..bytes.len() {
        let mut bad = bytes.clone();
        bad[i] ^= 0x10;
        std::fs::write(&path, &bad).unwrap();
        match MapBody::read(&path) {
            Err(MapError::Invalid { reason, .. }) => assert!(!reason.is_empty()),
            other => panic!("byte {i} ^ 0x10 was not rejected from the file: {other:?}"),
        }
    }
    for len in (0..bytes.len()).step_by(7) {
        std::fs::write(&path, &bytes[..len]).unwrap();
        assert!(MapBody::read(&path).is_err(), "file truncated to {len} bytes accepted");
    }
    std::fs::write(&path, &bytes).unwrap();
    assert!(MapBody::read(&path).is_ok());
    println!("{} bytes: every flipped byte rejected from the file", bytes.len());
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn every_flipped_byte_and_every_truncation_is_rejected() {
    let bytes = build_small(Encoding::Int8, Some(3), |_| {}).unwrap().to_bytes().unwrap();
    let mut rejected = 0;
    for i in 0..bytes.len() {
        for mask in [0x01u8, 0xFF] {
            let mut bad = bytes.clone();
            bad[i] ^= mask;
            match MapBody::from_bytes(&bad, "corrupt") {
                Err(MapError::Invalid { reason, .. }) => {
                    assert!(!reason.is_empty());
                    rejected += 1;
                }
                other => panic!("byte {i} ^ {mask:#x} was not rejected: {other:?}"),
            }
        }
    }
    for len in 0..bytes.len() {
        assert!(MapBody::from_bytes(&bytes[..len], "short").is_err(), "truncation to {len} bytes accepted");
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(MapBody::from_bytes(&longer, "long").is_err());
    println!("{} bytes: all {rejected} single-byte corruptions and {} truncations rejected", bytes.len(), bytes.len());
}

#[test]
fn map_of_another_model_is_refused() {
    let dir = std::env::temp_dir().join(format!("mapfile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("m.map");
    small_map(Encoding::F32).write(&path).unwrap();
    assert!(Map::load(&path, Some(&[7; 32])).is_ok());
    let err = Map::load(&path, Some(&[8; 32])).err().expect("another model");
    assert!(matches!(err, MapError::ModelMismatch { .. }), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn invalid_content_behind_a_valid_checksum_is_rejected() {
    let mut body = small_map(Encoding::F32);
    body.entries[3].mapping = DistanceMapping { alpha: -1.0, beta: 1.0, gamma: 1.0 };
    let bytes = body.to_bytes().unwrap();
    assert!(MapBody::from_bytes(&bytes, "semantic").is_err());
}

#[test]
fn a_map_of_the_previous_format_is_refused_with_how_to_rebuild_it() {
    for version in [1u16, 3] {
        let mut bytes = small_map(Encoding::Int8).to_bytes().unwrap();
        bytes[8..10].copy_from_slice(&version.to_le_bytes());
        let err = MapBody::from_bytes(&bytes, "old.map").expect_err("an old map").to_string();
        assert!(err.contains(&format!("format version {version}")) && err.contains("map build"), "{err}");
        let dir = temp_dir(&format!("v{version}"));
        std::fs::write(dir.join("old.map"), &bytes).unwrap();
        let err = Map::load(&dir.join("old.map"), None).err().expect("an old map file").to_string();
        assert!(err.contains(&format!("format version {version}")) && err.contains("map build"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}

/// A projection of the wrong size or with a non-finite value behind a valid checksum is refused.
#[test]
fn an_inconsistent_projection_is_rejected() {
    let body = build_small(Encoding::F32, Some(4), |_| {}).unwrap();
    let mut wrong_input = body.clone();
    wrong_input.header.descriptor_dim = 15;
    assert!(MapBody::from_bytes(&wrong_input.to_bytes().unwrap(), "dim").is_err());
    let mut unprojected = body.clone();
    unprojected.header.compression = None;
    assert!(MapBody::from_bytes(&unprojected.to_bytes().unwrap(), "unprojected").is_err());
    let mut negative = body.clone();
    negative.residuals[2] = -1.0;
    assert!(MapBody::from_bytes(&negative.to_bytes().unwrap(), "residual").is_err());
    let mut missing = body;
    missing.residuals.pop();
    assert!(MapBody::from_bytes(&missing.to_bytes().unwrap(), "residuals").is_err());
}

#[test]
fn the_projection_is_checked_and_an_invalid_one_is_rejected() {
    use bevplace_edge::bev::BevParams;
    let map = Map::from_body(small_map(Encoding::F32), 0, "mem").unwrap();
    assert!(map.check_projection(&BevParams::default(), "mem").is_ok());
    let err = map.check_projection(&BevParams::kitti_published_images(), "mem").err().unwrap().to_string();
    assert!(err.contains("preset published-facts") && err.contains("preset kitti-published"), "{err}");
    let mut body = small_map(Encoding::F32);
    body.header.projection = Some(BevParams { cell_size: -1.0, ..BevParams::default() });
    assert!(MapBody::from_bytes(&body.to_bytes().unwrap(), "bad projection").is_err());
    let mut unstated = small_map(Encoding::F32);
    unstated.header.projection = None;
    let map = Map::from_body(unstated, 0, "mem").unwrap();
    assert!(map.check_projection(&BevParams::default(), "mem").unwrap_err().to_string().contains("unstated"));
}
