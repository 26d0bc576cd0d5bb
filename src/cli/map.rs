//! `map build` and `map info`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use crate::bev::describe_projection;
use crate::dataset::{read_poses, FrameRange};
use crate::localizer::Inference;
use crate::map::{build_map, hex, BuildInput, Encoding, GeodeticOrigin, Map, PendingMap, DEFAULT_DIMS};

use super::input::{Frames, InputArgs};
use super::ModelArgs;

/// `map` subcommands.
#[derive(Subcommand)]
pub(crate) enum MapCommand {
    /// Build a map from BEV images and their poses, or without poses from the drive's own odometry
    /// and loop closures.
    Build(Box<BuildArgs>),
    /// Print a map's header and sizes; fails on any invalid file.
    Info {
        /// Map file.
        map: PathBuf,
    },
    /// Query time, size and memory of synthetic route-shaped maps of N entries.
    Bench(Box<super::map_bench::MapBenchArgs>),
}

/// Arguments of `map build`.
#[derive(Args)]
pub(crate) struct BuildArgs {
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    input: InputArgs,
    /// Poses, KITTI layout (one 3x4 pose per frame). Without them the poses come from the drive
    /// itself: odometry, loop closures and a pose graph (docs/map.md).
    #[arg(long)]
    poses: Option<PathBuf>,
    #[command(flatten)]
    graph: super::map_graph::GraphArgs,
    /// Frames to put in the map, end-exclusive (default: all).
    #[arg(long)]
    frames: Option<FrameRange>,
    /// Take every N-th frame of the range.
    #[arg(long, default_value_t = 1)]
    step: usize,
    /// Descriptor encoding: f32, f16 or int8.
    #[arg(long, default_value = "int8", value_parser = parse_encoding)]
    encoding: Encoding,
    /// Store the descriptors projected onto D principal axes fitted on the map's own descriptors
    /// (docs/map.md): a number, `full` (the whole descriptor), or `auto`: the default D when that
    /// makes the map smaller (more than about 4 D entries), else full.
    #[arg(long, default_value = "auto", value_parser = parse_dims)]
    dims: Dims,
    /// Reference radius of the position estimator (m): the entries within it of the top match are
    /// its references. The map's one setting of it.
    #[arg(long, default_value_t = 5.0)]
    reference_radius_m: f64,
    /// Name of the map frame.
    #[arg(long, default_value = "map")]
    frame: String,
    /// WGS84 tie of the map frame: LAT,LON,ALT,HEADING_DEG (with --gnss it comes from the positions).
    #[arg(long, value_parser = parse_origin)]
    origin: Option<GeodeticOrigin>,
    /// A `[model]` or `[track]` setting, `section.key=value` (repeatable): without --poses the
    /// odometry and its stated drift are the tracker's (docs/map.md; with --reuse only the drift,
    /// which weighs the graph's edges, may differ from the cached run's).
    #[arg(long = "set")]
    set: Vec<String>,
    /// Descriptor cache folder.
    #[arg(long, default_value = crate::eval::DEFAULT_CACHE_DIR)]
    cache_dir: PathBuf,
    /// Output map file.
    #[arg(short, long)]
    output: PathBuf,
}

/// The `--dims` choice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Dims {
    /// [`DEFAULT_DIMS`] when the projection costs less than it saves.
    Auto,
    /// The whole descriptor.
    Full,
    /// This many axes.
    Axes(usize),
}

impl Dims {
    /// Axes to project on for a map of `entries` descriptors of `dim` values (None: whole).
    fn resolve(self, entries: usize, dim: usize) -> Option<usize> {
        match self {
            Dims::Full => None,
            Dims::Axes(d) => Some(d),
            Dims::Auto => {
                // The projection (D x dim f32) must cost less than the bytes it saves per entry.
                let saved = entries.saturating_mul(dim.saturating_sub(DEFAULT_DIMS));
                (DEFAULT_DIMS < dim && saved > 4 * DEFAULT_DIMS * dim).then_some(DEFAULT_DIMS)
            }
        }
    }
}

