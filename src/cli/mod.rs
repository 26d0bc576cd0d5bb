//! Subcommands of the binary; each file holds one.

mod bench;
mod bench_capture;
mod bev;
mod capture;
mod describe;
mod drive;
mod eval;
mod eval_bev;
mod input;
mod map;
mod map_bench;
mod map_graph;
mod plots;
mod points;
mod run;
#[cfg(feature = "lab")]
mod simulate;
mod track_eval;

use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand};

use crate::config::{offline_sections, MapConfig, ModelConfig, TrackConfig};
use crate::localizer::{Inference, Sections, Setup};
use crate::model::{DescriptorModel, ModelSpec};

use input::InputArgs;

/// LiDAR place recognition and localisation with BEVPlace.
#[derive(Parser)]
#[command(name = "bevplace-edge", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

// Parsed once per process: the size of the variants does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Compute the global descriptor of one BEV image.
    Describe(describe::DescribeArgs),
    /// Recall of place recognition on a folder of BEV images with poses (the paper's protocol).
    EvalBev(eval_bev::EvalBevArgs),
    /// Inference time of the model (median and p99).
    Bench(bench::BenchArgs),
    /// A BEV image from a point cloud file or the first revolution of a capture.
    Bev(bev::BevArgs),
    /// The decoded points of every revolution of a capture, one PCD each.
    Points(points::PointsArgs),
    /// The live localizer: scans from the configured source, fixes to the configured outputs.
    Run(run::RunArgs),
    /// Write a deterministic simulated Velodyne capture (pcap) and its KITTI poses.
    #[cfg(feature = "lab")]
    Simulate(simulate::SimulateArgs),
    /// Localisation quality of a map on a query set.
    Eval(eval::EvalArgs),
    /// A recorded drive replayed at 10 Hz through the tracker with late global fixes.
    TrackEval(track_eval::TrackEvalArgs),
    /// Build or inspect map files.
    #[command(subcommand)]
    Map(map::MapCommand),
}

/// Model options shared by the subcommands that run the network: the `[model]` section on the
/// command line (its defaults are the section's, except threads: all cores).
#[derive(Args, Clone)]
pub(crate) struct ModelArgs {
    /// ONNX model file, or split model folder (exported by tools/export).
    #[arg(long, default_value = "models/bevplace-ref-fast.onnx")]
    model: PathBuf,
    /// BEV image rows the model must take (`model.input_height`).
    #[arg(long)]
    height: Option<usize>,
    /// BEV image columns the model must take (`model.input_width`).
    #[arg(long)]
    width: Option<usize>,
    /// Descriptor length the model must give (`model.descriptor_dim`).
    #[arg(long)]
    descriptor_dim: Option<usize>,
    /// Inference threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// tract's own kernels everywhere, none of the project's (`model.project_kernels = false`).
    #[arg(long)]
    tract_kernels: bool,
}

impl ModelArgs {
    /// These options as `--set` overrides of the `[model]` section.
    fn overrides(&self) -> Vec<String> {
        let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        let mut sets = vec![format!("model.threads={}", self.threads.unwrap_or(cores))];
        let keys =
            [("input_height", self.height), ("input_width", self.width), ("descriptor_dim", self.descriptor_dim)];
        sets.extend(keys.iter().filter_map(|(k, v)| v.map(|v| format!("model.{k}={v}"))));
        if self.tract_kernels {
            sets.push("model.project_kernels=false".into());
        }
        sets
    }

    /// The `[model]`, `[map]` and `[track]` sections of a command: these options, the map, and the
    /// command's `--set` overrides.
    pub(crate) fn sections(
        &self,
        map: Option<&Path>,
        sets: &[String],
    ) -> anyhow::Result<(ModelConfig, Option<MapConfig>, TrackConfig)> {
        let mut all = self.overrides();
        all.extend_from_slice(sets);
        Ok(offline_sections(&self.model, map, &all)?)
    }

    pub(crate) fn spec(&self) -> anyhow::Result<ModelSpec> {
        Ok(self.sections(None, &[])?.0.spec())
    }

    pub(crate) fn load(&self) -> anyhow::Result<DescriptorModel> {
        let model = DescriptorModel::load(&self.model, &self.spec()?)?;
        crate::memory::steady();
        Ok(model)
    }
}

/// The localizer's setup for a command without a configuration file: the model options, the map,
/// the projection of the input's images (or the map's) and the shape of its scans, `--set`
/// overrides of `[model]`, `[map]` and `[track]`.
pub(crate) fn offline_setup(
    model: &ModelArgs,
    map: Option<&Path>,
    input: &InputArgs,
    sets: &[String],
    inference: Inference,
) -> anyhow::Result<Setup> {
    let (model, map, track) = model.sections(map, sets)?;
    let bev = input.projection()?;
    let scans = input.scan_shape()?;
    let stated = bev.is_some();
    let setup = Setup::new(Sections { bev, model, map, track, scans }, inference)?;
    let map_stated = setup.map().map(|m| m.header().projection.is_some());
    if map_stated.is_some_and(|m| !(m && stated)) {
        log::warn!("the projection of the map or of the queries is not recorded: they are assumed to match");
    }
    crate::memory::steady();
    Ok(setup)
}

/// Parse the command line and run the subcommand.
pub fn run() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Describe(args) => describe::run(&args),
        Command::EvalBev(args) => eval_bev::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Map(command) => map::run(&command),
        Command::Eval(args) => eval::run(&args),
        Command::TrackEval(args) => track_eval::run(&args),
        Command::Bev(args) => bev::run(&args),
        Command::Points(args) => points::run(&args),
        #[cfg(feature = "lab")]
        Command::Simulate(args) => simulate::run(&args),
        Command::Run(args) => run::run(&args),
    }
}

/// An error and its causes on one line, each once: many errors' messages already include their
/// source's, so a cause whose text the line holds is not appended again.
pub fn error_line(error: &anyhow::Error) -> String {
    let mut line = error.to_string();
    for cause in error.chain().skip(1) {
        let text = cause.to_string();
        if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}

/// Median of a list of values (0 for an empty list).
pub(crate) fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    let mid = values.len() / 2;
    if values.len() % 2 == 1 {
        values[mid]
    } else {
        (values[mid - 1] + values[mid]) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::error_line;

    #[derive(Debug, thiserror::Error)]
    #[error("map out.map: {source}")]
    struct Includes {
        source: std::io::Error,
    }

    #[test]
    fn each_cause_is_printed_once() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory");
        let error = anyhow::Error::new(Includes { source: io() }).context("writing the map");
        assert_eq!(
            format!("{error:#}"),
            "writing the map: map out.map: No such file or directory: No such file or directory"
        );
        assert_eq!(error_line(&error), "writing the map: map out.map: No such file or directory");
        let plain = anyhow::Error::new(io()).context("reading poses.txt");
        assert_eq!(error_line(&plain), "reading poses.txt: No such file or directory");
    }
}
