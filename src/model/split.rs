//! A split model (`tools/export/graph_split.py`): the descriptor graph as parts that run side by side
//! on lanes, each part single-threaded in tract. A folder holds `split.json` and the parts; per scan,
//! every lane runs its extractor on the image, the lanes exchange features, every lane samples its
//! keypoints and runs the shared group CNN, and lane 0 runs the NetVLAD head on all lanes' rows.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;

use sha2::{Digest, Sha256};
use tract_onnx::prelude::*;

use super::kernels::Kernels;
use super::onnx::ModelError;

/// The manifest's file name in a split model's folder.
pub(crate) const MANIFEST: &str = "split.json";
const FORMAT: &str = "bevplace-split";
const VERSION: u32 = 1;
/// Most lanes a manifest may name.
pub(crate) const MAX_LANES: usize = 8;

#[derive(serde::Deserialize)]
struct Manifest {
    format: String,
    version: u32,
    lanes: usize,
    keypoints_per_lane: usize,
    extract: Vec<Part>,
    sample: Vec<Part>,
    group: Part,
    head: Part,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Part {
    file: String,
    sha256: String,
}

/// Where a split model's manifest is, if `path` names one: a folder holding `split.json`, or a
/// `.json` file.
pub(crate) fn manifest_path(path: &Path) -> Option<PathBuf> {
    if path.is_dir() {
        Some(path.join(MANIFEST))
    } else {
        path.extension().is_some_and(|e| e == "json").then(|| path.to_path_buf())
    }
}

/// The optimised, single-threaded plans of a split model's parts.
pub(crate) struct SplitPlan {
    extract: Vec<Arc<TypedSimplePlan>>,
    sample: Vec<Arc<TypedSimplePlan>>,
    group: Arc<TypedSimplePlan>,
    head: Arc<TypedSimplePlan>,
}

/// Shape of a plan's output `slot`, as far as it is known.
fn output_shape(plan: &TypedSimplePlan, slot: usize) -> TractResult<TVec<usize>> {
    let fact = plan.model().output_fact(slot)?;
    fact.shape.as_concrete().map(|s| s.into()).ok_or_else(|| anyhow::anyhow!("output {slot} has no concrete shape"))
}

impl SplitPlan {
    /// Read the manifest at `manifest` and every part it names (checking each part's sha256), give the
    /// parts their inputs ([1, 1, height, width] for the extractors, the upstream outputs for the
    /// others) and optimise them with `kernels` (each part runs on one thread); returns the plans and
    /// the descriptor's shape.
    pub(crate) fn load(
        manifest: &Path,
        height: usize,
        width: usize,
        kernels: Kernels,
    ) -> Result<(Self, TVec<usize>), ModelError> {
        let folder = manifest.parent().unwrap_or(Path::new("."));
        let error = |reason: String| ModelError::Load { path: manifest.to_path_buf(), reason };
        let text = std::fs::read_to_string(manifest).map_err(|e| error(format!("cannot read: {e}")))?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| error(format!("not a split manifest: {e}")))?;
        if m.format != FORMAT || m.version != VERSION {
            return Err(error(format!(
                "format {} version {}, expected {FORMAT} version {VERSION}",
                m.format, m.version
            )));
        }
        if !(1..=MAX_LANES).contains(&m.lanes) || m.extract.len() != m.lanes || m.sample.len() != m.lanes {
            return Err(error(format!(
                "lanes {} (1 to {MAX_LANES}) with {} extractors and {} samplers",
                m.lanes,
                m.extract.len(),
                m.sample.len()
            )));
        }
        let load = |part: &Part, inputs: &[TVec<usize>]| load_part(folder, part, inputs, kernels);
        let image: TVec<usize> = tvec![1, 1, height, width];
        let extract = m.extract.iter().map(|p| load(p, std::slice::from_ref(&image))).collect::<Result<Vec<_>, _>>()?;
        let features = extract.iter().map(|p| output_shape(p, 0)).collect::<TractResult<Vec<_>>>();
        let features = features.map_err(|e| error(format!("{e:#}")))?;
        let sample = m.sample.iter().map(|p| load(p, &features)).collect::<Result<Vec<_>, _>>()?;
        let rows = output_shape(&sample[0], 0).map_err(|e| error(format!("{e:#}")))?;
        for (j, p) in sample.iter().enumerate() {
            if output_shape(p, 0).ok().as_ref() != Some(&rows) {
                return Err(error(format!("sampler {j} gives another shape than sampler 0 ({rows:?})")));
            }
        }
        let group = load(&m.group, std::slice::from_ref(&rows))?;
        let local = output_shape(&group, 0).map_err(|e| error(format!("{e:#}")))?;
        if local.first() != Some(&m.keypoints_per_lane) {
            return Err(error(format!(
                "group CNN gives {local:?}, the manifest says {} keypoints",
                m.keypoints_per_lane
            )));
        }
        let head = load(&m.head, &vec![local; m.lanes])?;
        let descriptor = output_shape(&head, 0).map_err(|e| error(format!("{e:#}")))?;
        Ok((SplitPlan { extract, sample, group, head }, descriptor))
    }

