//! Levenberg-Marquardt on an SE(2) pose graph with factrs (its sparse Cholesky), under a graduated
//! Cauchy loss on the loop edges and the position priors.
//!
//! - **Terms**: an edge i -> j measuring Z is factrs's between residual of the two poses, with the
//!   edge's information; a prior measuring z at lever l of node i is `t_i + R_i l - z`
//!   ([`AntennaPrior`]). Odometry edges are plain least squares, loop edges and priors under
//!   factrs's Cauchy loss `c^2 ln(1 + s / c^2) / 2` (s: the term's squared Mahalanobis error).
//! - **Graduated**: c starts where every robust term's initial cost is inside it (the least-squares
//!   solution) and quarters in c^2 each stage down to `cauchy_c`, each stage solved from the last,
//!   so that the loops and positions that agree pull the map together first and the one that does
//!   not loses its weight as c falls (graduated non-convexity).
//! - **Gauge**: without priors node 0 is held where it is; with them they place the graph.
//!
//! factrs replaced the project's own conjugate-gradient solver (docs/map.md, "The solver: factrs
//! measured": the same solution about 200 times faster on KITTI 00). Costs and weights are reported
//! with the project's own error of an edge, `Z^-1 (X_i^-1 X_j)` as (x, y, yaw), which equals
//! factrs's for the small errors of a solution.

use std::fmt;

use factrs::containers::{Graph, Values};
use factrs::core::{BetweenResidual, GaussianNoise, LevenMarquardt, PriorResidual, SE2};
use factrs::linalg::{vectorx, ForwardProp, Numeric, VectorX};
use factrs::optimizers::LevenParams;
use factrs::residuals::Residual1;
use factrs::robust::Cauchy;
use factrs::traits::{Optimizer, Variable};
use factrs::{assign_symbols, fac};
use nalgebra::{Const, Matrix3, Vector2, Vector3};

use super::{EdgeKind, PoseGraph, Prior};
use crate::register::{wrap_angle, Pose2};

assign_symbols!(N: SE2);

/// Settings of [`optimise`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SolveParams {
    /// Final Cauchy scale of the loop edges and the priors (in units of their standard deviation);
    /// `None`: plain least squares on every term.
    pub(crate) cauchy_c: Option<f64>,
    /// Levenberg-Marquardt iterations per stage of c.
    pub(crate) iterations: usize,
}

impl Default for SolveParams {
    fn default() -> Self {
        SolveParams { cauchy_c: Some(DEFAULT_CAUCHY_C), iterations: 100 }
    }
}

/// Default final Cauchy scale: a loop or prior 3 standard deviations off keeps half its weight.
pub(crate) const DEFAULT_CAUCHY_C: f64 = 3.0;

/// What [`optimise`] did.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Solved {
    /// Cost (with the final loss) before and after.
    pub(crate) cost_before: f64,
    pub(crate) cost_after: f64,
    /// Stages of the Cauchy scale solved.
    pub(crate) stages: usize,
    /// Per edge, in the graph's order: its final cost `s` and robust weight (1 for odometry).
    pub(crate) edge_cost: Vec<f64>,
    pub(crate) edge_weight: Vec<f64>,
    /// Per prior, in the graph's order: its final cost and robust weight.
    pub(crate) prior_cost: Vec<f64>,
    pub(crate) prior_weight: Vec<f64>,
}

/// Why the graph cannot be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub(crate) enum SolveError {
    /// An edge refers to a node that does not exist, or a node lacks its odometry edge.
    #[error("graph: {0}")]
    Structure(String),
    /// A pose, measurement or information that is not finite, or an information that is not
    /// positive definite.
    #[error("graph: {0}")]
    Values(String),
    /// The solver stopped without a solution.
    #[error("graph: the solver failed ({0})")]
    Solver(String),
}

/// Standard deviation that holds node 0 where it is (without priors the graph's frame is the first
/// scan's).
const ANCHOR_SIGMA: f64 = 1e-5;

