//! Direct 5x5 convolution, stride 1, zero padding 2, no bias: the light CNN's convolutions on one
//! image in NCHW ([C, H, W] rows). Blocked over output channels: each step keeps a tile of
//! `CO_BLOCK` output channels x `X_TILE` consecutive output positions (of rows laid end to end,
//! [`Geometry`]) in registers and adds every input channel's 25 taps to it, so an input vector is loaded once for `CO_BLOCK` channels and a weight
//! once for `X_TILE` columns. x86-64 picks AVX-512 intrinsics or the portable tile compiled for
//! AVX2 + FMA at run time; aarch64 runs NEON intrinsics (baseline there, no detection); other
//! targets the portable tile as compiled. The zero-padded input is a
//! thread's scratch, grown to the largest shape: no allocation once every shape has run.

use std::cell::RefCell;
use std::fmt;
use std::sync::Arc;

#[cfg(target_arch = "x86_64")]
use super::avx2_fma_here;
use super::{avx512f_here, MIN_SPLIT};

/// Output channels a tile holds.
const CO_BLOCK: usize = 4;
/// Output positions a tile holds (four AVX-512 vectors).
const X_TILE: usize = 64;
const K: usize = 5;
const PAD: usize = 2;

/// A shape or buffer the kernel cannot take.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShapeError(String);

impl fmt::Display for ShapeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "conv5x5: {}", self.0)
    }
}

impl std::error::Error for ShapeError {}

/// One 5x5 convolution of fixed shape, its weights repacked once. Equal: the same shape and the
/// same packed weights (one packing, shared by clones).
#[derive(Clone)]
pub struct Conv5x5 {
    cin: usize,
    cout: usize,
    height: usize,
    width: usize,
    /// Weights as [cout / CO_BLOCK][cin][25][CO_BLOCK], zero rows past `cout`.
    packed: Arc<Vec<f32>>,
}

impl fmt::Debug for Conv5x5 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Conv5x5({} -> {}, {} x {})", self.cin, self.cout, self.height, self.width)
    }
}

impl PartialEq for Conv5x5 {
    fn eq(&self, other: &Self) -> bool {
        (self.cin, self.cout, self.height, self.width) == (other.cin, other.cout, other.height, other.width)
            && Arc::ptr_eq(&self.packed, &other.packed)
    }
}

impl Eq for Conv5x5 {}

