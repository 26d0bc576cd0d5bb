//! The group CNN's 3x3 convolution (padding 1, bias, optionally ReLU) on the 5 x 5 (scale x
//! rotation) maps of n keypoints, channels-last: input [n][25][cin], output [n][25][cout], the
//! layout the fast export's rows already have, so nothing is sliced, packed or concatenated.
//!
//! A tile holds `R` keypoints at one map cell x a block of output channels in registers and adds up
//! only the taps that fall inside the map (169 of 225 over the map), every keypoint of the tile
//! reading the same weights: a weight vector is loaded once for `R` keypoints, an input value once
//! for the block. x86-64 picks AVX-512 or AVX2 + FMA (intrinsics both) at run time, aarch64 runs
//! NEON intrinsics (baseline there), other targets get the portable code compiled for them. Nothing is allocated per run: the tile's sums live on the stack, the last tile's
//! missing keypoints re-read the last keypoint and are dropped.

use std::fmt;
use std::sync::Arc;

use super::conv5::Threads;
use super::MIN_SPLIT;
#[cfg(target_arch = "x86_64")]
use super::{avx2_fma_here, avx512f_here};

/// Cells of a keypoint's map (5 scales x 5 rotations).
pub const CELLS: usize = 25;
const SIDE: usize = 5;
/// Output channels of a block: four AVX-512 vectors.
const BLOCK: usize = 64;

/// Keypoints of the smallest run measured faster than tract's ([`GroupConv3x3::faster_than_tract`];
/// on aarch64 counted in fewer instructions).
const MIN_KEYPOINTS: usize = 211;

/// A shape, weight or buffer the kernel cannot take.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShapeError(String);

impl fmt::Display for ShapeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "group conv3x3: {}", self.0)
    }
}

impl std::error::Error for ShapeError {}

/// One group convolution of fixed shape, its weights repacked once. Equal: the same shape, ReLU and
/// packed weights (one packing, shared by clones).
#[derive(Clone)]
pub struct GroupConv3x3 {
    keypoints: usize,
    cin: usize,
    cout: usize,
    relu: bool,
    /// Weights as [cout blocks][9 taps][cin][BLOCK], zeros past `cout`.
    packed: Arc<Vec<f32>>,
    /// Bias, zeros past `cout` up to whole blocks (with a shortcut, the sum of both biases).
    bias: Arc<Vec<f32>>,
    /// A 1x1 convolution of a second input added before the ReLU (the residual block's shortcut).
    shortcut: Option<Shortcut>,
}

/// A residual block's 1x1 shortcut: input channels and weights as [cout blocks][cin][BLOCK].
#[derive(Clone)]
struct Shortcut {
    cin: usize,
    packed: Arc<Vec<f32>>,
}

impl fmt::Debug for GroupConv3x3 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let shortcut = self.shortcut.as_ref().map_or(String::new(), |s| format!(" + 1x1 of {}", s.cin));
        let relu = if self.relu { " + ReLU" } else { "" };
        write!(f, "GroupConv3x3({} keypoints, {} -> {}{shortcut}{relu})", self.keypoints, self.cin, self.cout)
    }
}

impl PartialEq for GroupConv3x3 {
    fn eq(&self, other: &Self) -> bool {
        (self.keypoints, self.cin, self.cout, self.relu) == (other.keypoints, other.cin, other.cout, other.relu)
            && Arc::ptr_eq(&self.packed, &other.packed)
            && Arc::ptr_eq(&self.bias, &other.bias)
            && match (&self.shortcut, &other.shortcut) {
                (None, None) => true,
                (Some(a), Some(b)) => a.cin == b.cin && Arc::ptr_eq(&a.packed, &b.packed),
                _ => false,
            }
    }
}

impl Eq for GroupConv3x3 {}

/// The taps of each cell that fall inside the map: (source cell, tap = kh 3 + kw).
fn taps(cell: usize) -> impl Iterator<Item = (usize, usize)> {
    let (s, t) = (cell / SIDE, cell % SIDE);
    (0..9).filter_map(move |tap| {
        let (ss, tt) = ((s + tap / 3).checked_sub(1)?, (t + tap % 3).checked_sub(1)?);
        (ss < SIDE && tt < SIDE).then_some((ss * SIDE + tt, tap))
    })
}

impl GroupConv3x3 {
    /// The convolution of `cin` to `cout` channels on `keypoints` maps, weights `[3 (kh)][3 (kw)][cin][cout]`
    /// (kh along the scales, kw along the rotations), bias `[cout]`, ReLU after the bias if `relu`.
    pub fn new(
        keypoints: usize,
        cin: usize,
        cout: usize,
        weights: &[f32],
        bias: &[f32],
        relu: bool,
    ) -> Result<Self, ShapeError> {
        if keypoints == 0 || cin == 0 || cout == 0 {
            return Err(ShapeError(format!("empty shape: {keypoints} keypoints, {cin} -> {cout} channels")));
        }
        if weights.len() != 9 * cin * cout || bias.len() != cout {
            return Err(ShapeError(format!(
                "{} weights and {} biases, expected 3 x 3 x {cin} x {cout} and {cout}",
                weights.len(),
                bias.len()
            )));
        }
        let blocks = cout.div_ceil(BLOCK);
        let mut packed = vec![0.0; blocks * 9 * cin * BLOCK];
        for tap in 0..9 {
            for ci in 0..cin {
                for co in 0..cout {
                    let (b, c) = (co / BLOCK, co % BLOCK);
                    packed[((b * 9 + tap) * cin + ci) * BLOCK + c] = weights[(tap * cin + ci) * cout + co];
                }
            }
        }
        let mut padded_bias = vec![0.0; blocks * BLOCK];
        padded_bias[..cout].copy_from_slice(bias);
        Ok(GroupConv3x3 {
            keypoints,
            cin,
            cout,
            relu,
            packed: Arc::new(packed),
            bias: Arc::new(padded_bias),
            shortcut: None,
        })
    }

