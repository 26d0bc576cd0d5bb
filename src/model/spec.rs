//! What the configuration expects of a model (known without the inference runtime).

/// What the configuration expects of a model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelSpec {
    /// BEV image rows.
    pub input_height: usize,
    /// BEV image columns.
    pub input_width: usize,
    /// Descriptor length.
    pub descriptor_dim: usize,
    /// Inference threads (1 = single-threaded); a split model uses at most one a lane.
    pub threads: usize,
    /// The project's kernels where they measured faster than tract's (`model::kernels`, issue
    /// #28); false: tract's own everywhere.
    pub project_kernels: bool,
}

impl Default for ModelSpec {
    fn default() -> Self {
        ModelSpec { input_height: 151, input_width: 151, descriptor_dim: 8192, threads: 1, project_kernels: true }
    }
}