thread_local! {
    /// The zero-padded input of the last convolution run on this thread: grown to the largest
    /// one, then reused (no allocation once every shape has run).
    static PADDED: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

impl Conv5x5 {
    /// A convolution of `cin` to `cout` channels on `height` x `width` images with OIHW weights
    /// `[cout, cin, 5, 5]`.
    pub fn new(cin: usize, cout: usize, height: usize, width: usize, weights: &[f32]) -> Result<Self, ShapeError> {
        if cin == 0 || cout == 0 || height == 0 || width == 0 {
            return Err(ShapeError(format!("empty shape: {cin} -> {cout} channels, {height} x {width}")));
        }
        if weights.len() != cout * cin * K * K {
            return Err(ShapeError(format!("{} weights, expected {cout} x {cin} x 5 x 5", weights.len())));
        }
        let blocks = cout.div_ceil(CO_BLOCK);
        let mut packed = vec![0.0; blocks * cin * K * K * CO_BLOCK];
        for co in 0..cout {
            for ci in 0..cin {
                for t in 0..K * K {
                    let (b, c) = (co / CO_BLOCK, co % CO_BLOCK);
                    packed[((b * cin + ci) * K * K + t) * CO_BLOCK + c] = weights[(co * cin + ci) * K * K + t];
                }
            }
        }
        Ok(Conv5x5 { cin, cout, height, width, packed: Arc::new(packed) })
    }

    /// Multiply-adds of one run.
    pub fn multiply_adds(&self) -> usize {
        self.cout * self.cin * K * K * self.height * self.width
    }

    /// The same convolution with every weight's magnitude: run on |x| it gives each output's sum
    /// of |w x|, the scale of its rounding error.
    pub fn magnitudes(&self) -> Conv5x5 {
        Conv5x5 { packed: Arc::new(self.packed.iter().map(|w| w.abs()).collect()), ..self.clone() }
    }

    /// Input channels, output channels, rows, columns.
    pub fn shape(&self) -> (usize, usize, usize, usize) {
        (self.cin, self.cout, self.height, self.width)
    }

    /// Whether this kernel measured faster than tract's convolution on this shape at `threads`
    /// threads on this CPU (docs/model.md "Project kernels (issue #28)"). x86-64
    /// (`examples/conv_bench`): with AVX-512F on every shape of the extractor from 6 x 6 pixels up,
    /// at 1 and 2 threads alike; tract's stays on the 4 x 4 images of the smallest warp (one tile,
    /// three quarters of it dropped) and without AVX-512F (the AVX2 and portable paths are not
    /// measured to be faster). aarch64 (guest instructions under qemu, one thread,
    /// `tools/bench/qemu_insn.py`): [`NEON_MIN_PIXELS`] and [`NEON_MAX_CIN_ANY_SIZE`].
    pub fn faster_than_tract(&self, threads: usize) -> bool {
        // The x86-64 line measured the same at 1 and 2 threads; aarch64 counted at 1 only.
        let _ = threads;
        let pixels = self.height * self.width;
        if cfg!(target_arch = "aarch64") {
            return self.cin <= NEON_MAX_CIN_ANY_SIZE || pixels >= NEON_MIN_PIXELS;
        }
        avx512f_here() && pixels >= MIN_PIXELS
    }

    /// `input` [cin, height, width] -> `output` [cout, height, width], the output channel blocks
    /// shared as `threads` says. Allocates only the first time this thread runs a shape larger than
    /// any before (its padded input scratch); [`Threads::Spawn`] allocates its threads every call.
    pub fn run(&self, input: &[f32], output: &mut [f32], threads: Threads<'_>) -> Result<(), ShapeError> {
        self.run_on(input, output, threads, Path::best())
    }

    /// [`Conv5x5::run`] on the vector path `path` (which the CPU must have).
    fn run_on(&self, input: &[f32], output: &mut [f32], threads: Threads<'_>, path: Path) -> Result<(), ShapeError> {
        let (h, w) = (self.height, self.width);
        if input.len() != self.cin * h * w || output.len() != self.cout * h * w {
            return Err(ShapeError(format!(
                "buffers of {} and {} values, expected {} and {}",
                input.len(),
                output.len(),
                self.cin * h * w,
                self.cout * h * w
            )));
        }
        let g = Geometry::new(self.cin, h, w);
        PADDED.with_borrow_mut(|padded| {
            if padded.len() < self.cin * g.plane {
                padded.resize(self.cin * g.plane, 0.0);
            }
            let padded = &mut padded[..self.cin * g.plane];
            for ci in 0..self.cin {
                let p = &mut padded[ci * g.plane..][..g.plane];
                p[..PAD * g.row].fill(0.0);
                p[(h + PAD) * g.row..].fill(0.0);
                for y in 0..h {
                    let r = &mut p[(y + PAD) * g.row..][..g.row];
                    r[..PAD].fill(0.0);
                    r[PAD..PAD + w].copy_from_slice(&input[(ci * h + y) * w..][..w]);
                    r[PAD + w..].fill(0.0);
                }
            }
            self.run_padded(&g, padded, output, threads, path);
        });
        Ok(())
    }

    fn run_padded(&self, geometry: &Geometry, padded: &[f32], output: &mut [f32], threads: Threads<'_>, path: Path) {
        let (h, w) = (self.height, self.width);
        let blocks = self.cout.div_ceil(CO_BLOCK);
        let packed = &self.packed[..];
        let parts = if self.multiply_adds() < MIN_SPLIT { 1 } else { threads.count().clamp(1, blocks) };
        if parts == 1 {
            return run_blocks(path, geometry, padded, packed, 0..blocks, output);
        }
        // Part i: blocks i * per_part.. of the output, their channels' planes in order (the last
        // part's last block may hold fewer than CO_BLOCK channels).
        let per_part = blocks.div_ceil(parts);
        let part_len = per_part * CO_BLOCK * h * w;
        let run_part = |i: usize, out: &mut [f32]| {
            let first = i * per_part;
            run_blocks(path, geometry, padded, packed, first..(first + per_part).min(blocks), out)
        };
        match threads {
            Threads::One => unreachable!("one part"),
            Threads::Pool(pool) => {
                use rayon::prelude::*;
                pool.install(|| output.par_chunks_mut(part_len).enumerate().for_each(|(i, out)| run_part(i, out)));
            }
            Threads::Spawn(_) => std::thread::scope(|scope| {
                let mut parts = output.chunks_mut(part_len).enumerate();
                let mine = parts.next();
                for (i, out) in parts {
                    scope.spawn(move || run_part(i, out));
                }
                if let Some((i, out)) = mine {
                    run_part(i, out);
                }
            }),
        }
    }
}

/// Which threads share a run's output channel blocks.
#[derive(Clone, Copy, Debug)]
pub enum Threads<'a> {
    /// The calling thread alone.
    One,
    /// A pool's threads (tract's executor, the model's thread budget), one part of the blocks each;
    /// the caller waits.
    Pool(&'a rayon::ThreadPool),
    /// This many threads, the caller one of them and the others started for the call and joined
    /// (the baseline of what starting threads per call costs).
    Spawn(usize),
}

impl Threads<'_> {
    fn count(self) -> usize {
        match self {
            Threads::One => 1,
            Threads::Pool(pool) => pool.current_num_threads(),
            Threads::Spawn(n) => n,
        }
    }
}