    /// Lanes of the model.
    pub(crate) fn lanes(&self) -> usize {
        self.extract.len()
    }
}

/// A part named by the manifest: read (its bytes checked against `part.sha256`, then released),
/// given `inputs` f32 facts, optimised with `kernels`, made runnable single-threaded.
fn load_part(
    folder: &Path,
    part: &Part,
    inputs: &[TVec<usize>],
    kernels: Kernels,
) -> Result<Arc<TypedSimplePlan>, ModelError> {
    let path = folder.join(&part.file);
    let error = |reason: String| ModelError::Load { path: path.clone(), reason };
    if part.file.is_empty() || Path::new(&part.file).components().count() != 1 || part.file.starts_with('.') {
        return Err(error("a part must be a plain file name beside split.json".into()));
    }
    let bytes = std::fs::read(&path).map_err(|e| error(format!("cannot read: {e}")))?;
    let digest: String = Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
    if !digest.eq_ignore_ascii_case(&part.sha256) {
        return Err(error(format!("sha256 {digest}, the manifest says {}", part.sha256)));
    }
    let tract_error = |e: TractError| error(format!("{e:#}"));
    let mut model = tract_onnx::onnx().model_for_read(&mut bytes.as_slice()).map_err(tract_error)?;
    drop(bytes);
    if model.inputs.len() != inputs.len() || model.outputs.len() != 1 {
        return Err(error(format!(
            "expected {} inputs and one output, found {} and {}",
            inputs.len(),
            model.inputs.len(),
            model.outputs.len()
        )));
    }
    for (slot, shape) in inputs.iter().enumerate() {
        model.set_input_fact(slot, f32::fact(shape.as_slice()).into()).map_err(tract_error)?;
    }
    let typed = model.into_typed().map_err(tract_error)?;
    if typed.output_fact(0).map_err(tract_error)?.datum_type != f32::datum_type() {
        return Err(error("output is not f32".into()));
    }
    super::optimize_with(typed, kernels)
        .and_then(|m| m.into_runnable_with_options(&super::onnx::run_options()))
        .map_err(tract_error)
}

/// One lane's run states: extractor, sampler and group CNN.
struct Lane {
    extract: TypedSimpleState,
    sample: TypedSimpleState,
    group: TypedSimpleState,
}

impl Lane {
    fn new(plan: &SplitPlan, lane: usize) -> TractResult<Self> {
        Ok(Lane {
            extract: TypedSimpleState::new(&plan.extract[lane])?,
            sample: TypedSimpleState::new(&plan.sample[lane])?,
            group: TypedSimpleState::new(&plan.group)?,
        })
    }

    /// The lane's features of the image `bev`.
    fn front(&mut self, bev: &TValue) -> TractResult<TValue> {
        first(self.extract.run(tvec![bev.clone()])?)
    }

    /// The lane's local features from every lane's features.
    fn back(&mut self, features: &TVec<TValue>) -> TractResult<TValue> {
        let rows = first(self.sample.run(features.clone())?)?;
        first(self.group.run(tvec![rows])?)
    }
}

fn first(outputs: TVec<TValue>) -> TractResult<TValue> {
    outputs.into_iter().next().ok_or_else(|| anyhow::anyhow!("a part gave no output"))
}

enum Job {
    Front(TValue),
    Back(TVec<TValue>),
}

type Reply = Result<TValue, String>;

/// A thread running some lanes: for every job, one reply per lane, in lane order.
struct Worker {
    jobs: Option<SyncSender<Job>>,
    replies: Receiver<Reply>,
    lanes: usize,
    handle: Option<JoinHandle<()>>,
}

