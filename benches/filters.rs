//! Speed of the filters as a navigation engineer reads it: every tick of whole flights (the
//! reference flight for the quadrotor's filters, also with the IMU at 250 and 500 Hz for the
//! FSVD and the INS; the car's drive for the ground filters), its
//! median and p99 in thread CPU time and on the monotonic clock, the cost of each sensor's fusion, and the heap
//! allocations per tick. The README states the figures.
//!
//!     cargo bench --bench filters [-- FILTER…]
//!
//! Only the public filter interface is used, so the same file measures an older tree too.

use fsvd::config::RunConfig;
use fsvd::filters::scheduler::TickScheduler;
use fsvd::filters::{filter_context, make_filter, AidingSet, Filter, FilterKind};
use fsvd::messages::topics::Sink;
use fsvd::messages::topics::{AnyMessage, SensorRank};
use fsvd::messages::TICK_NS;
use fsvd::messages::{Estimate, Innovation};
use fsvd::runtime::estimator::thread_cpu_ns;
use fsvd::sim::offline::OfflineRun;
use std::alloc::{GlobalAlloc, Layout, System};
use std::convert::Infallible;
use std::hint::black_box;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// The system allocator, counting allocations (the bench is one thread).
struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: every call is passed on to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Whole flights per filter: the tick figures are over all their ticks.
const FLIGHTS: usize = 3;

/// Every sensor sample and command of one seeded run, in publication order.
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

/// A filter whose fusions are timed per sensor (wall clock: a CPU-time read per sample would
/// cost as much as a scalar fusion).
struct Timed {
    inner: Box<dyn Filter>,
    fuse_ns: [Vec<u64>; 7],
    predict_ns: Vec<u64>,
}

impl Filter for Timed {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn predict_to(&mut self, t_ns: u64) {
        let start = Instant::now();
        self.inner.predict_to(t_ns);
        self.predict_ns.push(start.elapsed().as_nanos() as u64);
    }
    fn fuse(&mut self, sample: &AnyMessage, out: &mut Vec<Innovation>) {
        let start = Instant::now();
        self.inner.fuse(sample, out);
        let ns = start.elapsed().as_nanos() as u64;
        if let Some(rank) = sample.sensor_rank() {
            self.fuse_ns[rank as usize].push(ns);
        }
    }
    fn estimate(&self) -> Estimate {
        self.inner.estimate()
    }
}

/// Drives `filter` through a whole run of `samples` as the estimator does, calling `each`
/// around every tick.
fn fly(filter: &mut dyn Filter, samples: &[AnyMessage], mut each: impl FnMut(&mut dyn FnMut())) {
    let mut scheduler = TickScheduler::default();
    let mut out = Vec::with_capacity(64);
    let end = samples.last().map_or(0, |m| m.t_valid_ns());
    let mut next = 0;
    let mut t = 0;
    while t <= end {
        while next < samples.len() && samples[next].t_valid_ns() <= t {
            let _ = scheduler.push(samples[next]);
            next += 1;
        }
        each(&mut || {
            black_box(scheduler.tick(filter, t, &mut out));
        });
        out.clear();
        t += TICK_NS;
    }
}

fn percentile(sorted: &[u64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize] as f64
}

fn us(ns: f64) -> String {
    format!("{:8.2}", ns * 1e-3)
}