/// Where the zero-padded input of one convolution lies in the scratch, and which output
/// positions a tile covers. Each input channel is a plane of h + 4 rows of w + 4 values (two zeros
/// on every side) and a tail of zeros. Output (y, x) is then position p = y (w + 4) + x of the
/// plane, and its tap (ky, kx) the value at p + ky (w + 4) + kx: a tile is `X_TILE` consecutive
/// positions, whole rows and parts of rows, and the 4 positions past each row's end are computed
/// and dropped (w / (w + 4) of the work is used, on images of any width).
#[derive(Clone, Copy)]
struct Geometry {
    cin: usize,
    height: usize,
    width: usize,
    /// Values of a padded row: w + 4.
    row: usize,
    /// Values of a padded input channel: (h + 4) (w + 4) and a tail that the last tile reads.
    plane: usize,
    /// Output positions: h (w + 4).
    span: usize,
}

impl Geometry {
    fn new(cin: usize, height: usize, width: usize) -> Self {
        let row = width + 2 * PAD;
        // The last tile starts before `span` and reads X_TILE + 4 values from 4 rows further on.
        let plane = (height + 2 * PAD) * row + X_TILE + K - 1;
        Geometry { cin, height, width, row, plane, span: height * row }
    }
}

/// Pixels of the smallest image where the kernel measured faster than tract's (6 x 6 faster, 4 x 4
/// slower: [`Conv5x5::faster_than_tract`]).
const MIN_PIXELS: usize = 32;

/// aarch64: pixels of the smallest image on which the NEON kernel runs the extractor's 16- and
/// 32-channel inputs. It counted 11 % to 22 % fewer instructions than tract's from 38 x 38 up,
/// 1 % to 2 % fewer on 19 x 19 to 27 x 27 (left to tract: a margin that another core's or
/// compiler's code could turn) and more from 13 x 13 down (0.34x to 0.88x tract's count: the 4
/// columns computed and dropped per row; on 4 x 4 and 6 x 6 one tile of 64 positions for 16 or 36).
const NEON_MIN_PIXELS: usize = 38 * 38;

/// aarch64: input channels up to which the NEON kernel runs at every image size: on the
/// extractor's first layer (2 channels) it counted 13 % to 93 % fewer instructions than tract's
/// from 9 x 9 up (3 to 15 channels not measured).
const NEON_MAX_CIN_ANY_SIZE: usize = 2;

/// The kernel's vector paths.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Path {
    /// AVX-512F intrinsics ([`avx512::tile`]).
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// The portable code compiled for AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// NEON intrinsics ([`neon::tile`]; NEON is baseline on aarch64).
    #[cfg(target_arch = "aarch64")]
    Neon,
    /// The portable code for the compiled target (fused multiply-adds on aarch64, where only the
    /// tests take it).
    #[cfg_attr(all(target_arch = "aarch64", not(test)), allow(dead_code))]
    Portable,
}

impl Path {
    /// The fastest path this CPU has.
    fn best() -> Path {
        #[cfg(target_arch = "x86_64")]
        {
            if avx512f_here() {
                return Path::Avx512;
            }
            if avx2_fma_here() {
                return Path::Avx2;
            }
        }
        #[cfg(target_arch = "aarch64")]
        return Path::Neon;
        #[cfg(not(target_arch = "aarch64"))]
        Path::Portable
    }

    /// Every path this CPU has, fastest first.
    #[cfg(test)]
    fn here() -> Vec<Path> {
        let mut paths = vec![];
        #[cfg(target_arch = "x86_64")]
        {
            if avx512f_here() {
                paths.push(Path::Avx512);
            }
            if avx2_fma_here() {
                paths.push(Path::Avx2);
            }
        }
        #[cfg(target_arch = "aarch64")]
        paths.push(Path::Neon);
        paths.push(Path::Portable);
        paths
    }
}

