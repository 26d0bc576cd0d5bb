//! `points`: the decoded points of every revolution of a capture, one binary PCD each.

use std::path::PathBuf;

use clap::Args;

use bevplace_edge::scan::{fill_from_sensor, pcd, PointCloud};
use bevplace_edge::sensor::{Capture, PayloadSource};

use super::capture::CaptureArgs;

/// Arguments of `points`.
#[derive(Args)]
pub struct PointsArgs {
    /// pcap, pcapng or raw file of back-to-back 1206-byte payloads.
    capture: PathBuf,
    #[command(flatten)]
    decode: CaptureArgs,
    /// Output folder (scan_NNNNNN.pcd).
    #[arg(short, long)]
    output: PathBuf,
}

/// Run `points`.
pub fn run(args: &PointsArgs) -> anyhow::Result<()> {
    let mut assembler = args.decode.assembler()?;
    let mut capture = Capture::open(&args.capture, args.decode.port)?;
    std::fs::create_dir_all(&args.output)?;
    let mut cloud = PointCloud::with_capacity(assembler.decoder().model().lasers() * 4_000);
    let mut written = 0usize;
    let mut write = |points: &[bevplace_edge::sensor::Point], n: usize| -> anyhow::Result<()> {
        let dropped = fill_from_sensor(points, &mut cloud);
        anyhow::ensure!(dropped == 0, "revolution {n} has more points than the buffer holds");
        pcd::write(&args.output.join(format!("scan_{n:06}.pcd")), &cloud)?;
        println!("scan_{n:06}.pcd: {} points", cloud.len());
        Ok(())
    };
    while let Some(received) = capture.next_payload()? {
        if let Some(scan) = assembler.push(received.payload) {
            write(scan.points, written)?;
            written += 1;
        }
    }
    if let Some(scan) = assembler.flush() {
        write(scan.points, written)?;
        written += 1;
    }
    let s = assembler.stats();
    println!(
        "{written} revolutions from {} packets ({} points); dropped: {} wrong length, {} bad, {} unknown product, {} duplicate, {} reordered; {} gaps; {} incomplete revolutions",
        s.packets, s.points, s.wrong_length, s.bad_packets, s.unknown_product, s.duplicates, s.reordered, s.gaps, s.incomplete_scans
    );
    Ok(())
}