    /// The residual block's end: this convolution (without its ReLU) plus a 1x1 convolution of a
    /// second input [keypoints][25][cin] with weights `[cin][cout]` and bias `[cout]`, then ReLU if
    /// `relu`.
    pub fn with_shortcut(self, cin: usize, weights: &[f32], bias: &[f32], relu: bool) -> Result<Self, ShapeError> {
        let cout = self.cout;
        if cin == 0 || weights.len() != cin * cout || bias.len() != cout || self.relu {
            return Err(ShapeError(format!(
                "shortcut of {} weights and {} biases, expected {cin} x {cout} and {cout}, on a convolution without ReLU",
                weights.len(),
                bias.len()
            )));
        }
        let blocks = cout.div_ceil(BLOCK);
        let mut packed = vec![0.0; blocks * cin * BLOCK];
        for ci in 0..cin {
            for co in 0..cout {
                packed[((co / BLOCK) * cin + ci) * BLOCK + co % BLOCK] = weights[ci * cout + co];
            }
        }
        let mut sum = self.bias.to_vec();
        sum.iter_mut().zip(bias).for_each(|(a, b)| *a += b);
        let shortcut = Some(Shortcut { cin, packed: Arc::new(packed) });
        Ok(GroupConv3x3 { relu, bias: Arc::new(sum), shortcut, ..self })
    }

    /// The shortcut's input channels, if it has one ([`GroupConv3x3::with_shortcut`]).
    pub fn shortcut_channels(&self) -> Option<usize> {
        self.shortcut.as_ref().map(|s| s.cin)
    }

    /// Keypoints, input channels, output channels, ReLU.
    pub fn shape(&self) -> (usize, usize, usize, bool) {
        (self.keypoints, self.cin, self.cout, self.relu)
    }

    /// Whether this kernel measured faster than tract's products on this shape at `threads`
    /// threads on this CPU (`examples/group_bench`, docs/model.md "Group CNN products"): with
    /// AVX-512F on every group convolution of the fast graph (841 keypoints) and of a split lane
    /// (211), at 1 and 2 threads alike. tract's stays below 211 keypoints (not measured) and without
    /// AVX-512F (the AVX2 path measured slower than tract's products on this AVX-512 CPU; not
    /// measured on one without). aarch64 (guest instructions under qemu, one thread,
    /// `tools/bench/qemu_insn.py --groups`; docs/model.md "aarch64: NEON and instruction counts"):
    /// the NEON path counted fewer instructions than tract's products on every group convolution
    /// of both graphs, so it takes them from 211 keypoints up as well.
    pub fn faster_than_tract(&self, threads: usize) -> bool {
        // The x86-64 line measured the same at 1 and 2 threads; aarch64 counted at 1 only.
        let _ = threads;
        if cfg!(target_arch = "aarch64") {
            return self.keypoints >= MIN_KEYPOINTS;
        }
        avx512_here() && self.keypoints >= MIN_KEYPOINTS
    }

    /// Multiply-adds of one run (the taps inside the map only, and the shortcut's).
    pub fn multiply_adds(&self) -> usize {
        let taps: usize = (0..CELLS).map(|c| taps(c).count()).sum();
        let shortcut = self.shortcut_channels().map_or(0, |cin| CELLS * cin);
        self.keypoints * (taps * self.cin + shortcut) * self.cout
    }

    /// The same convolution with every weight's and bias's magnitude and no ReLU: run on |x| (and
    /// the shortcut's |x|) it gives each output's sum of |w x| and |b|, the scale of its rounding
    /// error. (With a shortcut, |b| is the magnitude of the biases' sum.)
    pub fn magnitudes(&self) -> GroupConv3x3 {
        GroupConv3x3 {
            relu: false,
            packed: Arc::new(self.packed.iter().map(|w| w.abs()).collect()),
            bias: Arc::new(self.bias.iter().map(|b| b.abs()).collect()),
            shortcut: self
                .shortcut
                .as_ref()
                .map(|s| Shortcut { cin: s.cin, packed: Arc::new(s.packed.iter().map(|w| w.abs()).collect()) }),
            ..self.clone()
        }
    }

    /// `input` [keypoints][25][cin] (and, with a shortcut, `shortcut` [keypoints][25][its cin])
    /// -> `output` [keypoints][25][cout], the keypoints shared as `threads` says. Allocates nothing
    /// ([`Threads::Spawn`] starts its threads every call).
    pub fn run(
        &self,
        input: &[f32],
        shortcut: Option<&[f32]>,
        output: &mut [f32],
        threads: Threads<'_>,
    ) -> Result<(), ShapeError> {
        self.run_on(input, shortcut, output, threads, Path::best())
    }