/// Output channel blocks `blocks` into `out` (their channels' planes, in order) on `path`.
fn run_blocks(
    path: Path,
    g: &Geometry,
    padded: &[f32],
    packed: &[f32],
    blocks: std::ops::Range<usize>,
    out: &mut [f32],
) {
    match path {
        // SAFETY: the CPU has AVX-512F (Path::here).
        #[cfg(target_arch = "x86_64")]
        Path::Avx512 => unsafe { run_blocks_avx512(g, padded, packed, blocks, out) },
        // SAFETY: the CPU has AVX2 and FMA (Path::here).
        #[cfg(target_arch = "x86_64")]
        Path::Avx2 => unsafe { run_blocks_avx2(g, padded, packed, blocks, out) },
        #[cfg(target_arch = "aarch64")]
        Path::Neon => run_blocks_neon(g, padded, packed, blocks, out),
        Path::Portable => run_blocks_generic::<{ cfg!(target_arch = "aarch64") }>(g, padded, packed, blocks, out),
    }
}

/// Every tile of the output channel blocks `blocks`: `tile(p0, weights, acc)` computes the tile of
/// positions p0.. of one block (its [cin][25][CO_BLOCK] weights) into `acc`, which then goes to
/// `out`.
#[inline(always)]
fn for_each_tile(
    g: &Geometry,
    packed: &[f32],
    blocks: std::ops::Range<usize>,
    out: &mut [f32],
    mut tile: impl FnMut(usize, &[f32], &mut [[f32; X_TILE]; CO_BLOCK]),
) {
    let (h, w) = (g.height, g.width);
    let block_weights = g.cin * K * K * CO_BLOCK;
    let first = blocks.start;
    let mut acc = [[0.0f32; X_TILE]; CO_BLOCK];
    for b in blocks {
        let weights = &packed[b * block_weights..][..block_weights];
        let channels = ((b - first) * CO_BLOCK * h * w)..out.len().min((b + 1 - first) * CO_BLOCK * h * w);
        let out_block = &mut out[channels];
        let live = out_block.len() / (h * w);
        for p0 in (0..g.span).step_by(X_TILE) {
            tile(p0, weights, &mut acc);
            // The tile's positions row by row, the columns past the image dropped.
            let end = (p0 + X_TILE).min(g.span);
            let mut p = p0;
            while p < end {
                let (y, x) = (p / g.row, p % g.row);
                let row_end = ((y + 1) * g.row).min(end);
                if x < w {
                    let n = (w - x).min(row_end - p);
                    for (c, values) in acc.iter().enumerate().take(live) {
                        out_block[(c * h + y) * w + x..][..n].copy_from_slice(&values[p - p0..][..n]);
                    }
                }
                p = row_end;
            }
        }
    }
}

/// The AVX-512 path: each tile in 16 vector registers ([`avx512::tile`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_blocks_avx512(
    g: &Geometry,
    padded: &[f32],
    packed: &[f32],
    blocks: std::ops::Range<usize>,
    out: &mut [f32],
) {
    assert!(padded.len() >= g.cin * g.plane);
    for_each_tile(g, packed, blocks, out, |p0, weights, acc| {
        // The tile reads positions p0 + ky row + kx + l (l < X_TILE) of each of the cin planes: at
        // most span - 1 + 4 row + X_TILE + 3 < plane (Geometry::new), inside `padded` (asserted).
        debug_assert!(p0 < g.span && weights.len() == g.cin * K * K * CO_BLOCK);
        // SAFETY: the reads are in bounds (above); the CPU has AVX-512F (caller).
        unsafe { avx512::tile(padded.as_ptr().add(p0), weights, g.plane, g.row, acc) };
    });
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{CO_BLOCK, K, X_TILE};

    const VECTORS: usize = X_TILE / 16;

    /// One tile of `CO_BLOCK` x `X_TILE` outputs into `acc`: `src` points at the tile's first tap of
    /// input channel 0, `weights` holds the block's [cin][25][CO_BLOCK] taps.
    ///
    /// # Safety
    /// The CPU has AVX-512F; for every input channel ci < weights.len() / (25 CO_BLOCK),
    /// `src + ci * plane + ky * row + x` is readable for ky < 5, x < X_TILE + 4.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn tile(
        src: *const f32,
        weights: &[f32],
        plane: usize,
        row: usize,
        acc: &mut [[f32; X_TILE]; CO_BLOCK],
    ) {
        let mut sum = [_mm512_setzero_ps(); CO_BLOCK * VECTORS];
        for (ci, taps) in weights.chunks_exact(K * K * CO_BLOCK).enumerate() {
            for ky in 0..K {
                // SAFETY: in bounds by the caller's contract.
                let r = unsafe { src.add(ci * plane + ky * row) };
                for kx in 0..K {
                    // SAFETY: kx + 16 j + 16 <= X_TILE + 4, in bounds by the caller's contract.
                    let x: [__m512; VECTORS] = std::array::from_fn(|j| unsafe { _mm512_loadu_ps(r.add(kx + 16 * j)) });
                    for c in 0..CO_BLOCK {
                        let t = _mm512_set1_ps(taps[(ky * K + kx) * CO_BLOCK + c]);
                        for j in 0..VECTORS {
                            sum[c * VECTORS + j] = _mm512_fmadd_ps(t, x[j], sum[c * VECTORS + j]);
                        }
                    }
                }
            }
        }
        for c in 0..CO_BLOCK {
            for j in 0..VECTORS {
                // SAFETY: acc[c] holds X_TILE = 16 VECTORS values.
                unsafe { _mm512_storeu_ps(acc[c][16 * j..].as_mut_ptr(), sum[c * VECTORS + j]) };
            }
        }
    }
}