/// `imu` labels the IMU's rate, Hz.
fn bench(kind: FilterKind, cfg: &RunConfig, aiding: AidingSet, samples: &[AnyMessage], imu: &str) {
    let ctx = filter_context(cfg, aiding);
    let mut ticks = Vec::new();
    let mut wall = Vec::new();
    let mut allocations = Vec::new();
    for _ in 0..FLIGHTS {
        let mut filter = make_filter(kind, &ctx);
        fly(filter.as_mut(), samples, |tick| {
            let a0 = ALLOCATIONS.load(Ordering::Relaxed);
            let t0 = thread_cpu_ns();
            // The monotonic clock inside the thread-CPU reads: a vDSO read of ≈ 20 ns where
            // the thread-CPU clock is a system call (`empty tick`), and the same flights.
            let w0 = Instant::now();
            tick();
            let w = w0.elapsed().as_nanos() as u64;
            let (t1, a1) = (thread_cpu_ns(), ALLOCATIONS.load(Ordering::Relaxed));
            ticks.push(t1.saturating_sub(t0));
            wall.push(w);
            allocations.push(a1 - a0);
        });
    }
    // TICK_DUMP=PREFIX writes every tick's thread-CPU and monotonic ns, in flight order, to
    // PREFIX-FILTER-AIDING-RATE: which ticks make the p99.
    if let Ok(prefix) = std::env::var("TICK_DUMP") {
        let text: String = ticks.iter().zip(&wall).map(|(t, w)| format!("{t} {w}\n")).collect();
        let path = format!("{prefix}-{}-{}-{imu}", kind.name(), aiding.name());
        std::fs::write(&path, text).unwrap_or_else(|e| eprintln!("{path}: {e}"));
    }
    ticks.sort_unstable();
    wall.sort_unstable();
    let per_flight = allocations.len() / FLIGHTS;
    // After the first 10 s: the start-up sizes every buffer once.
    let steady: Vec<u64> = allocations[..per_flight].iter().skip(1_000).copied().collect();
    allocations.sort_unstable();
    let mean = allocations.iter().sum::<u64>() as f64 / allocations.len() as f64;
    let (median, p99) = (percentile(&ticks, 0.5), percentile(&ticks, 0.99));
    let (wall_median, wall_p99) = (percentile(&wall, 0.5), percentile(&wall, 0.99));
    println!(
        "{:<14} {:<7} IMU {:>3} Hz  tick median {} µs  p99 {} µs  ({:.1}× median, {} ticks)  monotonic: median {} µs  p99 {} µs ({:.1}×)  allocations/tick: median {} mean {:.2} max after 10 s {}",
        kind.name(),
        aiding.name(),
        imu,
        us(median),
        us(p99),
        p99 / median,
        ticks.len(),
        us(wall_median),
        us(wall_p99),
        wall_p99 / wall_median,
        percentile(&allocations, 0.5),
        mean,
        steady.iter().max().copied().unwrap_or(0),
    );
    let mut timed = Timed {
        inner: make_filter(kind, &ctx),
        fuse_ns: Default::default(),
        predict_ns: Vec::new(),
    };
    fly(&mut timed, samples, |tick| tick());
    let mut line = format!(
        "{:<34} per call, median µs: predict {}",
        "",
        us(median_of(&mut timed.predict_ns))
    );
    for (rank, name) in [
        (SensorRank::MotorCommand, "command"),
        (SensorRank::Imu, "imu"),
        (SensorRank::MotorSpeed, "motor speed"),
        (SensorRank::Baro, "baro"),
        (SensorRank::Mag, "mag"),
        (SensorRank::Gps, "gnss"),
        (SensorRank::Odometer, "odometer"),
    ] {
        let times = &mut timed.fuse_ns[rank as usize];
        if !times.is_empty() {
            line += &format!("  {name} {}", us(median_of(times)).trim());
        }
    }
    println!("{line}");
}

fn median_of(v: &mut [u64]) -> f64 {
    v.sort_unstable();
    percentile(v, 0.5)
}

fn main() {
    // `cargo bench` passes `--bench`; any other argument names a filter to measure alone.
    let only: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let wanted = |k: FilterKind| only.is_empty() || only.iter().any(|o| o == k.name());
    let run = |cfg: &RunConfig| {
        let mut samples = Samples(Vec::new());
        let Ok(()) = OfflineRun::new(cfg).run(&mut samples);
        samples.0
    };
    // What a tick that does nothing reads on either clock: the clock reads' own cost, in
    // every figure.
    let (mut empty, mut empty_wall): (Vec<u64>, Vec<u64>) = (0..30_000)
        .map(|_| {
            let t0 = thread_cpu_ns();
            let w0 = Instant::now();
            let w = w0.elapsed().as_nanos() as u64;
            (thread_cpu_ns().saturating_sub(t0), w)
        })
        .unzip();
    empty.sort_unstable();
    empty_wall.sort_unstable();
    println!(
        "empty tick: median {} µs  p99 {} µs (the thread-CPU clock's reads); monotonic: median {} µs  p99 {} µs",
        us(percentile(&empty, 0.5)),
        us(percentile(&empty, 0.99)),
        us(percentile(&empty_wall, 0.5)),
        us(percentile(&empty_wall, 0.99))
    );
    let flight = RunConfig::builtin("reference-flight-v1").expect("built-in scenario");
    let samples = run(&flight);
    for kind in [
        FilterKind::Ins,
        FilterKind::Fsvd,
        FilterKind::FsvdPe,
        FilterKind::FsvdPeMass,
        FilterKind::Exvd,
        FilterKind::Emvd,
    ] {
        if wanted(kind) {
            bench(kind, &flight, AidingSet::Thesis, &samples, "100");
        }
    }
    // The FSVD fuses every IMU sample at its own time; the INS integrates an interval's samples
    // and propagates its covariance once: their ticks with the IMU faster than the grid.
    for rate in [250.0, 500.0] {
        let mut fast = flight.clone();
        fast.sensors.imu.rate_hz = rate;
        let samples = run(&fast);
        for kind in [FilterKind::Ins, FilterKind::Fsvd] {
            if wanted(kind) {
                bench(kind, &fast, AidingSet::Thesis, &samples, &format!("{rate}"));
            }
        }
    }
    let drive = RunConfig::resolve(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/scenarios/ground-drive-v1.toml"
    ))
    .expect("the car's scenario");
    let samples = run(&drive);
    for kind in [FilterKind::Navbus, FilterKind::Ins] {
        if wanted(kind) {
            bench(kind, &drive, AidingSet::Ground, &samples, "100");
        }
    }
}