fn parse_dims(s: &str) -> Result<Dims, String> {
    match s {
        "auto" => Ok(Dims::Auto),
        "full" => Ok(Dims::Full),
        n => match n.parse::<usize>() {
            Ok(d) if d > 0 => Ok(Dims::Axes(d)),
            _ => Err(format!("'{s}' is not auto, full or a positive number of dimensions")),
        },
    }
}

fn parse_encoding(s: &str) -> Result<Encoding, String> {
    Encoding::parse(s).ok_or_else(|| format!("unknown encoding '{s}' (f32, f16, int8)"))
}

fn parse_origin(s: &str) -> Result<GeodeticOrigin, String> {
    let v: Vec<f64> =
        s.split(',').map(|p| p.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| e.to_string())?;
    let [lat_deg, lon_deg, alt_m, heading_deg] = v[..] else {
        return Err("expected LAT,LON,ALT,HEADING_DEG".into());
    };
    let origin = GeodeticOrigin { lat_deg, lon_deg, alt_m, heading_deg };
    origin.check()?;
    Ok(origin)
}

/// Run a `map` subcommand.
pub(crate) fn run(command: &MapCommand) -> anyhow::Result<()> {
    match command {
        MapCommand::Build(args) => build(args),
        MapCommand::Info { map } => info(map),
        MapCommand::Bench(args) => super::map_bench::run(args),
    }
}

fn build(args: &BuildArgs) -> anyhow::Result<()> {
    // Before any descriptor is computed: an output that cannot be written fails now.
    let output = PendingMap::create(&args.output)?;
    let poses = args.poses.as_deref().map(read_poses).transpose()?;
    anyhow::ensure!(
        poses.is_none() || !args.graph.any(),
        "--write-poses, --write-odometry, --graph-report, --graph-plot, --graph-cache and --gnss are for a build \
         without --poses"
    );
    anyhow::ensure!(
        args.origin.is_none() || !args.graph.anchored(),
        "--origin and --gnss: with GNSS the map's origin comes from the positions"
    );
    // Without poses the odometry tracks every frame of the range; the map takes every step-th.
    let mut sets = args.set.clone();
    let step = match poses {
        Some(_) => args.step,
        None => {
            sets.push("track.enabled=true".into());
            1
        }
    };
    let setup = super::offline_setup(&args.model, None, &args.input, &sets, Inference::Cached)?;
    let model_sha256 = *setup.model_sha256().context("the model's identity")?;
    let bar = ProgressBar::new(0).with_style(
        ProgressStyle::with_template("descriptors {bar:40} {pos}/{len} images, {eta} left").expect("valid template"),
    );
    let progress = |done: usize, todo: usize| {
        bar.set_length(todo as u64);
        bar.set_position(done as u64);
    };
    let frames =
        args.input.describe(&setup, &args.cache_dir, args.frames, step, poses.as_ref().map(Vec::len), progress)?;
    bar.finish_and_clear();
    // Each entry: its frame (index into `frames`), position, and z and yaw.
    let mut origin = args.origin;
    let placed: Vec<(usize, [f64; 2], [f64; 2])> = match &poses {
        Some(poses) => frames
            .indices
            .iter()
            .enumerate()
            .map(|(k, &i)| (k, poses[i].position, [poses[i].z, poses[i].yaw]))
            .collect(),
        None => {
            anyhow::ensure!(args.step > 0, "the frame step must be at least 1");
            let drive =
                super::map_graph::drive_poses(&args.graph, &setup, &args.input, &frames, args.reference_radius_m)?;
            origin = origin.or(drive.origin);
            drive.poses.iter().enumerate().step_by(args.step).map(|(k, p)| (k, [p.x, p.y], [0.0, p.yaw])).collect()
        }
    };
    let Frames { indices, described, images, projection, source, .. } = frames;
    let chosen: Vec<[f64; 2]> = placed.iter().map(|p| p.1).collect();
    let z_yaw: Vec<[f64; 2]> = placed.iter().map(|p| p.2).collect();
    let descriptors: Vec<_> = placed.iter().map(|p| described.descriptors[p.0].clone()).collect();
    let images: Vec<_> = placed.iter().map(|p| images[p.0].clone()).collect();
    let input = BuildInput {
        positions: &chosen,
        z_yaw: Some(&z_yaw),
        descriptors: &descriptors,
        images: &images,
        encoding: args.encoding,
        dims: args.dims.resolve(placed.len(), descriptors.first().map_or(0, |d| d.values().len())),
        model_sha256,
        projection,
        frame: args.frame.clone(),
        origin,
        reference_radius_m: args.reference_radius_m,
        built_by: format!(
            "bevplace-edge {} map build {source}{}, {} frames from {} to {} every {}",
            env!("CARGO_PKG_VERSION"),
            match (&poses, origin) {
                (Some(_), _) => "",
                (None, Some(_)) if args.graph.anchored() => " without poses (odometry, loop closures and GNSS)",
                (None, _) => " without poses (odometry and loop closures)",
            },
            placed.len(),
            indices.first().copied().unwrap_or(0),
            indices.last().copied().unwrap_or(0),
            args.step
        ),
    };
    let (body, report) = build_map(&input).map_err(anyhow::Error::msg)?;
    output.commit(&body)?;
    let projected = report.retained_variance.map_or(String::new(), |v| {
        format!(" of {} dims ({:.1} % of the variance)", body.header.stored_dim(), v * 100.0)
    });
    println!(
        "wrote {}: {} entries, {} encoding{projected}, descriptor spread {:.3}, {} fallback mappings (global alpha \
         {:.3} beta {:.3} gamma {:.3})",
        args.output.display(),
        body.entries.len(),
        body.header.encoding.name(),
        report.spread,
        report.fallbacks,
        report.global.alpha,
        report.global.beta,
        report.global.gamma
    );
    Ok(())
}