/// The NEON path: each tile 16 positions at a time in 16 vector registers ([`neon::tile`]).
#[cfg(target_arch = "aarch64")]
fn run_blocks_neon(g: &Geometry, padded: &[f32], packed: &[f32], blocks: std::ops::Range<usize>, out: &mut [f32]) {
    assert!(padded.len() >= g.cin * g.plane);
    for_each_tile(g, packed, blocks, out, |p0, weights, acc| {
        // The same reads as the AVX-512 tile's: inside `padded` (asserted above).
        debug_assert!(p0 < g.span && weights.len() == g.cin * K * K * CO_BLOCK);
        // SAFETY: the reads are in bounds (above).
        unsafe { neon::tile(padded.as_ptr().add(p0), weights, g.plane, g.row, acc) };
    });
}

#[cfg(target_arch = "aarch64")]
mod neon {
    use std::arch::aarch64::*;

    use super::{CO_BLOCK, K, X_TILE};

    /// Positions one pass holds: 4 vectors for each of the `CO_BLOCK` channels, 16 of the 32
    /// registers; with two taps' 4 input vectors and a row's 5 tap vectors 29 are live.
    const SUB: usize = 16;
    const VECTORS: usize = SUB / 4;

    /// The 4 vectors at `$p` in one `ld1` (the consecutive registers it needs named), `$p` then
    /// advanced by `$step` bytes. LLVM splits `vld1q_f32_x4` into single loads.
    macro_rules! load4 {
        ($p:ident, $step:expr, $a:tt, $b:tt, $c:tt, $d:tt) => {{
            let (a, b, c, d): (float32x4_t, float32x4_t, float32x4_t, float32x4_t);
            std::arch::asm!(
                concat!("ld1 {{", $a, ".4s, ", $b, ".4s, ", $c, ".4s, ", $d, ".4s}}, [{p}], {step}"),
                p = inout(reg) $p,
                step = in(reg) $step,
                out($a) a, out($b) b, out($c) c, out($d) d,
                options(readonly, nostack, preserves_flags),
            );
            [a, b, c, d]
        }};
    }

    /// One tile of `CO_BLOCK` x `X_TILE` outputs into `acc`, `SUB` positions a pass: `src` points
    /// at the tile's first tap of input channel 0, `weights` holds the block's [cin][25][CO_BLOCK]
    /// taps (one vector per tap: each multiply-add takes its channel's lane).
    ///
    /// # Safety
    /// For every input channel ci < weights.len() / (25 CO_BLOCK), `src + ci * plane + ky * row +
    /// x` is readable for ky < 5, x < X_TILE + 4.
    pub(super) unsafe fn tile(
        src: *const f32,
        weights: &[f32],
        plane: usize,
        row: usize,
        acc: &mut [[f32; X_TILE]; CO_BLOCK],
    ) {
        for s in (0..X_TILE).step_by(SUB) {
            // SAFETY: the pass reads x < s + SUB + 4 <= X_TILE + 4 (caller's contract).
            let sums = unsafe { pass(src.add(s), weights, plane, row) };
            for (c, sum) in sums.iter().enumerate() {
                for (j, v) in sum.iter().enumerate() {
                    // SAFETY: acc[c] holds X_TILE >= s + 4 j + 4 values.
                    unsafe { vst1q_f32(acc[c][s + 4 * j..].as_mut_ptr(), *v) };
                }
            }
        }
    }

