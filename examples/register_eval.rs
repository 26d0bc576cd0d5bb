//! Registration accuracy, speed and score gate on the KITTI BEV images (paper protocol):
//! `cargo run --release --example register_eval -- [--data DIR] [--seqs 00,06] [--variants full,thin,rot,kittirot,gate,closure,narrow]
//! [--window M] [--every N] [--thin 5,10] [--seed S] [--accept SCORE] [--sensor ROW]`.
//!
//! Each query with a database frame within 5 m is registered against its nearest database frame by true
//! position; the truth is the planar part of T_i^-1 T_j (pose.txt). One thread.

use std::path::{Path, PathBuf};

use bevplace_edge::bev::BevImage;
use bevplace_edge::register::{
    rotate_image, wrap_angle, Geometry, NoRegistration, Pose2, Prepared, RegisterConfig, Registrar, Registration,
    SearchWindow,
};
use bevplace_edge::rng::Rng;

type Pose3 = [[f64; 4]; 3];

struct Seq {
    name: String,
    images: Vec<BevImage>,
    rot_images: Option<Vec<BevImage>>,
    poses: Vec<Pose3>,
    db: std::ops::Range<usize>,
    queries: std::ops::Range<usize>,
}

fn read_poses(path: &Path) -> Vec<Pose3> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|s| s.parse().expect("pose number")).collect();
            assert_eq!(v.len(), 12, "pose line of 12 numbers");
            [[v[0], v[1], v[2], v[3]], [v[4], v[5], v[6], v[7]], [v[8], v[9], v[10], v[11]]]
        })
        .collect()
}

fn read_images(dir: &Path, n: usize) -> Vec<BevImage> {
    (0..n)
        .map(|i| {
            let p = dir.join(format!("imgs/{i:06}.png"));
            BevImage::read_png(&p).unwrap_or_else(|e| panic!("{e}"))
        })
        .collect()
}

/// Planar part of T_i^-1 T_j: the pose of frame j in frame i.
fn relative(ti: &Pose3, tj: &Pose3) -> Pose2 {
    let mut r = [[0.0; 3]; 3];
    let mut t = [0.0; 3];
    for a in 0..3 {
        for b in 0..3 {
            r[a][b] = (0..3).map(|k| ti[k][a] * tj[k][b]).sum();
        }
        t[a] = (0..3).map(|k| ti[k][a] * (tj[k][3] - ti[k][3])).sum();
    }
    Pose2::new(t[0], t[1], r[1][0].atan2(r[0][0]))
}