    fn run_on(
        &self,
        input: &[f32],
        shortcut: Option<&[f32]>,
        output: &mut [f32],
        threads: Threads<'_>,
        path: Path,
    ) -> Result<(), ShapeError> {
        let (n, cin, cout) = (self.keypoints, self.cin, self.cout);
        if input.len() != n * CELLS * cin || output.len() != n * CELLS * cout {
            return Err(ShapeError(format!(
                "buffers of {} and {} values, expected {} and {}",
                input.len(),
                output.len(),
                n * CELLS * cin,
                n * CELLS * cout
            )));
        }
        let sc = self.shortcut_channels();
        if shortcut.map(|s| s.len()) != sc.map(|c| n * CELLS * c) {
            return Err(ShapeError(format!(
                "a shortcut input of {:?} values, expected {:?}",
                shortcut.map(|s| s.len()),
                sc.map(|c| n * CELLS * c)
            )));
        }
        let sc = sc.unwrap_or(0);
        let count = match threads {
            Threads::One => 1,
            Threads::Pool(pool) => pool.current_num_threads(),
            Threads::Spawn(n) => n,
        };
        let parts = if self.multiply_adds() < MIN_SPLIT { 1 } else { count.clamp(1, n) };
        if parts == 1 {
            self.run_keypoints(path, input, shortcut, output);
            return Ok(());
        }
        let per_part = n.div_ceil(parts);
        let run_part = |i: usize, out: &mut [f32]| {
            // The part's cells: those of keypoints i per_part ...
            let (a, b) = (i * per_part * CELLS, i * per_part * CELLS + out.len() / cout);
            self.run_keypoints(path, &input[a * cin..b * cin], shortcut.map(|s| &s[a * sc..b * sc]), out)
        };
        let part_len = per_part * CELLS * cout;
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
        Ok(())
    }

    /// The keypoints of `input` (whole maps; the same keypoints of `shortcut`) into `output` on
    /// `path`.
    fn run_keypoints(&self, path: Path, input: &[f32], shortcut: Option<&[f32]>, output: &mut [f32]) {
        let shortcut = self.shortcut.as_ref().zip(shortcut);
        let g = Job {
            cin: self.cin,
            cout: self.cout,
            relu: self.relu,
            packed: &self.packed,
            bias: &self.bias,
            shortcut: shortcut.map(|(s, input)| ShortcutJob { input, cin: s.cin, packed: &s.packed }),
        };
        match path {
            // SAFETY: the CPU has AVX-512F (Path::best, Path::here).
            #[cfg(target_arch = "x86_64")]
            Path::Avx512 => unsafe { avx512::run(&g, input, output) },
            // SAFETY: the CPU has AVX2 and FMA (Path::best, Path::here).
            #[cfg(target_arch = "x86_64")]
            Path::Avx2 => unsafe { avx2::run(&g, input, output) },
            #[cfg(target_arch = "aarch64")]
            Path::Neon => neon::run(&g, input, output),
            Path::Portable => portable::<{ cfg!(target_arch = "aarch64") }>(&g, input, output),
        }
    }
}

/// What a run's tiles read: the shape and the packed weights.
struct Job<'a> {
    cin: usize,
    cout: usize,
    relu: bool,
    packed: &'a [f32],
    bias: &'a [f32],
    shortcut: Option<ShortcutJob<'a>>,
}

/// The shortcut's input (the run's keypoints), channels and packed weights.
struct ShortcutJob<'a> {
    input: &'a [f32],
    cin: usize,
    packed: &'a [f32],
}

impl Job<'_> {
    /// The packed weights of channel block `block`: [9 taps][cin][BLOCK].
    #[inline(always)]
    fn block_weights(&self, block: usize) -> &[f32] {
        &self.packed[block * 9 * self.cin * BLOCK..][..9 * self.cin * BLOCK]
    }

    /// The output channels block `block` holds (BLOCK but in the last one).
    #[inline(always)]
    fn block_width(&self, block: usize) -> usize {
        (self.cout - block * BLOCK).min(BLOCK)
    }

    /// Every tile of `R` keypoints (the first of them `k0`) x one cell x one channel block:
    /// `tile(rows, cell, block, sums)` fills `sums` (bias and ReLU applied) for the keypoints at
    /// offsets `rows` of `input`, which then go to `output`.
    #[inline(always)]
    fn for_each_tile<const R: usize>(
        &self,
        input: &[f32],
        output: &mut [f32],
        mut tile: impl FnMut([usize; R], usize, usize, &mut [[f32; BLOCK]; R]),
    ) {
        let (cin, cout) = (self.cin, self.cout);
        let n = input.len() / (CELLS * cin);
        let mut sums = [[0.0f32; BLOCK]; R];
        for k0 in (0..n).step_by(R) {
            let rows: [usize; R] = std::array::from_fn(|r| (k0 + r).min(n - 1) * CELLS * cin);
            let live = R.min(n - k0);
            for cell in 0..CELLS {
                for block in 0..cout.div_ceil(BLOCK) {
                    tile(rows, cell, block, &mut sums);
                    let c0 = block * BLOCK;
                    let width = BLOCK.min(cout - c0);
                    for (r, values) in sums.iter().enumerate().take(live) {
                        output[((k0 + r) * CELLS + cell) * cout + c0..][..width].copy_from_slice(&values[..width]);
                    }
                }
            }
        }
    }
}

