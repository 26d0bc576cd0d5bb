//! Descriptors and run times of two (or more) descriptor models (ONNX files or split model folders) in
//! tract, same images, same process, interleaved runs:
//! `cargo run --release --example compare_models -- [--threads T] [--runs R] [--dump DIR] A.onnx B.onnx [C/ ...] IMG.png ...`
//!
//! For every image it prints, for each model after the first, the cosine and the max abs difference
//! of its descriptor to the first model's; at the end the median and minimum time per image of every model
//! (runs interleaved model by model, so background load hits all of them alike). `--dump DIR` writes
//! every descriptor as raw little-endian f32 to DIR/MODELINDEX_IMAGESTEM.f32.

use std::path::PathBuf;
use std::time::Instant;

use bevplace_edge::bev::BevImage;
use bevplace_edge::model::{DescriptorModel, ModelSpec};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let mut threads = 2usize;
    let mut runs = 3usize;
    let mut dump: Option<PathBuf> = None;
    let (mut models, mut images) = (Vec::<PathBuf>::new(), Vec::<PathBuf>::new());
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--threads" => threads = args.next().expect("--threads T").parse()?,
            "--runs" => runs = args.next().expect("--runs R").parse()?,
            "--dump" => dump = Some(args.next().expect("--dump DIR").into()),
            _ if a.ends_with(".onnx") || std::path::Path::new(&a).is_dir() => models.push(a.into()),
            _ => images.push(a.into()),
        }
    }
    assert!(
        models.len() >= 2 && !images.is_empty(),
        "usage: compare_models [--threads T] [--runs R] A.onnx B.onnx [..] IMG.png .."
    );
    let spec = ModelSpec { threads, ..Default::default() };
    let mut loaded = Vec::new();
    for m in &models {
        let t = Instant::now();
        loaded.push(DescriptorModel::load(m, &spec)?);
        println!("loaded {} in {:.0} ms", m.display(), t.elapsed().as_secs_f64() * 1e3);
    }
    let imgs: Vec<BevImage> = images.iter().map(|p| BevImage::read_png(p)).collect::<Result<_, _>>()?;
    // Warm-up.
    for m in loaded.iter_mut() {
        m.describe(&imgs[0])?;
    }
    let mut times = vec![Vec::new(); loaded.len()];
    let (mut worst_cos, mut worst_diff) = (vec![1.0f64; loaded.len()], vec![0.0f64; loaded.len()]);
    for (path, img) in images.iter().zip(&imgs) {
        let mut descs = Vec::new();
        for _ in 0..runs {
            descs.clear();
            for (k, m) in loaded.iter_mut().enumerate() {
                let t = Instant::now();
                let d = m.describe(img)?;
                times[k].push(t.elapsed().as_secs_f64() * 1e3);
                descs.push(d.values().to_vec());
            }
        }
        if let Some(dir) = &dump {
            std::fs::create_dir_all(dir)?;
            let stem = path.file_stem().unwrap().to_string_lossy();
            for (k, d) in descs.iter().enumerate() {
                let bytes: Vec<u8> = d.iter().flat_map(|x| x.to_le_bytes()).collect();
                std::fs::write(dir.join(format!("{k}_{stem}.f32")), bytes)?;
            }
        }
        let a = &descs[0];
        let na = a.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
        let mut line = format!("{}:", path.file_name().unwrap().to_string_lossy());
        for k in 1..descs.len() {
            let b = &descs[k];
            let nb = b.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
            let dot: f64 = a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum();
            let cos = dot / (na * nb).max(1e-30);
            let diff = a.iter().zip(b).map(|(&x, &y)| (x - y).abs()).fold(0.0f32, f32::max) as f64;
            worst_cos[k] = worst_cos[k].min(cos);
            worst_diff[k] = worst_diff[k].max(diff);
            line += &format!("  [{k}] cos {cos:.10} maxdiff {diff:.3e}");
        }
        println!("{line}");
    }
    println!("{threads} threads, {runs} runs x {} images per model, interleaved", imgs.len());
    for (k, m) in models.iter().enumerate() {
        let extra = if k > 0 {
            format!("  min cos {:.10} max diff {:.3e}", worst_cos[k], worst_diff[k])
        } else {
            String::new()
        };
        let min = times[k].iter().copied().fold(f64::INFINITY, f64::min);
        println!("[{k}] {}: median {:.1} ms, min {:.1} ms{extra}", m.display(), median(times[k].clone()), min);
    }
    Ok(())
}
