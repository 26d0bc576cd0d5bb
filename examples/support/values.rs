//! The random inputs and weights of the kernel examples (`conv_bench`, `group_bench`,
//! `qemu_count`): one xorshift sequence, so that each run of an example sees the same values.

/// Values in -0.5..0.5, drawn in order from a fixed seed.
pub struct Values(u64);

impl Values {
    /// The sequence from its fixed seed.
    pub fn new() -> Self {
        Values(0x2545F4914F6CDD1D)
    }

    /// The next `n` values.
    pub fn take(&mut self, n: usize) -> Vec<f32> {
        (0..n)
            .map(|_| {
                self.0 ^= self.0 << 13;
                self.0 ^= self.0 >> 7;
                self.0 ^= self.0 << 17;
                (self.0 >> 40) as f32 / (1u64 << 24) as f32 - 0.5
            })
            .collect()
    }
}