    /// `SUB` positions from `src` of the `CO_BLOCK` channels. One `ld1` loads a tap's 16 inputs,
    /// one the first 4 of a row's 5 tap vectors.
    ///
    /// # Safety
    /// As [`tile`]'s, for x < SUB + 4.
    #[inline(always)]
    unsafe fn pass(src: *const f32, weights: &[f32], plane: usize, row: usize) -> [[float32x4_t; VECTORS]; CO_BLOCK] {
        // SAFETY: no memory access.
        let zero = unsafe { vdupq_n_f32(0.0) };
        let mut sum = [[zero; VECTORS]; CO_BLOCK];
        for (ci, taps) in weights.chunks_exact(K * K * CO_BLOCK).enumerate() {
            for ky in 0..K {
                let row_taps = &taps[ky * K * CO_BLOCK..][..K * CO_BLOCK];
                let mut w = row_taps.as_ptr();
                // SAFETY: the row's 5 taps are the 5 vectors of `row_taps`.
                let t = unsafe {
                    let [a, b, c, d] = load4!(w, 64usize, "v24", "v25", "v26", "v27");
                    [a, b, c, d, vld1q_f32(w)]
                };
                // SAFETY: in bounds by the caller's contract.
                let mut r = unsafe { src.add(ci * plane + ky * row) };
                let [t0, t1, t2, t3, t4] = t;
                // SAFETY: r is src + ci plane + ky row + kx for tap kx (one step a tap), its SUB
                // values in bounds by the caller's contract. The two register sets alternate, so
                // that no load overwrites the inputs of the tap before it (which LLVM would copy).
                unsafe {
                    let x = load4!(r, 4usize, "v28", "v29", "v30", "v31");
                    multiply_add(&mut sum, &x, t0);
                    let x = load4!(r, 4usize, "v20", "v21", "v22", "v23");
                    multiply_add(&mut sum, &x, t1);
                    let x = load4!(r, 4usize, "v28", "v29", "v30", "v31");
                    multiply_add(&mut sum, &x, t2);
                    let x = load4!(r, 4usize, "v20", "v21", "v22", "v23");
                    multiply_add(&mut sum, &x, t3);
                    let x = load4!(r, 4usize, "v28", "v29", "v30", "v31");
                    multiply_add(&mut sum, &x, t4);
                }
            }
        }
        sum
    }

    /// `sum[c][j] += x[j] * t[c]`.
    #[inline(always)]
    fn multiply_add(sum: &mut [[float32x4_t; VECTORS]; CO_BLOCK], x: &[float32x4_t; VECTORS], t: float32x4_t) {
        lane::<0>(&mut sum[0], x, t);
        lane::<1>(&mut sum[1], x, t);
        lane::<2>(&mut sum[2], x, t);
        lane::<3>(&mut sum[3], x, t);
    }

    /// `sum[j] += x[j] * t[LANE]`.
    #[inline(always)]
    fn lane<const LANE: i32>(sum: &mut [float32x4_t; VECTORS], x: &[float32x4_t; VECTORS], t: float32x4_t) {
        for (s, x) in sum.iter_mut().zip(x) {
            // SAFETY: no memory access; NEON is baseline on aarch64.
            *s = unsafe { vfmaq_laneq_f32::<LANE>(*s, *x, t) };
        }
    }

