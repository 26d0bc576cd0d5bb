//! Packet -> points -> BEV makes no heap allocation per packet or per completed scan once warm.

use std::path::PathBuf;

use bevplace_edge::bev::{BevParams, BevProjector};
use bevplace_edge::scan::{fill_from_sensor, PointCloud};
use bevplace_edge::sensor::{
    AssemblerConfig, Calibration, Capture, Decoder, DecoderConfig, PayloadSource, ScanAssembler, SensorModel,
};

use crate::{allocations, alone};

#[test]
fn steady_state_packet_to_bev_does_not_allocate() {
    let _alone = alone();
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/demo/sim-vlp16.pcap");
    let mut capture = Capture::open(&path, bevplace_edge::sensor::DATA_PORT).expect("the shipped demo capture");
    let mut payloads = Vec::new();
    while let Some(received) = capture.next_payload().expect("demo capture reads") {
        payloads.push(received.payload.to_vec());
    }
    let model = SensorModel::Vlp16;
    let decoder = Decoder::new(model, Calibration::builtin(model).unwrap(), DecoderConfig::default()).unwrap();
    let config = AssemblerConfig::for_model(model);
    let mut assembler = ScanAssembler::new(decoder, config);
    let mut cloud = PointCloud::with_capacity(config.max_points);
    let mut projector = BevProjector::new(BevParams::default(), config.max_points).unwrap();
    let (mut scans, mut packets_after_warmup, mut allocations_after_warmup) = (0usize, 0usize, 0usize);
    let mut nonzero = 0usize;
    for payload in &payloads {
        let before = allocations();
        if let Some(scan) = assembler.push(payload) {
            fill_from_sensor(scan.points, &mut cloud);
            projector.project(cloud.points());
            nonzero = projector.image().pixels().iter().filter(|&&p| p > 0).count();
            scans += 1;
        }
        let after = allocations();
        if scans >= 2 {
            packets_after_warmup += 1;
            allocations_after_warmup += after - before;
        }
    }
    println!("{scans} scans; after the first two: {packets_after_warmup} packets, {allocations_after_warmup} allocations; last BEV {nonzero} non-zero cells");
    assert!(scans >= 6, "expected several revolutions, got {scans}");
    assert!(nonzero > 100, "the BEV image is implausibly empty");
    assert_eq!(allocations_after_warmup, 0);
}
