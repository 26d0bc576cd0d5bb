//! A second thread that registers part of a query's top-k entries, so that a query's registration
//! runs on two cores. Everything it uses is made when it starts; a query is handed over and back
//! through a mutex and a condition variable, without allocating.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

use super::locator::{register_entry, EntryBuffers};
use crate::bev::BevImage;
use crate::map::Map;
use crate::register::{Prepared, Registrar, Registration, SearchWindow};

/// The helper thread and its hand-over slot.
pub(crate) struct Helper {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

struct Shared {
    slot: Mutex<Slot>,
    changed: Condvar,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    Work,
    Done,
    Quit,
}

/// What a query hands over: its image, the entries to register and the window; and the results.
struct Slot {
    state: State,
    /// The handing thread's pipeline stage, which the helper's work is accounted to.
    stage: StageTag,
    image: BevImage,
    entries: Vec<usize>,
    window: SearchWindow,
    /// One per entry, in order: None where the entry did not register.
    results: Vec<Option<Registration>>,
}

/// The helper's own engine and buffers.
struct Worker {
    map: Arc<Map>,
    registrar: Registrar,
    query: Prepared,
    entry: EntryBuffers,
    /// The query's image.
    image: BevImage,
    entries: Vec<usize>,
    results: Vec<Option<Registration>>,
}

impl Helper {
    /// A helper for queries of `map` registering with an engine like `registrar`, at most
    /// `capacity` entries a query.
    pub(crate) fn start(map: Arc<Map>, registrar: Registrar, capacity: usize) -> std::io::Result<Self> {
        let side = map.images().side();
        let slot = Slot {
            state: State::Idle,
            stage: this_stage(),
            image: BevImage::zeros(side, side),
            entries: Vec::with_capacity(capacity),
            window: SearchWindow::wide(0.0),
            results: Vec::with_capacity(capacity),
        };
        let shared = Arc::new(Shared { slot: Mutex::new(slot), changed: Condvar::new() });
        let worker = Worker {
            entry: EntryBuffers::new(&map, &registrar),
            map,
            query: registrar.prepared(),
            registrar,
            image: BevImage::zeros(side, side),
            entries: Vec::with_capacity(capacity),
            results: Vec::with_capacity(capacity),
        };
        let theirs = shared.clone();
        let thread = std::thread::Builder::new().name("register".into()).spawn(move || worker.run(&theirs))?;
        Ok(Helper { shared, thread: Some(thread) })
    }

    /// Hand over a query: its image, the entries to register (at most the capacity) and the window.
    pub(crate) fn begin(&self, image: &BevImage, entries: impl Iterator<Item = usize>, window: SearchWindow) {
        let mut slot = lock(&self.shared.slot);
        slot.image.copy_from(image);
        slot.entries.clear();
        let room = slot.entries.capacity();
        slot.entries.extend(entries.take(room));
        slot.window = window;
        slot.stage = this_stage();
        slot.state = State::Work;
        self.shared.changed.notify_all();
    }

    /// Wait for the query handed over last; its results (one per entry, in order) into `out`.
    pub(crate) fn finish(&self, out: &mut Vec<Option<Registration>>) {
        let mut slot = lock(&self.shared.slot);
        while slot.state == State::Work {
            slot = self.shared.changed.wait(slot).unwrap_or_else(|e| e.into_inner());
        }
        out.clear();
        out.extend(slot.results.iter().copied());
        slot.state = State::Idle;
    }
}

impl Drop for Helper {
    fn drop(&mut self) {
        lock(&self.shared.slot).state = State::Quit;
        self.shared.changed.notify_all();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Worker {
    fn run(mut self, shared: &Shared) {
        loop {
            let window = {
                let mut slot = lock(&shared.slot);
                while !matches!(slot.state, State::Work | State::Quit) {
                    slot = shared.changed.wait(slot).unwrap_or_else(|e| e.into_inner());
                }
                if slot.state == State::Quit {
                    return;
                }
                self.image.copy_from(&slot.image);
                self.entries.clear();
                self.entries.extend_from_slice(&slot.entries);
                take_stage(slot.stage);
                slot.window
            };
            self.register(&window);
            let mut slot = lock(&shared.slot);
            slot.results.clear();
            slot.results.extend_from_slice(&self.results);
            if slot.state == State::Work {
                slot.state = State::Done;
            }
            shared.changed.notify_all();
        }
    }

    fn register(&mut self, window: &SearchWindow) {
        let Worker { map, registrar, query, entry, image, entries, results } = self;
        results.clear();
        let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let prepared = registrar.prepare(image, query).is_ok();
            for &e in entries.iter() {
                results.push(prepared.then(|| register_entry(map, registrar, query, entry, e, window)).flatten());
            }
        }));
        // A panic is a bug; the query then just lacks these registrations.
        if run.is_err() {
            results.clear();
            results.extend(entries.iter().map(|_| None));
        }
    }
}

/// The live pipeline's stage tag of a thread (its allocation accounting; none without the pipeline).
#[cfg(feature = "onnx")]
type StageTag = crate::live::Stage;
#[cfg(not(feature = "onnx"))]
type StageTag = ();

/// The calling thread's stage.
fn this_stage() -> StageTag {
    #[cfg(feature = "onnx")]
    return crate::live::current_stage();
}

/// Mark the calling thread with `stage`.
fn take_stage(stage: StageTag) {
    #[cfg(feature = "onnx")]
    crate::live::enter(stage);
    #[cfg(not(feature = "onnx"))]
    let () = stage;
}

/// The slot, also when another thread panicked holding it (its state stays consistent).
fn lock(slot: &Mutex<Slot>) -> MutexGuard<'_, Slot> {
    slot.lock().unwrap_or_else(|e| e.into_inner())
}