/// Optimise `graph.poses` in place.
pub(crate) fn optimise(graph: &mut PoseGraph, params: &SolveParams) -> Result<Solved, SolveError> {
    check(graph)?;
    let final_c2 = params.cauchy_c.map(|c| c * c);
    let initial = Costs::of(graph, &graph.poses);
    let cost_before = initial.total(graph, final_c2);
    // The schedule of c^2: from above the largest initial robust cost down to the final one.
    let mut stages = Vec::new();
    if let Some(c2) = final_c2 {
        let loops = graph.edges.iter().zip(&initial.edges).filter(|(e, _)| e.kind == EdgeKind::Loop).map(|(_, s)| *s);
        let mut stage = loops.chain(initial.priors.iter().copied()).fold(c2, f64::max);
        while stage > c2 {
            stages.push(Some(stage));
            stage /= 4.0;
        }
    }
    stages.push(final_c2);
    for &c2 in &stages {
        let mut values = Values::new();
        for (k, p) in graph.poses.iter().enumerate() {
            values.insert(N(k as u32), SE2::new(p.yaw, p.x, p.y));
        }
        let mut lm = LevenParams::default();
        lm.base.max_iterations = params.iterations;
        let solution = LevenMarquardt::new(lm, factors(graph, c2)?)
            .optimize(values)
            .map_err(|e| SolveError::Solver(format!("{e:?}")))?;
        for (k, p) in graph.poses.iter_mut().enumerate() {
            let v: &SE2 = solution.get(N(k as u32)).ok_or_else(|| SolveError::Solver(format!("node {k} lost")))?;
            *p = Pose2::new(v.x(), v.y(), wrap_angle(v.theta()));
        }
    }
    let last = Costs::of(graph, &graph.poses);
    let edge_weight = graph.edges.iter().zip(&last.edges).map(|(e, &s)| weight(e.kind, s, final_c2)).collect();
    let prior_weight = last.priors.iter().map(|&s| weight(EdgeKind::Loop, s, final_c2)).collect();
    Ok(Solved {
        cost_before,
        cost_after: last.total(graph, final_c2),
        stages: stages.len(),
        edge_cost: last.edges,
        edge_weight,
        prior_cost: last.priors,
        prior_weight,
    })
}

/// The graph's terms for factrs, the robust ones under the Cauchy scale `c2` (squared).
fn factors(graph: &PoseGraph, c2: Option<f64>) -> Result<Graph, SolveError> {
    let not_definite = |what: String| SolveError::Values(format!("{what}: information not positive definite"));
    let mut factors = Graph::new();
    if graph.priors.is_empty() {
        let p = graph.poses[0];
        let noise = GaussianNoise::<3>::from_scalar_sigma(ANCHOR_SIGMA);
        factors.add_factor(fac![PriorResidual::new(SE2::new(p.yaw, p.x, p.y)), N(0), noise]);
    }
    for (k, e) in graph.edges.iter().enumerate() {
        // factrs's tangent is (yaw, x, y); the information is (x, y, yaw).
        let i = e.information;
        let inf = Matrix3::new(
            i[(2, 2)],
            i[(2, 0)],
            i[(2, 1)],
            i[(0, 2)],
            i[(0, 0)],
            i[(0, 1)],
            i[(1, 2)],
            i[(1, 0)],
            i[(1, 1)],
        );
        let noise =
            GaussianNoise::<3>::from_matrix_inf(inf.as_view()).ok_or_else(|| not_definite(format!("edge {k}")))?;
        let between = BetweenResidual::new(SE2::new(e.measured.yaw, e.measured.x, e.measured.y));
        let (from, to) = (N(e.from as u32), N(e.to as u32));
        match (e.kind, c2) {
            (EdgeKind::Loop, Some(c2)) => factors.add_factor(fac![between, (from, to), noise, Cauchy::new(c2.sqrt())]),
            _ => factors.add_factor(fac![between, (from, to), noise]),
        }
    }
    for (k, p) in graph.priors.iter().enumerate() {
        let noise = GaussianNoise::<2>::from_matrix_inf(p.information.as_view())
            .ok_or_else(|| not_definite(format!("prior {k}")))?;
        let prior = AntennaPrior { position: p.position, lever: p.lever };
        let key = N(p.node as u32);
        match c2 {
            Some(c2) => factors.add_factor(fac![prior, key, noise, Cauchy::new(c2.sqrt())]),
            None => factors.add_factor(fac![prior, key, noise]),
        }
    }
    Ok(factors)
}

