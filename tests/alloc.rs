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
