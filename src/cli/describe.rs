//! `describe`: the descriptor of one BEV image.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use crate::bev::BevImage;
use crate::npy;

use super::ModelArgs;

/// Arguments of `describe`.
#[derive(Args)]
pub(crate) struct DescribeArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// BEV image (8-bit PNG).
    image: PathBuf,
    /// Write the whole descriptor as float32 [D] to this .npy file.
    #[arg(long)]
    npy: Option<PathBuf>,
}

/// Run `describe`.
pub(crate) fn run(args: &DescribeArgs) -> anyhow::Result<()> {
    let mut model = args.model.load()?;
    let image = BevImage::read_png(&args.image)?;
    let start = Instant::now();
    let descriptor = model.describe(&image)?;
    let elapsed = start.elapsed();
    let head: Vec<String> = descriptor.values().iter().take(8).map(|v| format!("{v:.6}")).collect();
    println!("image: {} ({}x{})", args.image.display(), image.height(), image.width());
    println!("descriptor: {} values, norm {:.6}", descriptor.values().len(), descriptor.norm());
    println!("first values: [{}]", head.join(", "));
    println!("time: {:.1} ms ({} threads)", elapsed.as_secs_f64() * 1e3, model.spec().threads);
    if let Some(path) = &args.npy {
        npy::write_f32(path, &[descriptor.values().len()], descriptor.values())?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
