//! `points`: the decoded points of every revolution of a capture, one binary PCD each.

use std::path::PathBuf;

use clap::Args;

use crate::scan::{fill_from_sensor, pcd, PointCloud};
use crate::sensor::{Capture, PayloadSource, ScanAssembler};

use super::capture::CaptureArgs;

/// Arguments of `points`.
#[derive(Args)]
pub(crate) struct PointsArgs {
    /// pcap, pcapng or raw file of back-to-back 1206-byte payloads.
    capture: PathBuf,
    #[command(flatten)]
    decode: CaptureArgs,
    /// Output folder (scan_NNNNNN.pcd).
    #[arg(short, long)]
    output: PathBuf,
}

/// Run `points`.
pub(crate) fn run(args: &PointsArgs) -> anyhow::Result<()> {
    let mut assembler = args.decode.assembler()?;
    let mut capture = Capture::open(&args.capture, args.decode.port)?;
    std::fs::create_dir_all(&args.output)?;
    let mut cloud = PointCloud::with_capacity(args.decode.sensor_config()?.max_points());
    let mut written = 0usize;
    let mut spread = Spread::default();
    let mut announced = false;
    let mut write = |points: &[crate::sensor::Point], n: usize| -> anyhow::Result<()> {
        points.iter().for_each(|p| spread.add(p));
        let dropped = fill_from_sensor(points, &mut cloud);
        anyhow::ensure!(dropped == 0, "revolution {n} has more points than the buffer holds");
        pcd::write(&args.output.join(format!("scan_{n:06}.pcd")), &cloud)?;
        println!("scan_{n:06}.pcd: {} points", cloud.len());
        Ok(())
    };
    while let Some(received) = capture.next_payload()? {
        let scan = assembler.push(received.payload).map(|s| s.points.to_vec());
        announce(&assembler, &mut announced)?;
        if let Some(points) = scan {
            write(&points, written)?;
            written += 1;
        }
    }
    let scan = assembler.flush().map(|s| s.points.to_vec());
    announce(&assembler, &mut announced)?;
    if let Some(points) = scan {
        write(&points, written)?;
        written += 1;
    }
    if written > 0 {
        println!(
            "range {:.2}..{:.2} m, elevation {:.2}..{:.2} deg over the revolutions written",
            spread.range.0, spread.range.1, spread.elevation.0, spread.elevation.1
        );
    }
    let s = assembler.stats();
    println!(
        "{written} revolutions from {} packets ({} points); dropped: {} wrong length, {} bad, {} unknown product, {} duplicate, {} reordered, {} before or for the sensor model; {} product mismatch; {} gaps; {} incomplete revolutions",
        s.packets, s.points, s.wrong_length, s.bad_packets, s.unknown_product, s.duplicates, s.reordered, s.model_dropped, s.product_mismatch, s.gaps, s.incomplete_scans
    );
    anyhow::ensure!(written > 0, "capture {}: no revolution in {} payloads", args.capture.display(), s.packets);
    Ok(())
}

/// Once the model is settled: says which it is when taken from the stream, reports a mismatch
/// decoded anyway, and fails on a refused stream.
fn announce(assembler: &ScanAssembler, announced: &mut bool) -> anyhow::Result<()> {
    if let Some(refusal) = assembler.refusal() {
        anyhow::bail!("refusing the capture: {refusal}");
    }
    if *announced || !assembler.model_settled() {
        return Ok(());
    }
    *announced = true;
    if let (true, Some(model)) = (assembler.model_from_stream(), assembler.model()) {
        println!("sensor model from the stream: {} ({})", model.name(), assembler.evidence().describe());
    }
    if let Some(m) = assembler.mismatch() {
        println!("warning: {m}; decoding anyway (--accept-model-mismatch)");
    }
    Ok(())
}

/// Range and elevation extremes of the points written.
struct Spread {
    range: (f32, f32),
    elevation: (f32, f32),
}

impl Default for Spread {
    fn default() -> Self {
        Spread { range: (f32::INFINITY, f32::NEG_INFINITY), elevation: (f32::INFINITY, f32::NEG_INFINITY) }
    }
}

impl Spread {
    fn add(&mut self, p: &crate::sensor::Point) {
        let r = (p.x * p.x + p.y * p.y + p.z * p.z).sqrt();
        let e = p.z.atan2((p.x * p.x + p.y * p.y).sqrt()).to_degrees();
        self.range = (self.range.0.min(r), self.range.1.max(r));
        self.elevation = (self.elevation.0.min(e), self.elevation.1.max(e));
    }
}