/// A measured position of the point at `lever` in a node's frame (a GNSS antenna).
#[derive(Clone, Debug)]
pub(crate) struct AntennaPrior {
    position: [f64; 2],
    lever: [f64; 2],
}

#[factrs::mark]
impl Residual1 for AntennaPrior {
    type Differ = ForwardProp<<Self as Residual1>::DimIn>;
    type V1 = SE2;
    type DimIn = <SE2 as Variable>::Dim;
    type DimOut = Const<2>;

    fn residual1<T: Numeric>(&self, v: SE2<T>) -> VectorX<T> {
        let (s, c) = (v.theta().sin(), v.theta().cos());
        let [lx, ly] = self.lever.map(T::from);
        vectorx![
            v.x() + c * lx - s * ly - T::from(self.position[0]),
            v.y() + s * lx + c * ly - T::from(self.position[1])
        ]
    }
}

impl fmt::Display for AntennaPrior {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "AntennaPrior({:?} at lever {:?})", self.position, self.lever)
    }
}

/// Each edge's and each prior's cost `s` at some poses.
struct Costs {
    edges: Vec<f64>,
    priors: Vec<f64>,
}

impl Costs {
    fn of(graph: &PoseGraph, poses: &[Pose2]) -> Self {
        Costs {
            edges: graph.edges.iter().map(|e| edge_cost(poses, e)).collect(),
            priors: graph.priors.iter().map(|p| prior_cost(poses, p)).collect(),
        }
    }

    /// The total under the Cauchy scale `c2` (squared) of the robust terms.
    fn total(&self, graph: &PoseGraph, c2: Option<f64>) -> f64 {
        let robust = |s: f64| c2.map_or(s, |c2| c2 * (s / c2).ln_1p());
        let edges: f64 = graph
            .edges
            .iter()
            .zip(&self.edges)
            .map(|(e, &s)| if e.kind == EdgeKind::Loop { robust(s) } else { s })
            .sum();
        edges + self.priors.iter().map(|&s| robust(s)).sum::<f64>()
    }
}

fn check(graph: &PoseGraph) -> Result<(), SolveError> {
    let n = graph.poses.len();
    if let Some(p) = graph.poses.iter().position(|p| ![p.x, p.y, p.yaw].iter().all(|v| v.is_finite())) {
        return Err(SolveError::Values(format!("pose {p} is not finite")));
    }
    let mut chained = vec![false; n];
    for (k, e) in graph.edges.iter().enumerate() {
        if e.from >= n || e.to >= n || e.from == e.to {
            return Err(SolveError::Structure(format!("edge {k} joins {} and {} of {n} nodes", e.from, e.to)));
        }
        let m = e.measured;
        let finite = [m.x, m.y, m.yaw].iter().chain(e.information.iter()).all(|v| v.is_finite());
        let symmetric = (e.information - e.information.transpose()).abs().max() <= 1e-9 * e.information.abs().max();
        if !finite || !symmetric || e.information.cholesky().is_none() {
            return Err(SolveError::Values(format!("edge {k}: not finite or not positive definite")));
        }
        if e.kind == EdgeKind::Odometry && e.to == e.from + 1 {
            chained[e.to] = true;
        }
    }
    for (k, p) in graph.priors.iter().enumerate() {
        if p.node >= n {
            return Err(SolveError::Structure(format!("prior {k} is of node {} of {n}", p.node)));
        }
        let finite = p.position.iter().chain(&p.lever).chain(p.information.iter()).all(|v| v.is_finite());
        let symmetric = (p.information - p.information.transpose()).abs().max() <= 1e-9 * p.information.abs().max();
        if !finite || !symmetric || p.information.cholesky().is_none() {
            return Err(SolveError::Values(format!("prior {k}: not finite or not positive definite")));
        }
    }
    if let Some(k) = (1..n).find(|&k| !chained[k]) {
        return Err(SolveError::Structure(format!("node {k} has no odometry edge from node {}", k - 1)));
    }
    Ok(())
}