/// The kernel's vector paths.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Path {
    /// AVX-512F intrinsics ([`avx512`]).
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// AVX2 and FMA intrinsics ([`avx2`]).
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// NEON intrinsics ([`neon`]; NEON is baseline on aarch64).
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
        {
            Path::Neon
        }
        #[cfg(not(target_arch = "aarch64"))]
        {
            Path::Portable
        }
    }

    /// Every path this CPU has, fastest first.
    #[cfg(test)]
    fn here() -> Vec<Path> {
        [
            #[cfg(target_arch = "x86_64")]
            (Path::Avx512, avx512f_here()),
            #[cfg(target_arch = "x86_64")]
            (Path::Avx2, avx2_fma_here()),
            #[cfg(target_arch = "aarch64")]
            (Path::Neon, true),
            (Path::Portable, true),
        ]
        .into_iter()
        .filter_map(|(path, here)| here.then_some(path))
        .collect()
    }
}

/// Whether this CPU takes the AVX-512 path (the one measured against tract's products).
pub fn avx512_here() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        Path::best() == Path::Avx512
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{taps, Job, BLOCK, CELLS};

    /// Keypoints of a tile with four vectors of output channels (24 sums in registers), and with
    /// one (a block of up to 16 channels).
    const R4: usize = 6;
    const R1: usize = 12;

    /// # Safety
    /// The CPU has AVX-512F; `input` holds whole maps of `job.cin` channels and `output` the same
    /// keypoints' maps of `job.cout`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn run(job: &Job<'_>, input: &[f32], output: &mut [f32]) {
        if job.cout <= 16 {
            // SAFETY: AVX-512F (caller).
            job.for_each_tile::<R1>(input, output, |rows, cell, block, sums| unsafe {
                tile::<1, R1>(job, input, rows, cell, block, sums)
            });
        } else {
            // SAFETY: AVX-512F (caller).
            job.for_each_tile::<R4>(input, output, |rows, cell, block, sums| unsafe {
                tile::<4, R4>(job, input, rows, cell, block, sums)
            });
        }
    }

    /// The sums of `R` keypoints (at offsets `rows` of `input`) at `cell` for the first 16 `V`
    /// channels of `block`.
    ///
    /// # Safety
    /// The CPU has AVX-512F; `rows[r] + CELLS cin <= input.len()`; `block` is a block of the
    /// packed weights.
    #[target_feature(enable = "avx512f")]
    unsafe fn tile<const V: usize, const R: usize>(
        job: &Job<'_>,
        input: &[f32],
        rows: [usize; R],
        cell: usize,
        block: usize,
        sums: &mut [[f32; BLOCK]; R],
    ) {
        let cin = job.cin;
        let weights = job.block_weights(block);
        debug_assert!(rows.iter().all(|&r| r + CELLS * cin <= input.len()));
        // SAFETY: the bias holds whole blocks.
        let bias: [__m512; V] =
            std::array::from_fn(|j| unsafe { _mm512_loadu_ps(job.bias[block * BLOCK + 16 * j..].as_ptr()) });
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        for a in acc.iter_mut() {
            *a = bias;
        }
        // Adds `channels` values at each of `x` times the [channels][BLOCK] weights at `w`.
        let mut add = |x: [*const f32; R], w: *const f32, channels: usize| {
            for ci in 0..channels {
                // SAFETY: ci < channels and 16 V <= BLOCK: inside the [channels][BLOCK] weights.
                let wv: [__m512; V] = std::array::from_fn(|j| unsafe { _mm512_loadu_ps(w.add(ci * BLOCK + 16 * j)) });
                for r in 0..R {
                    // SAFETY: ci < channels, inside the cell (the callers below).
                    let xv = _mm512_set1_ps(unsafe { *x[r].add(ci) });
                    for j in 0..V {
                        acc[r][j] = _mm512_fmadd_ps(xv, wv[j], acc[r][j]);
                    }
                }
            }
        };
        for (source, tap) in taps(cell) {
            let w = weights[tap * cin * BLOCK..][..cin * BLOCK].as_ptr();
            // SAFETY: a source cell's cin values lie inside each keypoint's map (caller).
            let x: [*const f32; R] = std::array::from_fn(|r| unsafe { input.as_ptr().add(rows[r] + source * cin) });
            add(x, w, cin);
        }
        if let Some(s) = &job.shortcut {
            let w = s.packed[block * s.cin * BLOCK..][..s.cin * BLOCK].as_ptr();
            // The keypoint's cell in the shortcut's input: rows[r] / cin = 25 k.
            let x: [&[f32]; R] = std::array::from_fn(|r| &s.input[(rows[r] / cin + cell) * s.cin..][..s.cin]);
            add(x.map(|x| x.as_ptr()), w, s.cin);
        }
        let zero = _mm512_setzero_ps();
        for r in 0..R {
            for j in 0..V {
                let v = if job.relu { _mm512_max_ps(acc[r][j], zero) } else { acc[r][j] };
                // SAFETY: sums[r] holds BLOCK >= 16 V values.
                unsafe { _mm512_storeu_ps(sums[r][16 * j..].as_mut_ptr(), v) };
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{taps, Job, BLOCK, CELLS};

    /// Keypoints of a tile: 6 x 16 channels, 12 sums in the 16 AVX2 registers.
    const R: usize = 6;

    /// # Safety
    /// The CPU has AVX2 and FMA; `input` holds whole maps of `job.cin` channels and `output` the
    /// same keypoints' maps of `job.cout`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn run(job: &Job<'_>, input: &[f32], output: &mut [f32]) {
        // SAFETY: AVX2 and FMA (caller).
        job.for_each_tile::<R>(input, output, |rows, cell, block, sums| unsafe {
            tile(job, input, rows, cell, block, sums)
        });
    }

    /// The sums of `R` keypoints (at offsets `rows` of `input`) at `cell` for the channels of
    /// `block`, 16 at a time.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA; `rows[r] + CELLS cin <= input.len()`; `block` is a block of the
    /// packed weights.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile(
        job: &Job<'_>,
        input: &[f32],
        rows: [usize; R],
        cell: usize,
        block: usize,
        sums: &mut [[f32; BLOCK]; R],
    ) {
        let cin = job.cin;
        let weights = job.block_weights(block);
        debug_assert!(rows.iter().all(|&r| r + CELLS * cin <= input.len()));
        let width = job.block_width(block);
        for l0 in (0..width).step_by(16) {
            // SAFETY: the bias holds whole blocks and l0 + 16 <= BLOCK.
            let b = job.bias[block * BLOCK + l0..][..16].as_ptr();
            let bias = unsafe { [_mm256_loadu_ps(b), _mm256_loadu_ps(b.add(8))] };
            let mut acc = [bias; R];
            // Adds `channels` values at each of `x` times the [channels][BLOCK] weights at `w`.
            let mut add = |x: [*const f32; R], w: *const f32, channels: usize| {
                for ci in 0..channels {
                    // SAFETY: ci < channels and l0 + 16 <= BLOCK: inside the [channels][BLOCK] weights.
                    let wv = unsafe {
                        [_mm256_loadu_ps(w.add(ci * BLOCK + l0)), _mm256_loadu_ps(w.add(ci * BLOCK + l0 + 8))]
                    };
                    for r in 0..R {
                        // SAFETY: ci < channels, inside the cell (the callers below).
                        let xv = _mm256_set1_ps(unsafe { *x[r].add(ci) });
                        acc[r][0] = _mm256_fmadd_ps(xv, wv[0], acc[r][0]);
                        acc[r][1] = _mm256_fmadd_ps(xv, wv[1], acc[r][1]);
                    }
                }
            };
            for (source, tap) in taps(cell) {
                let w = weights[tap * cin * BLOCK..][..cin * BLOCK].as_ptr();
                // SAFETY: a source cell's cin values lie inside each keypoint's map (caller).
                let x: [*const f32; R] = std::array::from_fn(|r| unsafe { input.as_ptr().add(rows[r] + source * cin) });
                add(x, w, cin);
            }
            if let Some(s) = &job.shortcut {
                let w = s.packed[block * s.cin * BLOCK..][..s.cin * BLOCK].as_ptr();
                // The keypoint's cell in the shortcut's input: rows[r] / cin = 25 k.
                let x: [&[f32]; R] = std::array::from_fn(|r| &s.input[(rows[r] / cin + cell) * s.cin..][..s.cin]);
                add(x.map(|x| x.as_ptr()), w, s.cin);
            }
            let zero = _mm256_setzero_ps();
            for r in 0..R {
                for (j, &a) in acc[r].iter().enumerate() {
                    let v = if job.relu { _mm256_max_ps(a, zero) } else { a };
                    // SAFETY: l0 + 16 <= BLOCK values of sums[r].
                    unsafe { _mm256_storeu_ps(sums[r][l0 + 8 * j..].as_mut_ptr(), v) };
                }
            }
        }
    }
}