fn info(path: &Path) -> anyhow::Result<()> {
    let map = Map::load(path, None)?;
    let h = map.header();
    let entries = map.entries().len();
    println!("map: {}", path.display());
    println!("format version {}, {} bytes, {} entries", crate::map::FORMAT_VERSION, map.file_bytes(), entries);
    println!("model sha256 {}", hex(&h.model_sha256));
    println!(
        "descriptors: {} x {} {}, {} bytes ({:.0} bytes per entry)",
        entries,
        h.stored_dim(),
        h.encoding.name(),
        map.descriptors().bytes(),
        map.descriptors().bytes() as f64 / entries as f64
    );
    if let Some(c) = &h.compression {
        println!(
            "projection: {} -> {} dims (PCA of the map's descriptors, {:.1} % of their variance), {} bytes",
            c.input_dim(),
            c.dims(),
            c.retained_variance * 100.0,
            c.bytes()
        );
    }
    println!(
        "registration images: {} x {}x{} cells, {} bytes ({:.0} bytes per entry)",
        map.images().len(),
        map.images().side(),
        map.images().side(),
        map.images().bytes(),
        map.images().bytes() as f64 / entries as f64
    );
    println!("frame '{}', origin {:?}", h.frame, h.origin);
    println!(
        "estimator: reference radius {} m, {} fallback mappings",
        h.reference_radius_m,
        map.entries().iter().filter(|e| e.fallback).count()
    );
    match &h.projection {
        Some(p) => println!("bev: {}", describe_projection(p)),
        None => println!("bev: images of unstated projection"),
    }
    println!("built by: {}", h.built_by);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dims_parse_and_auto_projects_only_maps_it_makes_smaller() {
        assert_eq!(parse_dims("auto"), Ok(Dims::Auto));
        assert_eq!(parse_dims("full"), Ok(Dims::Full));
        assert_eq!(parse_dims("128"), Ok(Dims::Axes(128)));
        assert!(parse_dims("0").is_err() && parse_dims("-3").is_err() && parse_dims("x").is_err());
        assert_eq!(Dims::Auto.resolve(146, 8192), None, "the demo map: the projection would outweigh it");
        assert_eq!(Dims::Auto.resolve(3000, 8192), Some(DEFAULT_DIMS));
        assert_eq!(Dims::Auto.resolve(3000, 64), None, "already shorter than the default");
        assert_eq!(Dims::Full.resolve(3000, 8192), None);
        assert_eq!(Dims::Axes(32).resolve(10, 8192), Some(32));
    }
}