    const _: () = assert!(CO_BLOCK == 4 && VECTORS == 4, "a lane of a tap's vector per channel, 4-vector loads");
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_blocks_avx2(
    g: &Geometry,
    padded: &[f32],
    packed: &[f32],
    blocks: std::ops::Range<usize>,
    out: &mut [f32],
) {
    run_blocks_generic::<true>(g, padded, packed, blocks, out)
}

/// `FUSED`: multiply-adds as fused instructions (where the target has them; a library call
/// elsewhere).
#[inline(always)]
fn run_blocks_generic<const FUSED: bool>(
    g: &Geometry,
    padded: &[f32],
    packed: &[f32],
    blocks: std::ops::Range<usize>,
    out: &mut [f32],
) {
    for_each_tile(g, packed, blocks, out, |p0, weights, acc| tile::<FUSED>(g, padded, weights, p0, acc));
}

/// Positions the portable tile adds up at a time: 4 x 16 sums fit the 16 AVX2 or 32 NEON registers
/// as 8 or 16 vectors.
const SUB_TILE: usize = 16;

/// One tile: `CO_BLOCK` output channels x `X_TILE` positions from `p0`, `SUB_TILE` positions at a
/// time.
#[inline(always)]
fn tile<const FUSED: bool>(
    g: &Geometry,
    padded: &[f32],
    weights: &[f32],
    p0: usize,
    acc: &mut [[f32; X_TILE]; CO_BLOCK],
) {
    for s in (0..X_TILE).step_by(SUB_TILE) {
        let mut sum = [[0.0f32; SUB_TILE]; CO_BLOCK];
        for ci in 0..g.cin {
            let w_ci: &[f32; K * K * CO_BLOCK] =
                weights[ci * K * K * CO_BLOCK..][..K * K * CO_BLOCK].try_into().unwrap();
            for ky in 0..K {
                let row: &[f32; SUB_TILE + K - 1] =
                    padded[ci * g.plane + ky * g.row + p0 + s..][..SUB_TILE + K - 1].try_into().unwrap();
                for kx in 0..K {
                    let taps = &w_ci[(ky * K + kx) * CO_BLOCK..][..CO_BLOCK];
                    for c in 0..CO_BLOCK {
                        let t = taps[c];
                        for l in 0..SUB_TILE {
                            sum[c][l] =
                                if FUSED { t.mul_add(row[kx + l], sum[c][l]) } else { sum[c][l] + t * row[kx + l] };
                        }
                    }
                }
            }
        }
        for c in 0..CO_BLOCK {
            acc[c][s..s + SUB_TILE].copy_from_slice(&sum[c]);
        }
    }
}

/// A graph of one ONNX-style `Conv` (5x5, pads 2, zero bias) on [1, cin, height, width]: tract's
/// own operator for the convolution [`Conv5x5`] computes, the baseline of the equality tests and
/// of `examples/conv_bench`.
pub fn conv5x5_model(
    cin: usize,
    cout: usize,
    height: usize,
    width: usize,
    weights: &[f32],
) -> tract_onnx::prelude::TractResult<tract_onnx::prelude::TypedModel> {
    use tract_core::ops::cnn::{Conv, KernelFormat, PaddingSpec, PoolSpec};
    use tract_core::ops::nn::DataFormat;
    use tract_onnx::prelude::*;
    let mut model = TypedModel::default();
    let x = model.add_source("x", f32::fact([1, cin, height, width]))?;
    let kernel = model.add_const("kernel", Tensor::from_shape(&[cout, cin, K, K], weights)?)?;
    let bias = model.add_const("bias", Tensor::zero::<f32>(&[cout])?)?;
    let pool_spec = PoolSpec {
        data_format: DataFormat::NCHW,
        kernel_shape: tvec![K, K],
        padding: PaddingSpec::Explicit(tvec![PAD, PAD], tvec![PAD, PAD]),
        dilations: None,
        strides: None,
        input_channels: cin,
        output_channels: cout,
    };
    let op = Conv { pool_spec, kernel_fmt: KernelFormat::OIHW, group: 1, q_params: None };
    let y = model.wire_node("conv", op, &[x, kernel, bias])?;
    model.select_output_outlets(&y)?;
    Ok(model)
}

/// `model` optimised (with tract's kernels only) and planned as the loader plans a model, on
/// tract's multi-threaded executor where `threads` > 1.
pub fn plan_with_threads(
    model: tract_onnx::prelude::TypedModel,
    threads: usize,
) -> tract_onnx::prelude::TractResult<std::sync::Arc<tract_onnx::prelude::TypedSimplePlan>> {
    use tract_onnx::prelude::*;
    let options = RunOptions {
        executor: (threads > 1).then(|| multithread::Executor::multithread(threads)),
        ..super::super::run_options()
    };
    super::super::optimize_with(model, super::Kernels::Tract)?.into_runnable_with_options(&options)
}

/// tract's own operator for the convolution ([`conv5x5_model`]), planned ([`plan_with_threads`]).
pub fn tract_conv5x5(
    cin: usize,
    cout: usize,
    height: usize,
    width: usize,
    weights: &[f32],
    threads: usize,
) -> tract_onnx::prelude::TractResult<std::sync::Arc<tract_onnx::prelude::TypedSimplePlan>> {
    plan_with_threads(conv5x5_model(cin, cout, height, width, weights)?, threads)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::prelude::*;

    /// Values in -1..1 from a fixed linear congruential sequence.
    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// Max abs difference of ours (every vector path this CPU has; one thread, `threads` spawned, a
    /// pool of `threads`) from tract's
    /// Conv, and the largest sum of |w x| over an output
    /// (the scale that float rounding errors are relative to).
    fn compare(cin: usize, cout: usize, h: usize, w: usize, threads: usize) -> (f32, f32) {
        let weights = values(cout * cin * 25, 1 + cin as u64);
        let input = values(cin * h * w, 2 + w as u64);
        let plan = tract_conv5x5(cin, cout, h, w, &weights, 1).expect("tract plan");
        let x = Tensor::from_shape(&[1, cin, h, w], &input).expect("input tensor");
        let theirs = plan.run(tvec![x.into()]).expect("tract run").remove(0);
        let theirs = theirs.try_as_plain_ram().expect("plain output");
        let theirs = theirs.as_slice::<f32>().expect("f32 output");
        let conv = Conv5x5::new(cin, cout, h, w, &weights).expect("kernel");
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        let mut diff = 0.0f32;
        let splits = [Threads::One, Threads::Spawn(threads), Threads::Pool(&pool)];
        for (path, split) in Path::here().into_iter().flat_map(|p| splits.iter().map(move |s| (p, *s))) {
            let mut ours = vec![f32::NAN; cout * h * w];
            conv.run_on(&input, &mut ours, split, path).expect("kernel run");
            let d = ours.iter().zip(theirs).map(|(a, b)| (a - b).abs()).fold(0.0f32, |m, d| {
                if d.is_nan() {
                    f32::INFINITY
                } else {
                    m.max(d)
                }
            });
            diff = diff.max(d);
        }
        let abs_x: Vec<f32> = input.iter().map(|v| v.abs()).collect();
        let mut scale = vec![0.0f32; cout * h * w];
        conv.magnitudes().run(&abs_x, &mut scale, Threads::One).expect("run");
        (diff, scale.iter().copied().fold(0.0, f32::max))
    }

    #[test]
    fn equals_tracts_conv_on_random_inputs() {
        // Tails of a tile, channel counts not a multiple of the block, images smaller than the
        // kernel, the extractor's channel counts.
        for (cin, cout, h, w, threads) in [
            (2, 16, 23, 70, 1),
            (3, 6, 9, 130, 2),
            (16, 32, 12, 64, 2),
            (32, 32, 7, 65, 1),
            (1, 1, 3, 2, 2),
            (5, 9, 4, 4, 3),
        ] {
            let (diff, scale) = compare(cin, cout, h, w, threads);
            // f32 sums of up to 800 terms in two different orders: a few ulp of the terms' scale.
            assert!(
                diff <= 1e-5 * scale,
                "{cin}->{cout} {h}x{w}, {threads} threads: max abs diff {diff}, scale {scale}"
            );
        }
    }

    #[test]
    fn refuses_wrong_shapes() {
        assert!(Conv5x5::new(2, 4, 5, 5, &[0.0; 10]).is_err());
        assert!(Conv5x5::new(0, 4, 5, 5, &[]).is_err());
        let conv = Conv5x5::new(1, 1, 5, 5, &[0.0; 25]).expect("kernel");
        assert!(conv.run(&[0.0; 24], &mut [0.0; 25], Threads::One).is_err());
        assert!(conv.run(&[0.0; 25], &mut [0.0; 26], Threads::One).is_err());
    }

    /// Rate of every vector path this CPU has on the extractor's costliest shape, one thread (run
    /// with `--ignored --nocapture`; prints, asserts nothing about time).
    #[test]
    #[ignore]
    fn rate_of_each_path() {
        let (cin, cout, h, w) = (16, 32, 151, 151);
        let conv = Conv5x5::new(cin, cout, h, w, &values(cout * cin * 25, 3)).expect("kernel");
        let input = values(cin * h * w, 4);
        let mut out = vec![0.0f32; cout * h * w];
        let gflop = 2.0 * conv.multiply_adds() as f64 / 1e9;
        for path in Path::here() {
            let mut times = vec![];
            for _ in 0..7 {
                let start = std::time::Instant::now();
                conv.run_on(&input, &mut out, Threads::One, path).expect("run");
                times.push(start.elapsed().as_secs_f64());
            }
            times.sort_by(f64::total_cmp);
            println!("{path:?}: median {:.2} ms, {:.0} GFLOP/s", times[3] * 1e3, gflop / times[3]);
        }
    }
}