#[cfg(target_arch = "aarch64")]
mod neon {
    use std::arch::aarch64::*;

    use super::{taps, Job, BLOCK, CELLS};

    /// Keypoints of a tile with 4 vectors (16 channels) of a block: 20 sums, with the 5 keypoints'
    /// input vectors and an input channel's 4 weight vectors 29 of the 32 registers live.
    const R4: usize = 5;
    /// Keypoints of a tile with 2 vectors (outputs of up to 8 channels): 16 sums, 8 input vectors.
    const R2: usize = 8;

    /// Bytes from one input channel's weights to the next one's (a [cin][BLOCK] row).
    const STEP: usize = 4 * BLOCK;

    /// The 4 vectors at `$p` in one `ld1` into v24-v27, `$p` then advanced by `STEP` bytes (LLVM
    /// splits `vld1q_f32_x4` into single loads).
    macro_rules! load4 {
        ($p:ident) => {{
            let (a, b, c, d): (float32x4_t, float32x4_t, float32x4_t, float32x4_t);
            std::arch::asm!(
                "ld1 {{v24.4s, v25.4s, v26.4s, v27.4s}}, [{p}], {step}",
                p = inout(reg) $p,
                step = in(reg) STEP,
                out("v24") a, out("v25") b, out("v26") c, out("v27") d,
                options(readonly, nostack, preserves_flags),
            );
            [a, b, c, d]
        }};
    }

    /// The tiles of `input` (whole maps of `job.cin` channels) into `output` (the same keypoints'
    /// maps of `job.cout`).
    pub(super) fn run(job: &Job<'_>, input: &[f32], output: &mut [f32]) {
        if job.cout <= 8 {
            job.for_each_tile::<R2>(input, output, |rows, cell, block, sums| {
                tile::<2, R2>(job, input, rows, cell, block, sums)
            });
        } else {
            job.for_each_tile::<R4>(input, output, |rows, cell, block, sums| {
                tile::<4, R4>(job, input, rows, cell, block, sums)
            });
        }
    }

