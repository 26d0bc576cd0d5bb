//! Solves an SE(2) graph of `bevplace-edge map build --write-g2o` with factrs (issue #26's solver
//! comparison): odometry edges (consecutive nodes) as plain least squares, the loop edges under a
//! Cauchy loss of scale `c` (standard deviations), node 0 held; Levenberg-Marquardt, or factrs's
//! graduated non-convexity (Geman-McClure on every edge). Writes the poses in KITTI's layout.
//!     solver-compare GRAPH.g2o OUT_POSES.txt [lm|gnc] [c]

use std::io::{BufRead, BufReader, Write};
use std::time::Instant;

use factrs::core::{BetweenResidual, GaussianNoise, Graph, LevenMarquardt, PriorResidual, Values, SE2};
use factrs::linalg::Matrix3;
use factrs::optimizers::{GncGemanMcClure, GncParams, GraduatedNonConvexity, LevenParams};
use factrs::robust::Cauchy;
use factrs::traits::Optimizer;
use factrs::{assign_symbols, fac};

assign_symbols!(X: SE2);

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let [_, graph_path, out_path, rest @ ..] = &args[..] else {
        return Err("usage: solver-compare GRAPH.g2o OUT_POSES.txt [lm|gnc] [c]".into());
    };
    let method = rest.first().map_or("lm", String::as_str);
    let c: f64 = rest.get(1).map_or(Ok(3.0), |s| s.parse())?;

    let started = Instant::now();
    let (mut graph, mut values, mut nodes, mut loops) = (Graph::new(), Values::new(), 0u32, 0usize);
    for line in BufReader::new(std::fs::File::open(graph_path)?).lines() {
        let line = line?;
        let f: Vec<&str> = line.split_whitespace().collect();
        let num = |i: usize| f[i].parse::<f64>();
        match f.first() {
            Some(&"VERTEX_SE2") => {
                let id: u32 = f[1].parse()?;
                let pose = SE2::new(num(4)?, num(2)?, num(3)?);
                if id == 0 {
                    graph.add_factor(fac![PriorResidual::new(pose.clone()), X(0), 1e-6 as cov]);
                }
                values.insert(X(id), pose);
                nodes = nodes.max(id + 1);
            }
            Some(&"EDGE_SE2") => {
                let (a, b): (u32, u32) = (f[1].parse()?, f[2].parse()?);
                let measured = SE2::new(num(5)?, num(3)?, num(4)?);
                let (i11, i12, i13, i22, i23, i33) = (num(6)?, num(7)?, num(8)?, num(9)?, num(10)?, num(11)?);
                // factrs orders rotation first.
                let inf = Matrix3::new(i33, i13, i23, i13, i11, i12, i23, i12, i22);
                let noise = GaussianNoise::from_matrix_inf(inf.as_view()).ok_or("information not positive definite")?;
                let between = BetweenResidual::new(measured);
                if b == a + 1 {
                    graph.add_factor(fac![between, (X(a), X(b)), noise]);
                } else {
                    loops += 1;
                    graph.add_factor(fac![between, (X(a), X(b)), noise, Cauchy::new(c)]);
                }
            }
            _ => {}
        }
    }
    let loaded_s = started.elapsed().as_secs_f64();

    let t = Instant::now();
    let solution = match method {
        "lm" => {
            let mut params = LevenParams::default();
            params.base.max_iterations = 100;
            LevenMarquardt::new(params, graph).optimize(values)
        }
        "gnc" => {
            let mut params: GncParams<LevenMarquardt> = GncParams::default();
            params.base.max_iterations = 100;
            GraduatedNonConvexity::<GncGemanMcClure, _>::new(params, graph).optimize(values)
        }
        other => return Err(format!("unknown method {other}").into()),
    };
    let solve_s = t.elapsed().as_secs_f64();
    let solution = solution.map_err(|e| format!("{e:?}"))?;

    let mut out = std::io::BufWriter::new(std::fs::File::create(out_path)?);
    for k in 0..nodes {
        let p: &SE2 = solution.get(X(k)).ok_or("a node without a solution")?;
        let (s, co) = p.theta().sin_cos();
        writeln!(out, "{co:e} {:e} 0 {:e} {s:e} {co:e} 0 {:e} 0 0 1 0", -s, p.x(), p.y())?;
    }
    out.flush()?;
    println!(
        "{{\"method\": \"{method}\", \"cauchy_c\": {c}, \"nodes\": {nodes}, \"loops\": {loops}, \"load_s\": {loaded_s:.3}, \"solve_s\": {solve_s:.3}}}"
    );
    Ok(())
}