/// The robust weight of an edge of cost `s` under the Cauchy scale `c2` (squared); a prior's is a
/// loop's.
fn weight(kind: EdgeKind, s: f64, c2: Option<f64>) -> f64 {
    match (kind, c2) {
        (EdgeKind::Loop, Some(c2)) => 1.0 / (1.0 + s / c2),
        _ => 1.0,
    }
}

/// The cost `s` of an edge: its error `Z^-1 (X_i^-1 X_j)` as (x, y, yaw) under its information.
fn edge_cost(poses: &[Pose2], e: &super::Edge) -> f64 {
    let (pi, pj, z) = (poses[e.from], poses[e.to], e.measured);
    let step = z.inverse().compose(&pi.inverse().compose(&pj));
    let error = Vector3::new(step.x, step.y, wrap_angle(step.yaw));
    (error.transpose() * e.information * error)[0]
}

/// The cost `s` of a prior.
fn prior_cost(poses: &[Pose2], p: &Prior) -> f64 {
    let pose = poses[p.node];
    let (s, c) = pose.yaw.sin_cos();
    let [lx, ly] = p.lever;
    let error = Vector2::new(pose.x + c * lx - s * ly - p.position[0], pose.y + s * lx + c * ly - p.position[1]);
    (error.transpose() * p.information * error)[0]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{diagonal_information, Edge, Prior};
    use crate::rng::Rng;
    use nalgebra::Matrix2;

    /// A square loop of `laps` laps, 1 m steps, 40 m sides: the truth, and an odometry with a yaw
    /// bias and noise.
    fn square_drive(laps: usize, seed: u64) -> (Vec<Pose2>, Vec<Pose2>) {
        let side = 40;
        let mut truth = vec![Pose2::default()];
        for k in 0..4 * side * laps {
            let turn = if (k + 1) % side == 0 { std::f64::consts::FRAC_PI_2 } else { 0.0 };
            truth.push(truth[k].compose(&Pose2::new(1.0, 0.0, turn)));
        }
        let mut rng = Rng::new(seed);
        let mut odom = vec![truth[0]];
        for k in 1..truth.len() {
            let step = truth[k - 1].inverse().compose(&truth[k]);
            let noisy = Pose2::new(
                step.x * 1.01 + 0.01 * rng.gaussian(),
                step.y + 0.01 * rng.gaussian(),
                step.yaw + 0.004 + 0.002 * rng.gaussian(),
            );
            odom.push(odom[k - 1].compose(&noisy));
        }
        (truth, odom)
    }

    fn graph_with_loops(
        truth: &[Pose2],
        odom: &[Pose2],
        loops: &[(usize, usize)],
        wrong: &[(usize, usize, Pose2)],
    ) -> PoseGraph {
        let mut graph = PoseGraph::chain(odom.to_vec(), |_| diagonal_information(0.02, 0.005));
        let loop_info = diagonal_information(0.05, 0.005);
        for &(i, j) in loops {
            let measured = truth[i].inverse().compose(&truth[j]);
            graph.edges.push(Edge { from: i, to: j, measured, information: loop_info, kind: EdgeKind::Loop });
        }
        for &(i, j, measured) in wrong {
            graph.edges.push(Edge { from: i, to: j, measured, information: loop_info, kind: EdgeKind::Loop });
        }
        graph
    }

    /// Largest position error after putting both trajectories' first pose together.
    fn max_error(truth: &[Pose2], poses: &[Pose2]) -> f64 {
        truth.iter().zip(poses).map(|(t, p)| (t.x - p.x).hypot(t.y - p.y)).fold(0.0, f64::max)
    }

    fn rms_error(truth: &[Pose2], poses: &[Pose2]) -> f64 {
        let sum: f64 = truth.iter().zip(poses).map(|(t, p)| (t.x - p.x).powi(2) + (t.y - p.y).powi(2)).sum();
        (sum / truth.len() as f64).sqrt()
    }

    fn true_loops(laps: usize) -> Vec<(usize, usize)> {
        // Every 10th pose of each later lap against the same place on the first.
        (1..laps).flat_map(|lap| (0..160).step_by(10).map(move |k| (k, k + 160 * lap))).collect()
    }

    #[test]
    fn true_loops_take_the_drift_out() {
        let (truth, odom) = square_drive(3, 7);
        let before = max_error(&truth, &odom);
        let mut graph = graph_with_loops(&truth, &odom, &true_loops(3), &[]);
        let solved = optimise(&mut graph, &SolveParams::default()).unwrap();
        let after = max_error(&truth, &graph.poses);
        assert!(before > 30.0, "the odometry drifts: {before} m");
        assert!(after < 1.0, "the loops take most of it out: {after} m (before {before} m)");
        assert!(solved.cost_after < solved.cost_before);
        assert!(solved.edge_weight.iter().all(|&w| w > 0.5), "no loop is down-weighted");
    }

    #[test]
    fn one_wrong_loop_does_not_bend_the_map() {
        let (truth, odom) = square_drive(3, 11);
        // Pose 100 (a side of the first lap) said to be 15 m along and 5 m across from where pose
        // 420 is, and facing another way.
        let wrong_pose = truth[100].inverse().compose(&truth[420]).compose(&Pose2::new(15.0, 5.0, 0.6));
        let wrong = [(100, 420, wrong_pose)];
        let loops = true_loops(3);
        let least_squares = SolveParams { cauchy_c: None, ..SolveParams::default() };
        let mut without = graph_with_loops(&truth, &odom, &loops, &[]);
        optimise(&mut without, &least_squares).unwrap();
        let mut plain = graph_with_loops(&truth, &odom, &loops, &wrong);
        optimise(&mut plain, &least_squares).unwrap();
        let bent = max_error(&without.poses, &plain.poses);
        assert!(bent > 2.0, "least squares follows the wrong loop: {bent} m from the map without it");
        let mut robust = graph_with_loops(&truth, &odom, &loops, &wrong);
        let solved = optimise(&mut robust, &SolveParams::default()).unwrap();
        let moved = max_error(&without.poses, &robust.poses);
        assert!(moved < 0.1, "the robust loss keeps the map: {moved} m from the map without the wrong loop");
        let last = solved.edge_weight.len() - 1;
        assert!(solved.edge_weight[last] < 0.01, "the wrong loop loses its weight: {}", solved.edge_weight[last]);
        let true_weights = &solved.edge_weight[last - loops.len()..last];
        assert!(true_weights.iter().all(|&w| w > 0.5), "the true loops keep theirs: {true_weights:?}");
    }

    /// The square drive's truth in a frame turned by 0.7 rad and moved by (100, -50) m (as the
    /// earth's frame is to the first scan's), and an antenna at `lever` on each pose there.
    fn in_earth_frame(poses: &[Pose2]) -> Vec<Pose2> {
        let frame = Pose2::new(100.0, -50.0, 0.7);
        poses.iter().map(|p| frame.compose(p)).collect()
    }

    fn antenna(p: &Pose2, lever: [f64; 2]) -> [f64; 2] {
        let a = p.compose(&Pose2::new(lever[0], lever[1], 0.0));
        [a.x, a.y]
    }

    /// Priors on every node: the truth's antenna positions with Gaussian noise of `sigma_m`.
    fn priors(truth: &[Pose2], lever: [f64; 2], sigma_m: f64, seed: u64) -> Vec<Prior> {
        let mut rng = Rng::new(seed);
        let information = Matrix2::identity() / (sigma_m * sigma_m);
        truth
            .iter()
            .enumerate()
            .map(|(node, p)| {
                let [x, y] = antenna(p, lever);
                let position = [x + sigma_m * rng.gaussian(), y + sigma_m * rng.gaussian()];
                Prior { node, position, lever, information }
            })
            .collect()
    }

    #[test]
    fn gnss_priors_take_the_drift_out_in_the_earth_frame() {
        let (truth, odom) = square_drive(3, 7);
        let (truth, odom) = (in_earth_frame(&truth), in_earth_frame(&odom));
        let before = max_error(&truth, &odom);
        let lever = [0.5, -0.3];
        let mut graph = graph_with_loops(&truth, &odom, &[], &[]);
        graph.priors = priors(&truth, lever, 1.0, 5);
        let solved = optimise(&mut graph, &SolveParams::default()).unwrap();
        let (after, rms) = (max_error(&truth, &graph.poses), rms_error(&truth, &graph.poses));
        assert!(before > 30.0, "the odometry drifts: {before} m");
        // Priors of 1 m on every node: the RMS well under their sigma, the worst node near it.
        assert!(
            rms < 0.5 && after < 1.5,
            "the priors take it out, without any alignment: RMS {rms} m, largest {after} m"
        );
        assert!(solved.cost_after < solved.cost_before);
        let kept = solved.prior_weight.iter().filter(|&&w| w > 0.5).count();
        assert!(kept as f64 > 0.97 * truth.len() as f64, "{kept} of {} priors keep their weight", truth.len());
    }

    #[test]
    fn bad_gnss_samples_do_not_bend_the_map() {
        let (truth, odom) = square_drive(3, 11);
        let (truth, odom) = (in_earth_frame(&truth), in_earth_frame(&odom));
        let lever = [0.0, 0.0];
        let good = priors(&truth, lever, 1.0, 9);
        // A burst of 5 samples 30 m off (multipath), and one sample 80 m off.
        let mut bad = good.clone();
        for p in &mut bad[200..205] {
            p.position[0] += 30.0;
        }
        bad[400].position[1] -= 80.0;
        let solve = |priors: &[Prior], params: &SolveParams| {
            let mut graph = graph_with_loops(&truth, &odom, &[], &[]);
            graph.priors = priors.to_vec();
            let solved = optimise(&mut graph, params).unwrap();
            (graph.poses, solved)
        };
        let least_squares = SolveParams { cauchy_c: None, ..SolveParams::default() };
        let (without, _) = solve(&good, &SolveParams::default());
        let (plain, _) = solve(&bad, &least_squares);
        let bent = max_error(&without, &plain);
        assert!(bent > 2.0, "least squares follows the bad samples: {bent} m from the map without them");
        let (robust, solved) = solve(&bad, &SolveParams::default());
        let moved = max_error(&without, &robust);
        assert!(moved < 0.1, "the robust loss keeps the map: {moved} m from the map without the bad samples");
        let bad_weights: Vec<f64> = [200, 201, 202, 203, 204, 400].iter().map(|&k| solved.prior_weight[k]).collect();
        // The final loss gives a sample 30 sigma off about 1 / (1 + 30^2 / 3^2) = 0.01 of its weight.
        assert!(bad_weights.iter().all(|&w| w < 0.02), "the bad samples lose their weight: {bad_weights:?}");
    }

    #[test]
    fn bad_priors_are_refused() {
        let (truth, odom) = square_drive(1, 1);
        let mut graph = PoseGraph::chain(odom, |_| diagonal_information(0.02, 0.005));
        graph.priors = priors(&truth, [0.0, 0.0], 1.0, 1);
        let mut wrong_node = graph.clone();
        wrong_node.priors[3].node = 10_000;
        assert!(matches!(optimise(&mut wrong_node, &SolveParams::default()), Err(SolveError::Structure(_))));
        let mut not_finite = graph.clone();
        not_finite.priors[3].position[1] = f64::NAN;
        assert!(matches!(optimise(&mut not_finite, &SolveParams::default()), Err(SolveError::Values(_))));
        let mut singular = graph;
        singular.priors[3].information = Matrix2::zeros();
        assert!(matches!(optimise(&mut singular, &SolveParams::default()), Err(SolveError::Values(_))));
    }

    #[test]
    fn bad_graphs_are_refused() {
        let (_, odom) = square_drive(1, 1);
        let mut graph = PoseGraph::chain(odom.clone(), |_| diagonal_information(0.02, 0.005));
        graph.edges.remove(5);
        assert!(matches!(optimise(&mut graph, &SolveParams::default()), Err(SolveError::Structure(_))));
        let mut graph = PoseGraph::chain(odom.clone(), |_| diagonal_information(0.02, 0.005));
        graph.edges[3].information[(2, 2)] = f64::NAN;
        assert!(matches!(optimise(&mut graph, &SolveParams::default()), Err(SolveError::Values(_))));
        let mut graph = PoseGraph::chain(odom, |_| diagonal_information(0.02, 0.005));
        graph.edges.push(Edge { to: 999, ..graph.edges[0] });
        assert!(matches!(optimise(&mut graph, &SolveParams::default()), Err(SolveError::Structure(_))));
    }
}