    /// The sums of `R` keypoints (at offsets `rows` of `input`, each followed by its whole map) at
    /// `cell` for the channels of `block`, 4 `V` at a time.
    #[inline(always)]
    fn tile<const V: usize, const R: usize>(
        job: &Job<'_>,
        input: &[f32],
        rows: [usize; R],
        cell: usize,
        block: usize,
        sums: &mut [[f32; BLOCK]; R],
    ) {
        let cin = job.cin;
        let weights = job.block_weights(block);
        assert!(rows.iter().all(|&r| r + CELLS * cin <= input.len()));
        let width = job.block_width(block);
        for l0 in (0..width).step_by(4 * V) {
            let b = &job.bias[block * BLOCK + l0..][..4 * V];
            // SAFETY: 4 V values of the bias from 4 j.
            let bias: [float32x4_t; V] = std::array::from_fn(|j| unsafe { vld1q_f32(b[4 * j..].as_ptr()) });
            let mut acc = [bias; R];
            for (source, tap) in taps(cell) {
                let w = &weights[tap * cin * BLOCK..][..cin * BLOCK];
                // SAFETY: a source cell's cin values lie inside each keypoint's map (the assert).
                let x: [*const f32; R] = std::array::from_fn(|r| unsafe { input.as_ptr().add(rows[r] + source * cin) });
                // SAFETY: `cin` values at each of `x`; [cin][BLOCK] weights from `w`, l0 + 4 V <= BLOCK.
                unsafe { add::<V, R>(&mut acc, x, w[l0..].as_ptr(), cin) };
            }
            if let Some(s) = &job.shortcut {
                let w = &s.packed[block * s.cin * BLOCK..][..s.cin * BLOCK];
                // The keypoint's cell in the shortcut's input: rows[r] / cin = 25 k.
                let x: [&[f32]; R] = std::array::from_fn(|r| &s.input[(rows[r] / cin + cell) * s.cin..][..s.cin]);
                // SAFETY: as above, with the shortcut's channels.
                unsafe { add::<V, R>(&mut acc, x.map(|x| x.as_ptr()), w[l0..].as_ptr(), s.cin) };
            }
            // SAFETY: no memory access.
            let zero = unsafe { vdupq_n_f32(0.0) };
            for r in 0..R {
                for j in 0..V {
                    // SAFETY: no memory access.
                    let v = if job.relu { unsafe { vmaxq_f32(acc[r][j], zero) } } else { acc[r][j] };
                    // SAFETY: l0 + 4 V <= BLOCK values of sums[r].
                    unsafe { vst1q_f32(sums[r][l0 + 4 * j..].as_mut_ptr(), v) };
                }
            }
        }
    }

    /// Adds `channels` values at each of `x` times the weights at `w` (one row of 4 `V` for each
    /// channel, `BLOCK` apart): 4 channels at a time, a keypoint's 4 values in one vector and each
    /// multiply-add taking its channel's lane.
    ///
    /// # Safety
    /// `channels` values are readable at each of `x`, and 4 `V` at `w + ci BLOCK` for ci < `channels`.
    #[inline(always)]
    unsafe fn add<const V: usize, const R: usize>(
        acc: &mut [[float32x4_t; V]; R],
        mut x: [*const f32; R],
        mut w: *const f32,
        channels: usize,
    ) {
        for _ in 0..channels / 4 {
            // SAFETY: 4 more of the `channels` values at each x[r] (caller).
            let xv: [float32x4_t; R] = std::array::from_fn(|r| unsafe { vld1q_f32(x[r]) });
            for x in x.iter_mut() {
                // SAFETY: at most one past the keypoint's values.
                *x = unsafe { x.add(4) };
            }
            // SAFETY: 4 input channels' weight rows from w (caller).
            unsafe {
                let wv = weights::<V>(&mut w);
                lane::<0, V, R>(acc, &xv, &wv);
                let wv = weights::<V>(&mut w);
                lane::<1, V, R>(acc, &xv, &wv);
                let wv = weights::<V>(&mut w);
                lane::<2, V, R>(acc, &xv, &wv);
                let wv = weights::<V>(&mut w);
                lane::<3, V, R>(acc, &xv, &wv);
            }
        }
        for _ in 0..channels % 4 {
            // SAFETY: one input channel's weight row from w and one value at each x[r] (caller).
            unsafe {
                let wv = weights::<V>(&mut w);
                for (a, x) in acc.iter_mut().zip(x.iter_mut()) {
                    let xv = vld1q_dup_f32(*x);
                    *x = x.add(1);
                    for (s, w) in a.iter_mut().zip(&wv) {
                        *s = vfmaq_f32(*s, *w, xv);
                    }
                }
            }
        }
    }

    /// One input channel's `V` weight vectors at `w`, which then moves to the next channel's.
    ///
    /// # Safety
    /// 4 `V` values readable at `w`.
    #[inline(always)]
    unsafe fn weights<const V: usize>(w: &mut *const f32) -> [float32x4_t; V] {
        if V == 4 {
            let mut p = *w;
            // SAFETY: 16 values at p (caller).
            let v = unsafe { load4!(p) };
            *w = p;
            std::array::from_fn(|j| v[j])
        } else {
            // SAFETY: 4 V values at w (caller).
            let v = std::array::from_fn(|j| unsafe { vld1q_f32(w.add(4 * j)) });
            *w = w.wrapping_add(BLOCK);
            v
        }
    }

    /// `acc[r][j] += w[j] x[r][LANE]`.
    #[inline(always)]
    fn lane<const LANE: i32, const V: usize, const R: usize>(
        acc: &mut [[float32x4_t; V]; R],
        x: &[float32x4_t; R],
        w: &[float32x4_t; V],
    ) {
        for (a, x) in acc.iter_mut().zip(x) {
            for (s, w) in a.iter_mut().zip(w) {
                // SAFETY: no memory access; NEON is baseline on aarch64.
                *s = unsafe { vfmaq_laneq_f32::<LANE>(*s, *w, *x) };
            }
        }
    }
}