impl Worker {
    fn start(plan: &Arc<SplitPlan>, lanes: Vec<usize>, name: String) -> Result<Self, String> {
        let (jobs, job_rx) = sync_channel::<Job>(1);
        let (reply_tx, replies) = sync_channel::<Reply>(lanes.len());
        let (ready_tx, ready) = sync_channel::<Result<(), String>>(1);
        let count = lanes.len();
        let plan = plan.clone();
        let handle = std::thread::Builder::new()
            .name(name)
            .spawn(move || {
                super::priority::yield_to_tracking();
                let states: TractResult<Vec<Lane>> = lanes.iter().map(|&l| Lane::new(&plan, l)).collect();
                drop(plan);
                let mut states = match states {
                    Ok(s) => s,
                    Err(e) => {
                        let _ = ready_tx.send(Err(format!("{e:#}")));
                        return;
                    }
                };
                let _ = ready_tx.send(Ok(()));
                while let Ok(job) = job_rx.recv() {
                    let outs: TVec<Reply> = states
                        .iter_mut()
                        .map(|lane| match &job {
                            Job::Front(bev) => lane.front(bev),
                            Job::Back(features) => lane.back(features),
                        })
                        .map(|out| out.map_err(|e| format!("{e:#}")))
                        .collect();
                    // The job's inputs go before the replies, so the caller gets its input buffer back.
                    drop(job);
                    for out in outs {
                        if reply_tx.send(out).is_err() {
                            return;
                        }
                    }
                }
            })
            .map_err(|e| format!("cannot start an inference lane: {e}"))?;
        let worker = Worker { jobs: Some(jobs), replies, lanes: count, handle: Some(handle) };
        match ready.recv() {
            Ok(Ok(())) => Ok(worker),
            Ok(Err(e)) => Err(e),
            Err(_) => Err("an inference lane stopped while starting".into()),
        }
    }

    fn send(&self, job: Job) -> Result<(), String> {
        self.jobs.as_ref().and_then(|j| j.send(job).ok()).ok_or_else(|| "an inference lane has stopped".to_string())
    }

    /// This worker's replies to the last job into `slots` (its i-th lane's at `first + i * step`).
    fn receive(&self, slots: &mut [Option<TValue>], first: usize, step: usize, errors: &mut Option<String>) {
        for i in 0..self.lanes {
            match self.replies.recv() {
                Ok(Ok(v)) => slots[first + i * step] = Some(v),
                Ok(Err(e)) => {
                    errors.get_or_insert(e);
                }
                Err(_) => {
                    errors.get_or_insert("an inference lane has stopped".into());
                    return;
                }
            }
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

/// A split model's run states: lane 0's on the caller's thread, the other lanes on `threads - 1`
/// worker threads (lane k on thread k mod threads), and the head's.
pub(crate) struct SplitRunner {
    local: Vec<Lane>,
    workers: Vec<Worker>,
    head: TypedSimpleState,
}

impl SplitRunner {
    /// Run states for `plan` on up to `threads` threads (never more than its lanes).
    pub(crate) fn new(plan: &Arc<SplitPlan>, threads: usize) -> Result<Self, String> {
        let threads = threads.clamp(1, plan.lanes());
        let owned = |t: usize| (t..plan.lanes()).step_by(threads).collect::<Vec<_>>();
        let local = owned(0).into_iter().map(|l| Lane::new(plan, l)).collect::<TractResult<Vec<_>>>();
        let local = local.map_err(|e| format!("{e:#}"))?;
        let workers = (1..threads)
            .map(|t| Worker::start(plan, owned(t), format!("bevplace-lane-{t}")))
            .collect::<Result<Vec<_>, _>>()?;
        let head = TypedSimpleState::new(&plan.head).map_err(|e| format!("{e:#}"))?;
        Ok(SplitRunner { local, workers, head })
    }

    /// The descriptor of the image `bev`: [1, D].
    pub(crate) fn run(&mut self, bev: TValue) -> Result<TValue, String> {
        let threads = self.workers.len() + 1;
        for w in &self.workers {
            w.send(Job::Front(bev.clone()))?;
        }
        let features = self.gather(threads, |lane| lane.front(&bev));
        drop(bev);
        let features = features?;
        for w in &self.workers {
            w.send(Job::Back(features.clone()))?;
        }
        let local = self.gather(threads, |lane| lane.back(&features));
        drop(features);
        let outputs = self.head.run(local?).map_err(|e| format!("{e:#}"))?;
        first(outputs).map_err(|e| format!("{e:#}"))
    }

    /// Every lane's result of `job` in lane order: the caller's lanes run here while the workers run
    /// theirs (lane k is on thread k mod threads).
    fn gather(
        &mut self,
        threads: usize,
        mut job: impl FnMut(&mut Lane) -> TractResult<TValue>,
    ) -> Result<TVec<TValue>, String> {
        let mut errors = None;
        let mut slots: [Option<TValue>; MAX_LANES] = Default::default();
        for (i, lane) in self.local.iter_mut().enumerate() {
            match job(lane) {
                Ok(v) => slots[i * threads] = Some(v),
                Err(e) => {
                    errors.get_or_insert(format!("{e:#}"));
                }
            }
        }
        for (t, w) in self.workers.iter().enumerate() {
            w.receive(&mut slots, t + 1, threads, &mut errors);
        }
        if let Some(e) = errors {
            return Err(e);
        }
        let lanes = self.local.len() + self.workers.iter().map(|w| w.lanes).sum::<usize>();
        slots[..lanes].iter_mut().map(|s| s.take().ok_or_else(|| "a lane gave no result".to_string())).collect()
    }
}
