//! The map file rejects every corruption and every truncation with a clear error.

use bevplace_edge::bev::BevImage;
use bevplace_edge::map::DistanceMapping;
use bevplace_edge::map::{build_map, BuildInput, Encoding, GeodeticOrigin, Map, MapBody, MapError};
use bevplace_edge::model::Descriptor;

fn small_map(encoding: Encoding) -> MapBody {
    build_small(encoding, |_| {}).unwrap()
}

/// A small map of 24 entries, its descriptors changed by `tamper` before building.
fn build_small(encoding: Encoding, tamper: impl FnOnce(&mut Vec<Descriptor>)) -> Result<MapBody, String> {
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
        model_sha256: [7; 32],
        projection: Some(bevplace_edge::bev::BevParams::default()),
        frame: "test".into(),
        origin: Some(GeodeticOrigin { lat_deg: 48.1, lon_deg: 11.5, alt_m: 520.0, heading_deg: 0.0 }),
        reference_radius_m: 5.0,
        built_by: "tests/map_file.rs".into(),
    };
    build_map(&input).map(|(body, _)| body)
}

#[test]
fn round_trip_every_encoding() {
    for enc in [Encoding::F32, Encoding::F16, Encoding::Int8] {
        let body = small_map(enc);
        let bytes = body.to_bytes().unwrap();
        assert_eq!(MapBody::from_bytes(&bytes, "mem").unwrap(), body);
    }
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
        let err = build_small(Encoding::F32, tamper).err().unwrap_or_else(|| panic!("{name}: map built"));
        println!("{name}: {err}");
        assert!(err.contains("not a valid descriptor"), "{name}: {err}");
    }
}

#[test]
fn every_flipped_byte_and_every_truncation_is_rejected() {
    let bytes = small_map(Encoding::Int8).to_bytes().unwrap();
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
    let mut bytes = small_map(Encoding::Int8).to_bytes().unwrap();
    bytes[8..10].copy_from_slice(&1u16.to_le_bytes());
    let err = MapBody::from_bytes(&bytes, "old.map").expect_err("a version 1 map").to_string();
    assert!(err.contains("format version 1") && err.contains("map build"), "{err}");
}

#[test]
fn the_projection_is_checked_and_an_invalid_one_is_rejected() {
    use bevplace_edge::bev::BevParams;
    let map = Map::from_body(small_map(Encoding::F32), 0, "mem").unwrap();
    assert!(map.check_projection(&BevParams::default(), "mem").is_ok());
    let err = map.check_projection(&BevParams::kitti_published_images(), "mem").err().unwrap().to_string();
    assert!(err.contains("preset default") && err.contains("preset kitti-published"), "{err}");
    let mut body = small_map(Encoding::F32);
    body.header.projection = Some(BevParams { cell_size: -1.0, ..BevParams::default() });
    assert!(MapBody::from_bytes(&body.to_bytes().unwrap(), "bad projection").is_err());
    let mut unstated = small_map(Encoding::F32);
    unstated.header.projection = None;
    let map = Map::from_body(unstated, 0, "mem").unwrap();
    assert!(map.check_projection(&BevParams::default(), "mem").unwrap_err().to_string().contains("unstated"));
}