/// Keypoints and channels the portable tile adds up at a time: 6 x 16 sums fit the 32 NEON
/// registers as 24 vectors.
const P_ROWS: usize = 6;
const P_LANES: usize = 16;

/// `FUSED`: multiply-adds as fused instructions (where the target has them; a library call
/// elsewhere).
#[inline(always)]
fn portable<const FUSED: bool>(job: &Job<'_>, input: &[f32], output: &mut [f32]) {
    let cin = job.cin;
    let width = job.cout.min(BLOCK);
    job.for_each_tile::<P_ROWS>(input, output, |rows, cell, block, sums| {
        let weights = job.block_weights(block);
        for l0 in (0..width).step_by(P_LANES) {
            let mut acc = [[0.0f32; P_LANES]; P_ROWS];
            let bias: &[f32; P_LANES] = job.bias[block * BLOCK + l0..][..P_LANES].try_into().unwrap();
            for a in acc.iter_mut() {
                *a = *bias;
            }
            // Adds the `channels` values at offsets `x` of `input` times the weights `w`.
            let mut add = |input: &[f32], x: [usize; P_ROWS], w: &[f32], channels: usize| {
                for ci in 0..channels {
                    let wv: &[f32; P_LANES] = w[ci * BLOCK + l0..][..P_LANES].try_into().unwrap();
                    for r in 0..P_ROWS {
                        let x = input[x[r] + ci];
                        for l in 0..P_LANES {
                            acc[r][l] = if FUSED { x.mul_add(wv[l], acc[r][l]) } else { acc[r][l] + x * wv[l] };
                        }
                    }
                }
            };
            for (source, tap) in taps(cell) {
                let w = &weights[tap * cin * BLOCK..][..cin * BLOCK];
                add(input, rows.map(|r| r + source * cin), w, cin);
            }
            if let Some(s) = &job.shortcut {
                let w = &s.packed[block * s.cin * BLOCK..][..s.cin * BLOCK];
                add(s.input, rows.map(|r| (r / cin + cell) * s.cin), w, s.cin);
            }
            for r in 0..P_ROWS {
                for l in 0..P_LANES {
                    sums[r][l0 + l] = if job.relu { acc[r][l].max(0.0) } else { acc[r][l] };
                }
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values in -1..1 from a fixed linear congruential sequence.
    pub(crate) fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// The convolution in f64, straight from its definition (zero padding 1 on the 5 x 5 map).
    fn reference(n: usize, cin: usize, cout: usize, w: &[f32], b: &[f32], relu: bool, x: &[f32]) -> Vec<f64> {
        let mut out = vec![0.0f64; n * CELLS * cout];
        for k in 0..n {
            for s in 0..SIDE {
                for t in 0..SIDE {
                    for co in 0..cout {
                        let mut sum = b[co] as f64;
                        for kh in 0..3 {
                            for kw in 0..3 {
                                let (ss, tt) = (s as isize + kh as isize - 1, t as isize + kw as isize - 1);
                                if !(0..5).contains(&ss) || !(0..5).contains(&tt) {
                                    continue;
                                }
                                let q = ss as usize * SIDE + tt as usize;
                                for ci in 0..cin {
                                    sum += w[((kh * 3 + kw) * cin + ci) * cout + co] as f64
                                        * x[(k * CELLS + q) * cin + ci] as f64;
                                }
                            }
                        }
                        out[(k * CELLS + s * SIDE + t) * cout + co] = if relu { sum.max(0.0) } else { sum };
                    }
                }
            }
        }
        out
    }

    /// The 1x1 shortcut in f64 added to `out` (before a ReLU, which `out` must not have had).
    fn add_shortcut(out: &mut [f64], cin: usize, cout: usize, w: &[f32], b: &[f32], relu: bool, x: &[f32]) {
        for (p, o) in out.chunks_mut(cout).enumerate() {
            for (co, v) in o.iter_mut().enumerate() {
                *v += b[co] as f64 + (0..cin).map(|ci| w[ci * cout + co] as f64 * x[p * cin + ci] as f64).sum::<f64>();
                if relu {
                    *v = v.max(0.0);
                }
            }
        }
    }

    /// Every path and split against the f64 definition: tails of a tile, channel counts not a
    /// multiple of a vector or block, the group CNN's shapes, with and without a shortcut.
    #[test]
    fn equals_the_definition_on_every_path() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().expect("pool");
        for (n, cin, cout, relu) in [
            (1, 1, 1, false),
            (7, 3, 5, true),
            (13, 32, 64, true),
            (25, 64, 8, false),
            (5, 9, 70, true),
            (40, 64, 64, false),
        ] {
            let (w, b, x) =
                (values(9 * cin * cout, 1 + cin as u64), values(cout, 7), values(n * CELLS * cin, 2 + n as u64));
            let abs = |v: &[f32]| v.iter().map(|a| a.abs()).collect::<Vec<f32>>();
            // The shortcut's channels are the convolution's; its weights and input a second draw.
            let (ws, bs, xs) = (values(cin * cout, 11), values(cout, 12), values(n * CELLS * cin, 13));
            let plain = GroupConv3x3::new(n, cin, cout, &w, &b, relu).expect("kernel");
            let unrelu = GroupConv3x3::new(n, cin, cout, &w, &b, false).expect("kernel");
            let residual = unrelu.with_shortcut(cin, &ws, &bs, relu).expect("shortcut");
            for (conv, shortcut) in [(plain, None), (residual, Some(&xs[..]))] {
                let mut want = reference(n, cin, cout, &w, &b, relu && shortcut.is_none(), &x);
                let mut scale = reference(n, cin, cout, &abs(&w), &abs(&b), false, &abs(&x));
                if let Some(xs) = shortcut {
                    add_shortcut(&mut want, cin, cout, &ws, &bs, relu, xs);
                    add_shortcut(&mut scale, cin, cout, &abs(&ws), &abs(&bs), false, &abs(xs));
                }
                let scale = scale.into_iter().fold(0.0, f64::max);
                for path in Path::here() {
                    for threads in [Threads::One, Threads::Spawn(2), Threads::Pool(&pool)] {
                        let mut ours = vec![f32::NAN; n * CELLS * cout];
                        conv.run_on(&x, shortcut, &mut ours, threads, path).expect("run");
                        let diff = ours.iter().zip(&want).map(|(a, b)| (*a as f64 - b).abs()).fold(0.0, |m: f64, d| {
                            if d.is_nan() {
                                f64::INFINITY
                            } else {
                                m.max(d)
                            }
                        });
                        // f32 sums of up to 577 terms: a few ulp of the terms' scale.
                        assert!(
                            diff <= 1e-5 * scale,
                            "{conv:?} {path:?} {threads:?}: max abs diff {diff}, scale {scale}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn refuses_wrong_shapes() {
        assert!(GroupConv3x3::new(2, 3, 4, &[0.0; 107], &[0.0; 4], false).is_err());
        assert!(GroupConv3x3::new(2, 3, 4, &[0.0; 108], &[0.0; 3], false).is_err());
        assert!(GroupConv3x3::new(0, 3, 4, &[], &[0.0; 4], false).is_err());
        let conv = GroupConv3x3::new(1, 1, 1, &[0.0; 9], &[0.0], true).expect("kernel");
        assert!(conv.run(&[0.0; 24], None, &mut [0.0; 25], Threads::One).is_err());
        assert!(conv.run(&[0.0; 25], None, &mut [0.0; 26], Threads::One).is_err());
        assert!(conv.run(&[0.0; 25], Some(&[0.0; 25]), &mut [0.0; 25], Threads::One).is_err());
        assert!(conv.clone().with_shortcut(2, &[0.0; 2], &[0.0], false).is_err(), "after a ReLU");
        let conv = GroupConv3x3::new(1, 1, 1, &[0.0; 9], &[0.0], false).expect("kernel");
        let conv = conv.with_shortcut(2, &[0.0; 2], &[0.0], true).expect("shortcut");
        assert!(conv.run(&[0.0; 25], None, &mut [0.0; 25], Threads::One).is_err());
        assert!(conv.run(&[0.0; 25], Some(&[0.0; 25]), &mut [0.0; 25], Threads::One).is_err());
        assert!(conv.run(&[0.0; 25], Some(&[0.0; 50]), &mut [0.0; 25], Threads::One).is_ok());
    }

    #[test]
    fn counts_the_taps_inside_the_map() {
        assert_eq!((0..CELLS).map(|c| taps(c).count()).sum::<usize>(), 169);
        assert_eq!(taps(0).collect::<Vec<_>>(), [(0, 4), (1, 5), (5, 7), (6, 8)]);
    }

    /// Rate of every vector path this CPU has, and of tract's products (as the export writes them,
    /// on this CPU's best kernels), on the costliest shape of the fast graph, one thread (run with
    /// `--ignored --nocapture`; prints, asserts nothing about time).
    #[test]
    #[ignore]
    fn rate_of_each_path() {
        use tract_onnx::prelude::*;
        let (n, cin, cout) = (841, 64, 64);
        let (w, b, x) = (values(9 * cin * cout, 3), values(cout, 4), values(n * CELLS * cin, 5));
        let conv = GroupConv3x3::new(n, cin, cout, &w, &b, true).expect("kernel");
        let mut out = vec![0.0f32; n * CELLS * cout];
        let gflop = 2.0 * conv.multiply_adds() as f64 / 1e9;
        let median = |mut run: Box<dyn FnMut() + '_>| {
            let mut times: Vec<f64> = (0..7)
                .map(|_| {
                    let start = std::time::Instant::now();
                    run();
                    start.elapsed().as_secs_f64()
                })
                .collect();
            times.sort_by(f64::total_cmp);
            times[3]
        };
        let model =
            super::super::group_graph::group_conv3x3_model(n, cin, cout, &w, &b, true, &[&[0, 1], &[2], &[3, 4]]);
        let plan = super::super::conv5::plan_with_threads(model.expect("model"), 1).expect("plan");
        let input: TValue = Tensor::from_shape(&[CELLS * n, cin], &x).expect("input").into();
        let t = median(Box::new(|| drop(plan.run(tvec![input.clone()]).expect("run"))));
        println!("tract's products: median {:.2} ms, {:.0} GFLOP/s", t * 1e3, gflop / t);
        for path in Path::here() {
            let t = median(Box::new(|| conv.run_on(&x, None, &mut out, Threads::One, path).expect("run")));
            println!("{path:?}: median {:.2} ms, {:.0} GFLOP/s", t * 1e3, gflop / t);
        }
    }
}
