//! Recall@1 and recall@1% of nearest-descriptor retrieval, the paper's protocol.

use crate::model::Descriptor;

/// Retrieval quality over the queries that have a true match.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub(crate) struct RecallReport {
    /// Queries with at least one database entry within the positive threshold.
    pub(crate) queries: usize,
    /// Share of those whose nearest descriptor is a positive.
    pub(crate) recall_at_1: f64,
    /// Share of those with a positive among the nearest 1% (at least 1) of the database.
    pub(crate) recall_at_1pct: f64,
    /// How many entries "1%" is.
    pub(crate) one_percent: usize,
}

fn distance2(a: &[f64; 2], b: &[f64; 2]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// Recall of database retrieval by Euclidean descriptor distance; positives lie within
/// `positive_m` metres of the query position.
pub(crate) fn recall(
    db: &[Descriptor],
    db_positions: &[[f64; 2]],
    queries: &[Descriptor],
    query_positions: &[[f64; 2]],
    positive_m: f64,
) -> RecallReport {
    let one_percent = ((db.len() as f64 / 100.0).round() as usize).max(1);
    let limit2 = positive_m * positive_m;
    let (mut counted, mut hit1, mut hit_pct) = (0usize, 0usize, 0usize);
    let mut order: Vec<(f32, usize)> = Vec::with_capacity(db.len());
    for (q, qp) in queries.iter().zip(query_positions) {
        let is_positive = |i: usize| distance2(&db_positions[i], qp) < limit2;
        if !(0..db.len()).any(is_positive) {
            continue;
        }
        counted += 1;
        order.clear();
        order.extend(db.iter().enumerate().map(|(i, d)| (q.distance_squared(d), i)));
        let k = one_percent.min(order.len());
        order.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
        let nearest = order[..k].iter().min_by(|a, b| a.0.total_cmp(&b.0)).map(|x| x.1);
        if nearest.is_some_and(is_positive) {
            hit1 += 1;
        }
        if order[..k].iter().any(|&(_, i)| is_positive(i)) {
            hit_pct += 1;
        }
    }
    let share = |n: usize| if counted == 0 { 0.0 } else { n as f64 / counted as f64 };
    RecallReport { queries: counted, recall_at_1: share(hit1), recall_at_1pct: share(hit_pct), one_percent }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn d(v: &[f32]) -> Descriptor {
        Descriptor::from_values(v.to_vec())
    }

    #[test]
    fn counts_hits_and_skips_queries_without_positive() {
        let db = vec![d(&[1.0, 0.0]), d(&[0.0, 1.0])];
        let db_pos = vec![[0.0, 0.0], [100.0, 0.0]];
        // query 0: near entry 0 in space, descriptor closest to entry 0 -> hit
        // query 1: near entry 1 in space, descriptor closest to entry 0 -> miss
        // query 2: far from everything -> not counted
        let q = vec![d(&[0.9, 0.1]), d(&[0.8, 0.2]), d(&[0.0, 1.0])];
        let q_pos = vec![[1.0, 0.0], [101.0, 0.0], [500.0, 0.0]];
        let r = recall(&db, &db_pos, &q, &q_pos, 5.0);
        assert_eq!(r.queries, 2);
        assert_eq!(r.recall_at_1, 0.5);
        assert_eq!(r.one_percent, 1);
    }
}
