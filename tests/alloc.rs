//! The per-step path allocates nothing: a counting global allocator around lockstep steps.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use shoal::config::scenario::Scenario;
use shoal::model::controller::Mode;
use shoal::run::in_process::Lockstep;
use shoal_test_support::{plan_on, zoh_1ms};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Counting is on only in the thread under test (the harness's own threads allocate
    /// now and then).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn lockstep_steps_do_not_allocate() {
    use shoal::model::observer::NeighbourHold::{Model, Zoh};
    for (mode, substeps, hold) in [
        (Mode::Learn, 1, Zoh),
        (Mode::Learn, 4, Zoh),
        (Mode::Learn, 4, Model),
    ] {
        let mut s = zoh_1ms(Scenario::paper());
        s.substeps = substeps;
        s.dt_s = 0.001 * f64::from(substeps);
        s.output.telemetry_interval_s = s.dt_s;
        s.metrics.approx_sample_interval_s = s.dt_s;
        s.neighbour_hold = hold;
        // Make the W̄ window cover the steps measured, so its accumulation is included.
        s.duration_s = 1.0;
        s.learning.window_s = Some([0.0, 1.0]);
        let plan = plan_on(s, "ring", mode, None);
        let mut ls = Lockstep::new(&plan);
        ls.step(|_, _| {}).unwrap();
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        COUNTING.with(|c| c.set(true));
        for _ in 0..200 {
            ls.step(|_, _| {}).unwrap();
        }
        COUNTING.with(|c| c.set(false));
        let during = ALLOCATIONS.load(Ordering::Relaxed) - before;
        assert_eq!(
            during, 0,
            "{mode:?} with {substeps} substeps, {hold:?} hold: {during} allocations in 200 steps"
        );
    }
}

/// A batch's step on one thread (issue 36): the environments' steps, the τ read and the
/// state rows written allocate nothing once the first steps have sized what they keep.
#[test]
fn a_batch_step_on_one_thread_does_not_allocate() {
    use shoal::run::batch::Batch;
    use std::sync::Arc;
    let mut s =
        Scenario::load(&shoal_test_support::root().join("scenarios/acoustic.toml")).unwrap();
    s.duration_s = 1e4;
    let plans: shoal::run::batch::PlanFor = Arc::new(move |b, _| {
        let mut s = s.clone();
        s.seed = b as u64;
        Ok(shoal_test_support::learn_plan(s, "ring"))
    });
    let mut batch = Batch::new(4, plans, &[2], false, 1).unwrap();
    let tau = vec![1.0; 4 * 3];
    for _ in 0..50 {
        batch.step(&tau).unwrap();
    }
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    for _ in 0..100 {
        batch.step(&tau).unwrap();
    }
    COUNTING.with(|c| c.set(false));
    let during = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert_eq!(
        during, 0,
        "{during} allocations in 100 batch steps of 4 environments"
    );
}
