//! Exact integer distance kernel for int8 map descriptors.
//!
//! The query is quantised once to i16 (`q ≈ qs · q16`, 15 bits, far finer than the map's 8-bit codes);
//! per entry the kernel sums `q16 · c` and `c · c` in integers, so
//! `|q - s·c|² = |q|² - 2·qs·s·(q16·c) + s²·(c·c)` needs one f64 expression per entry. Integer sums are
//! exact, so every implementation (the portable loop, its AVX2 compilation chosen at run time, NEON on
//! ARM) gives bit-identical distances on every CPU. Sums run in i32 over blocks of [`BLOCK`] values,
//! which cannot overflow (`BLOCK · 32767 · 127 < 2³¹`), and blocks add up in i64.

/// Values summed in i32 before the sum is widened.
const BLOCK: usize = 256;
/// From this many stored values on, the rows are split over rayon's threads (all cores); each row's
/// distance is computed the same way wherever it runs.
pub(crate) const PARALLEL_MIN_VALUES: usize = 1 << 21;

/// A query descriptor quantised for the kernel; reuse it between queries (no allocation once sized).
#[derive(Debug, Default, Clone)]
pub(crate) struct QuantisedQuery {
    codes: Vec<i16>,
    scale: f64,
    norm_squared: f64,
}

impl QuantisedQuery {
    /// Buffers for queries of `dim` values.
    pub(crate) fn with_dim(dim: usize) -> Self {
        QuantisedQuery { codes: Vec::with_capacity(dim), scale: 1.0, norm_squared: 0.0 }
    }

    /// Quantise `query` into the buffers of `self`.
    pub(crate) fn set(&mut self, query: &[f32]) {
        let peak = query.iter().fold(0f32, |m, v| m.max(v.abs()));
        self.scale = if peak > 0.0 { peak as f64 / 32767.0 } else { 1.0 };
        self.norm_squared = query.iter().map(|&v| (v as f64) * (v as f64)).sum();
        self.codes.clear();
        let inv = 1.0 / self.scale;
        self.codes.extend(query.iter().map(|&v| ((v as f64) * inv).round().clamp(-32767.0, 32767.0) as i16));
    }
}

/// Squared distances from `query` to every row of `codes` (rows of `query`'s length, one scale each);
/// a large map's rows are split over all cores.
pub(crate) fn distances_squared(query: &QuantisedQuery, codes: &[i8], scales: &[f32], out: &mut [f32]) {
    use rayon::prelude::*;
    let dim = query.codes.len().max(1);
    // A small map never asks for rayon's pool: its first use starts the pool's threads (allocating).
    if codes.len() < PARALLEL_MIN_VALUES {
        return distances_one_thread(query, codes, scales, out);
    }
    let threads = rayon::current_num_threads();
    if threads < 2 {
        return distances_one_thread(query, codes, scales, out);
    }
    let rows = out.len().div_ceil(threads).max(1);
    out.par_chunks_mut(rows)
        .zip(codes.par_chunks(rows * dim))
        .zip(scales.par_chunks(rows))
        .for_each(|((o, c), s)| distances_one_thread(query, c, s, o));
}

/// Start rayon's pool now when a map of `values` stored values will split its distances over it,
/// so that the pool's one-time start (its threads, allocating) comes before the first query.
pub(crate) fn start_threads_for(values: usize) {
    if values >= PARALLEL_MIN_VALUES {
        rayon::current_num_threads();
    }
}

/// [`distances_squared`] on the calling thread.
pub(crate) fn distances_one_thread(query: &QuantisedQuery, codes: &[i8], scales: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe { distances_avx2(query, codes, scales, out) };
            return;
        }
    }
    distances_portable(query, codes, scales, out);
}

/// The kernel with AVX2 sums ([`sums_avx2`]); the per-entry arithmetic is shared with the portable one.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn distances_avx2(query: &QuantisedQuery, codes: &[i8], scales: &[f32], out: &mut [f32]) {
    // SAFETY: AVX2 is enabled for this function, so for the sums it calls.
    rows(query, codes, scales, out, |q, c| unsafe { sums_avx2(q, c) });
}

/// The kernel for the build's baseline instruction set.
pub(crate) fn distances_portable(query: &QuantisedQuery, codes: &[i8], scales: &[f32], out: &mut [f32]) {
    rows(query, codes, scales, out, sums);
}

#[inline(always)]
fn rows(
    query: &QuantisedQuery,
    codes: &[i8],
    scales: &[f32],
    out: &mut [f32],
    sums: impl Fn(&[i16], &[i8]) -> (i64, i64),
) {
    let dim = query.codes.len();
    if dim == 0 {
        out.fill(0.0);
        return;
    }
    for ((slot, row), &s) in out.iter_mut().zip(codes.chunks_exact(dim)).zip(scales) {
        let (dot, norm) = sums(&query.codes, row);
        let s = s as f64;
        let d = query.norm_squared - 2.0 * query.scale * s * dot as f64 + s * s * norm as f64;
        *slot = d as f32;
    }
}

