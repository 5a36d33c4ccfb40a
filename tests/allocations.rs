//! No filter allocates in a tick once started: every matrix of the core is fixed-size and
//! every buffer a tick fills keeps its capacity. Counted by a global allocator in every tick
//! from 10 s (the start-up has sized the buffers) to the end of the reference flight and of
//! the car's drive.

use fsvd::config::RunConfig;
use fsvd::filters::scheduler::TickScheduler;
use fsvd::filters::{filter_context, make_filter, AidingSet, FilterKind};
use fsvd::messages::topics::AnyMessage;
use fsvd::messages::topics::Sink;
use fsvd::messages::TICK_NS;
use fsvd::sim::offline::OfflineRun;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::convert::Infallible;

/// The system allocator, counting this thread's allocations (the tests run in parallel).
struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // During a thread's teardown the counter may be gone; nothing is measured then.
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: every call is passed on to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The car's drive (not built in: its sensors file lies beside it).
const DRIVE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/scenarios/ground-drive-v1.toml");

struct Samples(Vec<AnyMessage>);

impl Sink for Samples {
    type Error = Infallible;
    fn publish(&mut self, _: &str, m: AnyMessage) -> Result<(), Infallible> {
        if m.sensor_rank().is_some() {
            self.0.push(m);
        }
        Ok(())
    }
}

/// Allocations in each tick of `filter` from `from_s` to the last of the run's samples.
fn allocations_per_tick(cfg: &RunConfig, aiding: AidingSet, filter: FilterKind, from_s: u64) -> Vec<u64> {
    let mut samples = Samples(Vec::new());
    let Ok(()) = OfflineRun::new(cfg).run(&mut samples);
    let mut f = make_filter(filter, &filter_context(cfg, aiding));
    let mut scheduler = TickScheduler::default();
    let mut out = Vec::with_capacity(64);
    let start = from_s * 1_000_000_000;
    let end = samples.0.last().map_or(0, |m| m.t_valid_ns());
    let mut next = 0;
    let mut per_tick = Vec::with_capacity(1_000);
    let mut t = 0;
    while t <= end {
        while next < samples.0.len() && samples.0[next].t_valid_ns() <= t {
            let _ = scheduler.push(samples.0[next]);
            next += 1;
        }
        let before = allocations();
        let estimate = scheduler.tick(f.as_mut(), t, &mut out);
        if t >= start {
            per_tick.push(allocations() - before);
            assert_eq!(estimate.status, fsvd::messages::STATUS_VALID, "{filter} at {t} ns");
        }
        out.clear();
        t += TICK_NS;
    }
    per_tick
}

fn assert_no_allocation(scenario: &str, aiding: AidingSet, filter: FilterKind) {
    let cfg = RunConfig::resolve(scenario).expect("scenario");
    assert_no_allocation_in(&cfg, aiding, filter);
}

fn assert_no_allocation_in(cfg: &RunConfig, aiding: AidingSet, filter: FilterKind) {
    let per_tick = allocations_per_tick(cfg, aiding, filter, 10);
    assert!(per_tick.len() >= 9_000, "{} ticks", per_tick.len());
    let total: u64 = per_tick.iter().sum();
    assert_eq!(total, 0, "{filter} allocated {total} times in {} ticks", per_tick.len());
}

#[test]
fn the_fsvds_do_not_allocate_in_a_tick() {
    for filter in [FilterKind::Fsvd, FilterKind::FsvdPe, FilterKind::FsvdPeMass] {
        assert_no_allocation("reference-flight-v1", AidingSet::Thesis, filter);
    }
}

#[test]
fn the_ins_does_not_allocate_in_a_tick() {
    assert_no_allocation("reference-flight-v1", AidingSet::Thesis, FilterKind::Ins);
    assert_no_allocation("reference-flight-v1", AidingSet::Full, FilterKind::Ins);
    assert_no_allocation(DRIVE, AidingSet::Ground, FilterKind::Ins);
}

#[test]
fn the_ground_filter_does_not_allocate_in_a_tick() {
    assert_no_allocation(DRIVE, AidingSet::Ground, FilterKind::Navbus);
}

#[test]
fn the_model_aided_ins_variants_do_not_allocate_in_a_tick() {
    for filter in [FilterKind::Exvd, FilterKind::Emvd] {
        assert_no_allocation("reference-flight-v1", AidingSet::Thesis, filter);
        assert_no_allocation("reference-flight-v1", AidingSet::Full, filter);
    }
}

/// At 500 Hz, jittered by ±20 % of the period, five IMU samples and more fall in a tick, off the
/// truth's steps: every filter still fuses them without allocating.
#[test]
fn no_filter_allocates_in_a_tick_with_a_fast_jittered_imu() {
    let mut cfg = RunConfig::resolve("reference-flight-v1").expect("scenario");
    cfg.sensors.imu.rate_hz = 500.0;
    cfg.sensors.imu.jitter = 0.2;
    for filter in [FilterKind::Fsvd, FilterKind::Ins, FilterKind::Exvd, FilterKind::Emvd] {
        assert_no_allocation_in(&cfg, AidingSet::Thesis, filter);
    }
}
