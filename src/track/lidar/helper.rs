//! A second thread for the point registration: it searches the partners of half of the scan's
//! points at each iteration, so that a scan's registration runs on two cores. Its buffers are made
//! when it starts; the points, the pose and the sums are handed over through a mutex and a
//! condition variable, without allocating. On a busy machine the registering thread takes back a
//! half the helper has not begun, so a registration never waits for a free core.

use std::sync::{Arc, Condvar, Mutex, MutexGuard, RwLock, RwLockReadGuard};
use std::thread::JoinHandle;

use nalgebra::{Isometry3, Point3};

use super::icp::{IcpSettings, System};
use super::voxel::VoxelMap;

/// The helper thread and its hand-over slot.
pub(crate) struct Helper {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

struct Shared {
    map: Arc<RwLock<VoxelMap>>,
    slot: Mutex<Slot>,
    changed: Condvar,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    /// Sums asked for, not begun.
    Work,
    Done,
    Failed,
    Quit,
}

/// The helper's points, and one iteration's pose, settings and sums.
struct Slot {
    state: State,
    points: Vec<Point3<f32>>,
    pose: Isometry3<f64>,
    settings: IcpSettings,
    system: System,
}

impl Helper {
    /// Scans with fewer registered points than this are registered on one thread (the hand-over
    /// would cost more than it saves).
    pub(crate) const MIN_POINTS: usize = 512;

    /// A helper reading `map`, for at most `max_points` points an iteration.
    pub(crate) fn start(map: Arc<RwLock<VoxelMap>>, max_points: usize) -> std::io::Result<Self> {
        let slot = Slot {
            state: State::Idle,
            points: Vec::with_capacity(max_points),
            pose: Isometry3::identity(),
            settings: IcpSettings { max_distance_m: 0.0, kernel_m: 1.0, max_iterations: 1, convergence: 0.0 },
            system: System::default(),
        };
        let shared = Arc::new(Shared { map, slot: Mutex::new(slot), changed: Condvar::new() });
        let theirs = shared.clone();
        let thread = std::thread::Builder::new().name("track-icp".into()).spawn(move || run(&theirs))?;
        Ok(Helper { shared, thread: Some(thread) })
    }

    /// The points of the alignment to come (at most [`Helper::capacity`] of them).
    pub(crate) fn load(&self, points: &[Point3<f32>]) {
        let mut slot = lock(&self.shared.slot);
        slot.points.clear();
        slot.points.extend_from_slice(points);
    }

    /// How many points [`Helper::load`] takes at most.
    pub(crate) fn capacity(&self) -> usize {
        lock(&self.shared.slot).points.capacity()
    }

    /// Start the sums of the loaded points at `pose`.
    pub(crate) fn begin(&self, pose: &Isometry3<f64>, settings: &IcpSettings) {
        let mut slot = lock(&self.shared.slot);
        slot.pose = *pose;
        slot.settings = *settings;
        slot.state = State::Work;
        self.shared.changed.notify_all();
    }

    /// The sums begun last, once the helper has them; `None` if it has not begun them yet (a busy
    /// machine: they are taken back, and the caller computes them) or failed.
    pub(crate) fn finish(&self) -> Option<System> {
        // The helper holds the slot while it sums: holding it here, they are done or not begun.
        let mut slot = lock(&self.shared.slot);
        let done = slot.state == State::Done;
        slot.state = State::Idle;
        done.then_some(slot.system)
    }

    /// Wait until the helper has done the sums begun last (tests: so that `finish` finds them).
    #[cfg(test)]
    fn settle(&self) {
        let mut slot = lock(&self.shared.slot);
        while slot.state == State::Work {
            slot = self.shared.changed.wait(slot).unwrap_or_else(|e| e.into_inner());
        }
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

/// The helper's loop: wait for work, sum, hand back.
fn run(shared: &Shared) {
    let mut slot = lock(&shared.slot);
    loop {
        while !matches!(slot.state, State::Work | State::Quit) {
            slot = shared.changed.wait(slot).unwrap_or_else(|e| e.into_inner());
        }
        if slot.state == State::Quit {
            return;
        }
        let map = read(&shared.map);
        let sums = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            System::of(&slot.points, &map, &slot.pose, &slot.settings)
        }));
        drop(map);
        // A panic is a bug; the caller then sums these points itself.
        match sums {
            Ok(system) => (slot.system, slot.state) = (system, State::Done),
            Err(_) => slot.state = State::Failed,
        }
        shared.changed.notify_all();
    }
}