fn position(t: &Pose3) -> [f64; 2] {
    [t[0][3], t[1][3]]
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Nearest frame of `set` to `p` and its distance.
fn nearest(seq: &Seq, set: &[usize], p: [f64; 2]) -> (usize, f64) {
    set.iter()
        .map(|&i| (i, dist(position(&seq.poses[i]), p)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .expect("non-empty database")
}

#[derive(Default)]
struct Stats {
    trans: Vec<f64>,
    yaw: Vec<f64>,
    scores: Vec<f64>,
    prep_ms: Vec<f64>,
    reg_ms: Vec<f64>,
    offsets: Vec<f64>,
    mahalanobis: Vec<f64>,
    bias: [f64; 2],
    success: usize,
    failures: usize,
    total: usize,
}

fn pct(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

fn mahalanobis(e: [f64; 3], c: &[[f64; 3]; 3]) -> f64 {
    let m = nalgebra::Matrix3::from_fn(|i, j| c[i][j]);
    let v = nalgebra::Vector3::from(e);
    m.try_inverse().map_or(f64::NAN, |inv| v.dot(&(inv * v)))
}

impl Stats {
    fn add(&mut self, got: Result<Registration, NoRegistration>, truth: Pose2, ms: [f64; 2], offset: f64) {
        self.total += 1;
        self.prep_ms.push(ms[0] / 2.0);
        self.reg_ms.push(ms[1]);
        self.offsets.push(offset);
        let Ok(got) = got else {
            self.failures += 1;
            return;
        };
        let e = [got.pose.x - truth.x, got.pose.y - truth.y, wrap_angle(got.pose.yaw - truth.yaw)];
        let et = e[0].hypot(e[1]);
        let ey = e[2].abs().to_degrees();
        self.trans.push(et);
        self.yaw.push(ey);
        self.scores.push(got.score);
        if et < 2.0 && ey < 5.0 {
            self.success += 1;
            self.mahalanobis.push(mahalanobis(e, &got.covariance));
            self.bias[0] += e[0];
            self.bias[1] += e[1];
        } else if std::env::var_os("REG_VERBOSE").is_some() {
            eprintln!("  fail: got {:?} truth {truth:?} score {:.3} runner {:?}", got.pose, got.score, got.runner_up);
        }
    }

    fn row(&self, label: &str, accept: f64) {
        let n = self.success.max(1) as f64;
        let m = &self.mahalanobis;
        let within = m.iter().filter(|&&d| d <= 7.815).count() as f64 / m.len().max(1) as f64;
        println!(
            "| {label} | {} | {:.4} | {:.3} / {:.3} | {:.2} / {:.2} | {:.2} | {:.2} + {:.2} ({:.2}) | {:.3} ({:.4}) | {:.2} ({:.2}) | {:+.3}, {:+.3} |",
            self.total,
            self.success as f64 / self.total.max(1) as f64,
            pct(&self.trans, 0.5),
            pct(&self.trans, 0.9),
            pct(&self.yaw, 0.5),
            pct(&self.yaw, 0.9),
            pct(&self.offsets, 0.5),
            pct(&self.prep_ms, 0.5),
            pct(&self.reg_ms, 0.5),
            pct(&self.reg_ms, 0.99),
            pct(&self.scores, 0.01),
            self.scores.iter().filter(|&&v| v >= accept).count() as f64 / self.total.max(1) as f64,
            pct(m, 0.5),
            within,
            self.bias[0] / n,
            self.bias[1] / n,
        );
    }
}

struct Options {
    variants: String,
    thin_spacing: Vec<f64>,
    every: usize,
    seed: u64,
    accept: f64,
}

struct Eval {
    engine: Registrar,
    q: Prepared,
    r: Prepared,
    window: SearchWindow,
}

impl Eval {
    /// Register `query` against `reference`; (result, CPU milliseconds [preparing both, registering]).
    fn run(&mut self, query: &BevImage, reference: &BevImage) -> (Result<Registration, NoRegistration>, [f64; 2]) {
        let start = cpu_ms();
        let prepared =
            self.engine.prepare(query, &mut self.q).and_then(|_| self.engine.prepare(reference, &mut self.r));
        let mid = cpu_ms();
        let got = prepared.and_then(|_| self.engine.register(&self.q, &self.r, &self.window));
        (got, [mid - start, cpu_ms() - mid])
    }
}

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let data = PathBuf::from(arg(&args, "--data").unwrap_or_else(|| "../shared/datasets/kitti_bev".into()));
    let seqs = arg(&args, "--seqs").unwrap_or_else(|| "00,06".into());
    let variants = arg(&args, "--variants").unwrap_or_else(|| "full,thin,rot,kittirot,gate,closure,narrow".into());
    let window: f64 = arg(&args, "--window").map_or(6.0, |s| s.parse().expect("--window metres"));
    let every: usize = arg(&args, "--every").map_or(1, |s| s.parse().expect("--every N"));
    let seed: u64 = arg(&args, "--seed").map_or(1, |s| s.parse().expect("--seed"));
    let thin_spacing: Vec<f64> =
        arg(&args, "--thin").map_or(vec![5.0, 10.0], |s| s.split(',').map(|v| v.parse().expect("--thin")).collect());
    let accept: f64 = arg(&args, "--accept").map_or(0.7, |s| s.parse().expect("--accept score"));
    let opts = Options { variants: variants.clone(), thin_spacing, every, seed, accept };
    let mut geometry = Geometry::kitti_published();
    if let Some(s) = arg(&args, "--sensor") {
        let v: f64 = s.parse().expect("--sensor ROW");
        geometry.sensor = [v, v];
    }
    let config = RegisterConfig { max_translation_m: window.max(8.0), ..RegisterConfig::default() };
    let engine = Registrar::new(geometry, config).expect("config");
    let (q, r) = (engine.prepared(), engine.prepared());
    let mut eval = Eval { engine, q, r, window: SearchWindow::wide(window) };
    println!("geometry {geometry:?}, window +-{window} m, every {every}th query, seed {seed}");
    println!();
    println!("| variant | pairs | success | trans median / p90 (m) | yaw median / p90 (deg) | entry offset median (m) | CPU ms: prepare one image + register, medians (register p99) | score p1 (share of pairs >= --accept) | Mahalanobis^2 median (within chi2 95%) | mean error x, y (m) |");
    println!("|---|---|---|---|---|---|---|---|---|---|");

    for name in seqs.split(',') {
        let (db, queries) = match name {
            "00" => (0..3000, 3200..4541),
            "06" => (0..600, 800..1101),
            other => panic!("sequence {other}: only 00 and 06 have a protocol"),
        };
        let dir = data.join("KITTI").join(name);
        let poses = read_poses(&dir.join("pose.txt"));
        let images = read_images(&dir, poses.len());
        let rot_dir = data.join("KITTIRot").join(name);
        let rot_images =
            (variants.contains("kittirot") && rot_dir.exists()).then(|| read_images(&rot_dir, poses.len()));
        let seq = Seq { name: name.into(), images, rot_images, poses, db, queries };
        evaluate(&seq, &opts, &mut eval);
    }
}

fn evaluate(seq: &Seq, opts: &Options, eval: &mut Eval) {
    let Options { ref variants, ref thin_spacing, every, seed, accept } = *opts;
    let db: Vec<usize> = seq.db.clone().collect();
    let all_q: Vec<usize> = seq.queries.clone().step_by(every).collect();
    let (matched, unmatched): (Vec<usize>, Vec<usize>) =
        all_q.iter().partition(|&&j| nearest(seq, &db, position(&seq.poses[j])).1 < 5.0);
    let label = |v: &str| format!("{} {v}", seq.name);
    let pair_run = |eval: &mut Eval, set: &[usize], stats: &mut Stats, rotate: Option<&mut Rng>| {
        let mut rng = rotate;
        let mut rotated = BevImage::zeros(1, 1);
        for &j in &matched {
            let (i, d) = nearest(seq, set, position(&seq.poses[j]));
            let mut truth = relative(&seq.poses[i], &seq.poses[j]);
            let query = match rng.as_deref_mut() {
                Some(rng) => {
                    let angle = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
                    rotate_image(&seq.images[j], eval.engine.geometry(), angle, &mut rotated);
                    truth = truth.compose(&Pose2::new(0.0, 0.0, -angle));
                    &rotated
                }
                None => &seq.images[j],
            };
            let (got, ms) = eval.run(query, &seq.images[i]);
            if let (Some(dump), Ok(g)) = (std::env::var_os("REG_DUMP"), &got) {
                use std::io::Write;
                let mut f = std::fs::OpenOptions::new().create(true).append(true).open(dump).expect("dump file");
                let c = g.covariance;
                writeln!(
                    f,
                    "{} {j} {i} {} {} {} {} {} {} {} {} {} {}",
                    seq.name,
                    g.pose.x,
                    g.pose.y,
                    g.pose.yaw,
                    truth.x,
                    truth.y,
                    truth.yaw,
                    g.score,
                    c[0][0],
                    c[1][1],
                    c[2][2]
                )
                .expect("dump");
            }
            if std::env::var_os("REG_VERBOSE").is_some() {
                if let Ok(g) = &got {
                    let et = (g.pose.x - truth.x).hypot(g.pose.y - truth.y);
                    if et > 2.0 || wrap_angle(g.pose.yaw - truth.yaw).abs() > 5f64.to_radians() {
                        let saved = eval.window;
                        eval.window = SearchWindow::around(truth, 0.5, 0.05);
                        let (at_truth, _) = eval.run(query, &seq.images[i]);
                        eval.window = saved;
                        eprintln!(
                            "  query {j} entry {i}: cov diag {:.3e} {:.3e} {:.3e}; refined from the truth: {:?}",
                            g.covariance[0][0],
                            g.covariance[1][1],
                            g.covariance[2][2],
                            at_truth.map(|r| (r.pose, r.score))
                        );
                    }
                }
            }
            stats.add(got, truth, ms, d);
        }
    };

    if variants.contains("full") {
        let mut s = Stats::default();
        pair_run(eval, &db, &mut s, None);
        s.row(&label("full database"), accept);
        if variants.contains("gate") {
            gate(seq, &db, &unmatched, &s, seed, accept, eval);
        }
    }
    if variants.contains("thin") {
        let steps: Vec<f64> =
            db.windows(2).map(|w| dist(position(&seq.poses[w[0]]), position(&seq.poses[w[1]]))).collect();
        let median_step = pct(&steps, 0.5);
        for &spacing in thin_spacing {
            let step = (spacing / median_step).round().max(1.0) as usize;
            let thinned: Vec<usize> = db.iter().copied().step_by(step).collect();
            let mut s = Stats::default();
            pair_run(eval, &thinned, &mut s, None);
            s.row(&label(&format!("every {step}th (~{spacing} m, median step {median_step:.2} m)")), accept);
        }
    }
    if variants.contains("rot") {
        let mut s = Stats::default();
        let mut rng = Rng::new(seed);
        pair_run(eval, &db, &mut s, Some(&mut rng));
        s.row(&label("full, queries rotated (rotate_image, seeded)"), accept);
    }
    if variants.contains("kittirot") {
        if let Some(rot) = &seq.rot_images {
            kittirot(seq, rot, &db, &matched, accept, eval);
        }
    }
    if variants.contains("closure") {
        closure(seq, &db, &matched, eval);
    }
    if variants.contains("narrow") {
        narrow(seq, seed, accept, eval);
    }
}

/// The tracker's case: each query frame against the frame 3 before it, from a prior off the truth by a seeded
/// error (0.3 m and 2 degrees standard deviation), in a window of +-1 m and +-5 degrees around the prior.
fn narrow(seq: &Seq, seed: u64, accept: f64, eval: &mut Eval) {
    let mut rng = Rng::new(seed ^ 0x51);
    let mut s = Stats::default();
    let saved = eval.window;
    for j in seq.queries.clone() {
        let i = j - 3;
        let truth = relative(&seq.poses[i], &seq.poses[j]);
        let prior = Pose2::new(
            truth.x + 0.3 * rng.gaussian(),
            truth.y + 0.3 * rng.gaussian(),
            truth.yaw + 2f64.to_radians() * rng.gaussian(),
        );
        eval.window = SearchWindow::around(prior, 1.0, 5f64.to_radians());
        let (got, ms) = eval.run(&seq.images[j], &seq.images[i]);
        s.add(got, truth, ms, dist(position(&seq.poses[i]), position(&seq.poses[j])));
    }
    eval.window = saved;
    s.row(&format!("{} narrow: frame j vs j-3, prior off by N(0.3 m, 2 deg), window +-1 m, +-5 deg", seq.name), accept);
}

/// Is an error against pose.txt the registration's or the ground truth's? Register each query against its
/// nearest database frame i and a second one k (about 2-3 m from i): the pose of k in i through the query,
/// R(j -> i) R(j -> k)^-1, against pose.txt's T_i^-1 T_k (database frames a few metres apart, whose relative
/// pose the ground truth gets right), next to the direct errors of R(j -> i) against T_i^-1 T_j.
fn closure(seq: &Seq, db: &[usize], matched: &[usize], eval: &mut Eval) {
    let (mut direct, mut through) = (Vec::new(), Vec::new());
    for &j in matched {
        let pj = position(&seq.poses[j]);
        let (i, _) = nearest(seq, db, pj);
        let pi = position(&seq.poses[i]);
        let Some(&k) = db
            .iter()
            .filter(|&&k| {
                (2.0..3.5).contains(&dist(position(&seq.poses[k]), pi)) && dist(position(&seq.poses[k]), pj) < 5.0
            })
            .min_by_key(|&&k| k.abs_diff(i))
        else {
            continue;
        };
        let (Ok(a), _) = eval.run(&seq.images[j], &seq.images[i]) else { continue };
        let (Ok(b), _) = eval.run(&seq.images[j], &seq.images[k]) else { continue };
        let truth = relative(&seq.poses[i], &seq.poses[j]);
        direct.push((a.pose.x - truth.x).hypot(a.pose.y - truth.y));
        let est = a.pose.compose(&b.pose.inverse());
        let t_ik = relative(&seq.poses[i], &seq.poses[k]);
        through.push((est.x - t_ik.x).hypot(est.y - t_ik.y));
    }
    println!(
        "|   ground-truth check {}: {} queries; query vs pose.txt error median {:.3} p90 {:.3} m; closure through the query (entry-to-entry, two registrations) median {:.3} p90 {:.3} m |||||||||",
        seq.name,
        direct.len(),
        pct(&direct, 0.5),
        pct(&direct, 0.9),
        pct(&through, 0.5),
        pct(&through, 0.9),
    );
}

/// KITTIRot queries against the KITTI database: the applied yaw is not published, so each query's own
/// KITTI image gives it (registered KITTIRot j -> KITTI j); translation truth is exact.
fn kittirot(seq: &Seq, rot: &[BevImage], db: &[usize], matched: &[usize], accept: f64, eval: &mut Eval) {
    let mut s = Stats::default();
    let mut self_scores = Vec::new();
    for &j in matched {
        let (i, d) = nearest(seq, db, position(&seq.poses[j]));
        let (own, _) = eval.run(&rot[j], &seq.images[j]);
        let Ok(own) = own else {
            s.total += 1;
            s.failures += 1;
            continue;
        };
        self_scores.push(own.score);
        // The KITTIRot frame's pose in frame j is `own.pose` (a yaw, ~zero translation).
        let truth = relative(&seq.poses[i], &seq.poses[j]).compose(&Pose2::new(0.0, 0.0, own.pose.yaw));
        let (got, ms) = eval.run(&rot[j], &seq.images[i]);
        s.add(got, truth, ms, d);
    }
    s.row(&format!("{} KITTIRot queries vs KITTI database (yaw truth from KITTIRot j vs KITTI j)", seq.name), accept);
    println!(
        "|   (KITTIRot j vs KITTI j self-registration score median {:.3}, p1 {:.3}) |||||||||",
        pct(&self_scores, 0.5),
        pct(&self_scores, 0.01)
    );
}

/// Score distribution of non-matching pairs: queries without a database frame within 5 m against their nearest
/// database frame and against a random frame more than 50 m away.
fn gate(seq: &Seq, db: &[usize], unmatched: &[usize], matched_stats: &Stats, seed: u64, accept: f64, eval: &mut Eval) {
    let mut rng = Rng::new(seed ^ 0x9e37);
    let (mut near, mut far, mut wrong) = (Vec::new(), Vec::new(), Vec::new());
    let mut right_anyway = 0;
    for &j in unmatched {
        let pj = position(&seq.poses[j]);
        let (i, _) = nearest(seq, db, pj);
        if let (Ok(got), _) = eval.run(&seq.images[j], &seq.images[i]) {
            near.push(got.score);
            let truth = relative(&seq.poses[i], &seq.poses[j]);
            let ok = (got.pose.x - truth.x).hypot(got.pose.y - truth.y) < 2.0
                && wrap_angle(got.pose.yaw - truth.yaw).abs().to_degrees() < 5.0;
            if ok {
                right_anyway += 1;
            } else {
                wrong.push(got.score);
            }
        }
        let far_i = loop {
            let k = db[(rng.next_u64() % db.len() as u64) as usize];
            if dist(position(&seq.poses[k]), pj) > 50.0 {
                break k;
            }
        };
        if let (Ok(got), _) = eval.run(&seq.images[j], &seq.images[far_i]) {
            far.push(got.score);
            wrong.push(got.score);
        }
    }
    let all: Vec<f64> = near.iter().chain(&far).copied().collect();
    let true_scores = &matched_stats.scores;
    let pass = |t: f64| true_scores.iter().filter(|&&v| v > t).count() as f64 / true_scores.len().max(1) as f64;
    let (strict, loose) = (pct(&all, 0.99), pct(&wrong, 0.99));
    let above = |v: &[f64]| v.iter().filter(|&&x| x >= accept).count() as f64 / v.len().max(1) as f64;
    println!(
        "|   gate {}: {} non-matching pairs ({} nearest, {right_anyway} of them registered right anyway; {} far), score median {:.3}, p99 {:.3} (nearest {:.3}, far {:.3}), max {:.3}; wrong registrations p99 {:.3} max {:.3}; true pairs p0.5 {:.3} p1 {:.3}; true pairs above {strict:.3}: {:.4}, above {loose:.3}: {:.4}; at {accept}: non-matching accepted {:.4}, wrong accepted {:.4}, true pairs accepted {:.4} |||||||||",
        seq.name,
        all.len(),
        near.len(),
        far.len(),
        pct(&all, 0.5),
        strict,
        pct(&near, 0.99),
        pct(&far, 0.99),
        pct(&all, 1.0),
        loose,
        pct(&wrong, 1.0),
        pct(true_scores, 0.005),
        pct(true_scores, 0.01),
        pass(strict),
        pass(loose),
        above(&all),
        above(&wrong),
        above(true_scores),
    );
}

/// This thread's CPU time (ms): wall-clock time is meaningless on a shared machine.
fn cpu_ms() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}
