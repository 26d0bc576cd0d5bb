//! A map from the robot's own drive: an SE(2) pose graph of odometry, verified loop closures
//! ([`loops`]) and optionally GNSS positions ([`gnss_log`], [`anchor`]), optimised with a robust loss
//! on the loops and the positions ([`solve`]), so that one wrong loop or GNSS sample does not bend
//! the map. docs/map.md, "Maps without poses".

pub(crate) mod anchor;
pub(crate) mod gnss_log;
pub(crate) mod loops;
pub(crate) mod solve;

use nalgebra::{Matrix2, Matrix3};

use crate::register::Pose2;

/// What an edge comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum EdgeKind {
    /// Consecutive scans of the odometry (or a weak link across a break of it).
    Odometry,
    /// A verified loop closure (under the robust loss).
    Loop,
}

/// A measured relative pose: `to`'s pose in `from`'s frame, with its information (inverse
/// covariance of x, y, yaw).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Edge {
    pub(crate) from: usize,
    pub(crate) to: usize,
    pub(crate) measured: Pose2,
    pub(crate) information: Matrix3<f64>,
    pub(crate) kind: EdgeKind,
}

/// A measured position (GNSS, under the robust loss): the point at `lever` in `node`'s frame (the
/// antenna) is at `position` in the graph's frame, with the information (inverse covariance) of x
/// and y.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Prior {
    pub(crate) node: usize,
    pub(crate) position: [f64; 2],
    pub(crate) lever: [f64; 2],
    pub(crate) information: Matrix2<f64>,
}

/// The poses of a drive (one node a scan), the edges between them and the positions measured of
/// them. Every node k > 0 has an odometry edge from k - 1 (the chain the solver is preconditioned
/// with). Without priors node 0 is held where it is; with them they place the graph.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PoseGraph {
    pub(crate) poses: Vec<Pose2>,
    pub(crate) edges: Vec<Edge>,
    pub(crate) priors: Vec<Prior>,
}

/// Information of independent x, y and yaw standard deviations (m, m, rad).
pub(crate) fn diagonal_information(sigma_xy_m: f64, sigma_yaw_rad: f64) -> Matrix3<f64> {
    let (a, b) = (sigma_xy_m.powi(-2), sigma_yaw_rad.powi(-2));
    Matrix3::from_diagonal(&nalgebra::Vector3::new(a, a, b))
}

impl PoseGraph {
    /// The graph of an odometry chain: the nodes at `poses`, an odometry edge between consecutive
    /// ones with the information `information(k)` of the step from k - 1 to k.
    pub(crate) fn chain(poses: Vec<Pose2>, information: impl Fn(usize) -> Matrix3<f64>) -> Self {
        let edges = (1..poses.len())
            .map(|k| Edge {
                from: k - 1,
                to: k,
                measured: poses[k - 1].inverse().compose(&poses[k]),
                information: information(k),
                kind: EdgeKind::Odometry,
            })
            .collect();
        PoseGraph { poses, edges, priors: Vec::new() }
    }
}