/// The slot, also when another thread panicked holding it (its state stays consistent).
fn lock(slot: &Mutex<Slot>) -> MutexGuard<'_, Slot> {
    slot.lock().unwrap_or_else(|e| e.into_inner())
}

/// The map for reading, also after a panic elsewhere (it is only written between scans).
pub(crate) fn read(map: &RwLock<VoxelMap>) -> RwLockReadGuard<'_, VoxelMap> {
    map.read().unwrap_or_else(|e| e.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A map of a 40 x 40 m floor (lines 2 m apart) and two walls, and a scan of it seen from a shifted pose.
    fn scene() -> (Arc<RwLock<VoxelMap>>, Vec<Point3<f32>>) {
        let mut points = Vec::new();
        for i in 0..200 {
            for j in (0..200).step_by(10) {
                points.push(Point3::new(i as f32 * 0.2 - 20.0, j as f32 * 0.2 - 20.0, -1.5));
            }
            for h in 0..15 {
                points.push(Point3::new(i as f32 * 0.2 - 20.0, 12.0, h as f32 * 0.2 - 1.5));
                points.push(Point3::new(15.0, i as f32 * 0.2 - 20.0, h as f32 * 0.2 - 1.5));
            }
        }
        let mut map = VoxelMap::new(1.0, 100.0, 10_000);
        map.update(points.iter().copied(), &Isometry3::identity());
        let scan = points.iter().step_by(3).map(|p| p + nalgebra::Vector3::new(0.3, -0.2, 0.0)).collect();
        (Arc::new(RwLock::new(map)), scan)
    }

    const SETTINGS: IcpSettings =
        IcpSettings { max_distance_m: 1.5, kernel_m: 0.5, max_iterations: 1, convergence: 0.0 };

    #[test]
    fn the_helper_sums_its_points_as_the_caller_would() {
        let (map, scan) = scene();
        let helper = Helper::start(map.clone(), scan.len()).expect("thread");
        let pose = Isometry3::translation(0.1, 0.05, 0.0);
        let want = System::of(&scan, &read(&map), &pose, &SETTINGS);
        assert!(want.count > scan.len() / 2, "{} partners", want.count);
        for _ in 0..3 {
            helper.load(&scan);
            helper.begin(&pose, &SETTINGS);
            helper.settle();
            let got = helper.finish().expect("the helper's sums");
            assert_eq!(got.count, want.count);
            assert!((got.jtr - want.jtr).norm() <= 1e-9 * want.jtr.norm(), "{:?} vs {:?}", got.jtr, want.jtr);
        }
        assert!(helper.finish().is_none(), "nothing begun: nothing to hand back");
    }

    #[test]
    fn two_threads_align_as_one() {
        let (map, scan) = scene();
        let helper = Helper::start(map.clone(), scan.len()).expect("thread");
        let settings = IcpSettings { max_iterations: 50, convergence: 1e-6, ..SETTINGS };
        let guess = Isometry3::identity();
        let one = super::super::icp::align(&scan, &read(&map), guess, &settings, None).expect("one thread");
        let two = super::super::icp::align(&scan, &read(&map), guess, &settings, Some(&helper)).expect("two");
        assert!(scan.len() >= Helper::MIN_POINTS);
        assert_eq!((one.inliers, one.iterations), (two.inliers, two.iterations));
        let d = one.pose.inverse() * two.pose;
        assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9, "{d:?}");
        // It found most of the shift (the map keeps a subset of each voxel's points).
        assert!((one.pose.translation.vector - nalgebra::Vector3::new(-0.3, 0.2, 0.0)).norm() < 0.1, "{one:?}");
    }
}
