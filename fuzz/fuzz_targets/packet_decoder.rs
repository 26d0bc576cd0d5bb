//! Fuzz the Velodyne packet views, the decoder and the scan assembler with arbitrary payloads.
#![no_main]

use libfuzzer_sys::fuzz_target;

use bevplace_edge::sensor::{
    AssemblerConfig, Calibration, DataPacket, Decoder, DecoderConfig, PacketPoints, PositionPacket, ScanAssembler,
    SensorModel,
};

fuzz_target!(|data: &[u8]| {
    let model = SensorModel::Vlp32c;
    let decoder = Decoder::new(model, Calibration::builtin(model).unwrap(), DecoderConfig::default()).unwrap();
    let mut out = PacketPoints::new();
    if let Ok(packet) = DataPacket::new_checked(data) {
        let _ = decoder.decode(&packet, &mut out);
    }
    let _ = decoder.decode_payload(data, &mut out);
    if let Ok(position) = PositionPacket::new_checked(data) {
        let _ = position.rmc();
    }
    let mut assembler = ScanAssembler::new(decoder, AssemblerConfig::for_model(model));
    for chunk in data.chunks(1206) {
        let _ = assembler.push(chunk);
    }
    let _ = assembler.flush();
});