/// `(Σ q·c, Σ c·c)` over the common length of `q` and `c`.
fn sums(q: &[i16], c: &[i8]) -> (i64, i64) {
    let (mut dot, mut norm) = (0i64, 0i64);
    for (qb, cb) in q.chunks(BLOCK).zip(c.chunks(BLOCK)) {
        let (mut d, mut n) = (0i32, 0i32);
        for (&a, &b) in qb.iter().zip(cb) {
            let b = b as i32;
            d += a as i32 * b;
            n += b * b;
        }
        dot += d as i64;
        norm += n as i64;
    }
    (dot, norm)
}

/// [`sums`] with AVX2: 16 values a step (sign-extend the codes to i16, `vpmaddwd`), the eight i32
/// lanes widened to i64 every [`BLOCK`] values, the remainder by [`sums`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sums_avx2(q: &[i16], c: &[i8]) -> (i64, i64) {
    use std::arch::x86_64::*;
    let n = q.len().min(c.len());
    let vector = n - n % 16;
    let (mut dot, mut norm) = (0i64, 0i64);
    let mut i = 0;
    while i < vector {
        let end = (i + BLOCK).min(vector);
        let (mut d, mut nn) = (_mm256_setzero_si256(), _mm256_setzero_si256());
        while i < end {
            // SAFETY: i + 16 <= vector <= both lengths; unaligned loads.
            let (qv, cv) = unsafe {
                (
                    _mm256_loadu_si256(q.as_ptr().add(i) as *const __m256i),
                    _mm256_cvtepi8_epi16(_mm_loadu_si128(c.as_ptr().add(i) as *const __m128i)),
                )
            };
            d = _mm256_add_epi32(d, _mm256_madd_epi16(qv, cv));
            nn = _mm256_add_epi32(nn, _mm256_madd_epi16(cv, cv));
            i += 16;
        }
        let (mut dl, mut nl) = ([0i32; 8], [0i32; 8]);
        // SAFETY: each array holds exactly one 256-bit vector.
        unsafe {
            _mm256_storeu_si256(dl.as_mut_ptr() as *mut __m256i, d);
            _mm256_storeu_si256(nl.as_mut_ptr() as *mut __m256i, nn);
        }
        dot += dl.iter().map(|&v| v as i64).sum::<i64>();
        norm += nl.iter().map(|&v| v as i64).sum::<i64>();
    }
    let (td, tn) = sums(&q[vector..n], &c[vector..n]);
    (dot + td, norm + tn)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pseudo(seed: u64, n: usize) -> Vec<f32> {
        let mut s = seed | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 24) as f32 - 0.5
            })
            .collect()
    }

    #[test]
    fn dispatched_and_portable_kernels_agree_bit_for_bit() {
        let dim = 1000;
        let q = pseudo(3, dim);
        let codes: Vec<i8> = pseudo(5, dim * 7).iter().map(|v| (v * 254.0) as i8).collect();
        let scales: Vec<f32> = (0..7).map(|i| 0.001 + i as f32 * 1e-4).collect();
        let mut query = QuantisedQuery::default();
        query.set(&q);
        let (mut a, mut b) = (vec![0f32; 7], vec![0f32; 7]);
        // 1000 values: whole blocks, a partial block and a remainder that is not a multiple of 16.
        distances_squared(&query, &codes, &scales, &mut a);
        distances_portable(&query, &codes, &scales, &mut b);
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_map_split_over_threads_gives_the_distances_of_one_thread() {
        let dim = 4096;
        let rows = PARALLEL_MIN_VALUES / dim + 37;
        let codes: Vec<i8> = pseudo(9, dim * rows).iter().map(|v| (v * 254.0) as i8).collect();
        let scales: Vec<f32> = (0..rows).map(|i| 0.002 + (i % 13) as f32 * 1e-4).collect();
        let mut query = QuantisedQuery::default();
        query.set(&pseudo(21, dim));
        let (mut a, mut b) = (vec![0f32; rows], vec![0f32; rows]);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        pool.install(|| distances_squared(&query, &codes, &scales, &mut a));
        distances_one_thread(&query, &codes, &scales, &mut b);
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(a.iter().all(|v| *v > 0.0));
    }

    #[test]
    fn matches_the_decoded_distance_and_survives_extreme_codes() {
        let dim = 8192;
        let q: Vec<f32> = pseudo(11, dim).iter().map(|v| v / 30.0).collect();
        // Every code at the extreme: the i32 block sums must not overflow.
        let codes = vec![-127i8; dim];
        let scale = 0.004f32;
        let mut query = QuantisedQuery::default();
        query.set(&q);
        let mut out = [0f32];
        distances_squared(&query, &codes, &[scale], &mut out);
        let exact: f64 = q.iter().map(|&v| (v as f64 + 127.0 * scale as f64).powi(2)).sum();
        assert!((out[0] as f64 - exact).abs() < 1e-4 * exact, "{} vs {exact}", out[0]);
        let max_query = vec![1.0f32; dim];
        query.set(&max_query);
        distances_squared(&query, &codes, &[scale], &mut out);
        let exact = dim as f64 * (1.0 + 127.0 * scale as f64).powi(2);
        assert!((out[0] as f64 - exact).abs() < 1e-5 * exact, "{} vs {exact}", out[0]);
    }
}
