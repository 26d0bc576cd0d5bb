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
    /// The nodes and edges in g2o's text (`VERTEX_SE2 id x y yaw`, `EDGE_SE2 from to x y yaw` and
    /// the upper triangle of the information, `FIX 0` where no prior places the graph). Priors are
    /// not written.
    pub(crate) fn write_g2o(&self, mut out: impl std::io::Write) -> std::io::Result<()> {
        for (k, p) in self.poses.iter().enumerate() {
            writeln!(out, "VERTEX_SE2 {k} {:e} {:e} {:e}", p.x, p.y, p.yaw)?;
        }
        for e in &self.edges {
            let (m, i) = (e.measured, e.information);
            writeln!(
                out,
                "EDGE_SE2 {} {} {:e} {:e} {:e} {:e} {:e} {:e} {:e} {:e} {:e}",
                e.from,
                e.to,
                m.x,
                m.y,
                m.yaw,
                i[(0, 0)],
                i[(0, 1)],
                i[(0, 2)],
                i[(1, 1)],
                i[(1, 2)],
                i[(2, 2)]
            )?;
        }
        if self.priors.is_empty() && !self.poses.is_empty() {
            writeln!(out, "FIX 0")?;
        }
        Ok(())
    }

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn g2o_text_has_a_vertex_a_node_and_an_edge_an_edge() {
        let poses = vec![Pose2::new(0.0, 0.0, 0.0), Pose2::new(1.0, 0.0, 0.5), Pose2::new(1.5, 1.0, 1.0)];
        let mut graph = PoseGraph::chain(poses, |_| diagonal_information(0.1, 0.01));
        graph.edges.push(Edge {
            from: 0,
            to: 2,
            measured: Pose2::new(1.5, 1.0, 1.0),
            information: diagonal_information(0.2, 0.02),
            kind: EdgeKind::Loop,
        });
        let mut text = Vec::new();
        graph.write_g2o(&mut text).unwrap();
        let text = String::from_utf8(text).unwrap();
        let lines: Vec<Vec<&str>> = text.lines().map(|l| l.split(' ').collect()).collect();
        assert_eq!(lines.len(), 3 + 3 + 1, "{text}");
        assert_eq!(lines[1][..2], ["VERTEX_SE2", "1"]);
        let number = |s: &str| s.parse::<f64>().unwrap();
        assert_eq!(lines[1][2..].iter().map(|s| number(s)).collect::<Vec<_>>(), [1.0, 0.0, 0.5]);
        let edge = &lines[4];
        assert_eq!(edge[..3], ["EDGE_SE2", "1", "2"]);
        let values: Vec<f64> = edge[3..].iter().map(|s| number(s)).collect();
        let step = Pose2::new(1.0, 0.0, 0.5).inverse().compose(&Pose2::new(1.5, 1.0, 1.0));
        assert!((values[0] - step.x).abs() < 1e-12 && (values[1] - step.y).abs() < 1e-12);
        assert!((values[3] - 100.0).abs() < 1e-9 && values[4] == 0.0 && (values[8] - 1e4).abs() < 1e-6);
        assert_eq!(lines[5][..3], ["EDGE_SE2", "0", "2"]);
        assert_eq!(lines[6], ["FIX", "0"]);
    }
}
