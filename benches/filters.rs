//! Speed of the filters, measured here rather than asserted in tests: one 10 ms tick of each
//! filter with all its updates, the FSVD's prediction step and its dual-number model Jacobian,
//! and a whole 100 s offline run with both filters. The README states the figures.
//!
//!     cargo bench --bench filters

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use fsvd::config::RunConfig;
use fsvd::filters::fsvd::{Fsvd, FsvdPe};
use fsvd::filters::ins::InsGps;
use fsvd::filters::scheduler::TickScheduler;
use fsvd::filters::{filter_context, AidingSet, Filter};
use fsvd::messages::topics::AnyMessage;
use fsvd::models::quadrotor::{derivative, External, QuadrotorParams};
use fsvd::runtime::clock::TICK_NS;
use fsvd::runtime::estimator::Sink;
use fsvd::sim::offline::OfflineRun;
use nalgebra::{Quaternion, SVector, Vector3, Vector4};
use num_dual::{jacobian, DualSVec64};
use std::convert::Infallible;
use std::hint::black_box;

/// Every sensor sample and command of one seeded flight, in publication order.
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

/// A filter and its scheduler brought to `t_ns` on the recorded samples.
fn prepared<F: Filter + Clone>(mut filter: F, samples: &[AnyMessage], t_ns: u64) -> (F, TickScheduler) {
    let mut scheduler = TickScheduler::default();
    let mut out = Vec::new();
    let mut next = 0;
    let mut t = 0;
    while t <= t_ns {
        while next < samples.len() && samples[next].t_valid_ns() <= t {
            let _ = scheduler.push(samples[next]);
            next += 1;
        }
        scheduler.tick(&mut filter, t, &mut out);
        out.clear();
        t += TICK_NS;
    }
    (filter, scheduler)
}

/// One tick: the tick at 40 s has every sensor due, GPS and magnetometer included.
fn bench_tick<F: Filter + Clone>(c: &mut Criterion, name: &str, filter: F, samples: &[AnyMessage]) {
    let t_ns = 40 * 1_000_000_000 - TICK_NS;
    let (filter, scheduler) = prepared(filter, samples, t_ns);
    let tick: Vec<AnyMessage> = samples
        .iter()
        .copied()
        .filter(|m| m.t_valid_ns() > t_ns && m.t_valid_ns() <= t_ns + TICK_NS)
        .collect();
    c.bench_function(name, |b| {
        b.iter_batched(
            || (filter.clone(), scheduler.clone(), Vec::with_capacity(64)),
            |(mut f, mut s, mut out)| {
                for m in &tick {
                    let _ = s.push(*m);
                }
                black_box(s.tick(&mut f, t_ns + TICK_NS, &mut out))
            },
            BatchSize::SmallInput,
        )
    });
}

fn benches(c: &mut Criterion) {
    let cfg = RunConfig::builtin("reference-flight-v1").expect("scenario");
    let ctx = filter_context(&cfg, AidingSet::Thesis);
    let mut samples = Samples(Vec::new());
    let Ok(()) = OfflineRun::new(&cfg).run(&mut samples);

    bench_tick(c, "fsvd tick (all updates, t = 40 s)", Fsvd::new(&ctx), &samples.0);
    bench_tick(c, "fsvd-pe tick (all updates, t = 40 s)", FsvdPe::new(&ctx), &samples.0);
    bench_tick(c, "ins tick (all updates, t = 40 s)", InsGps::new(&ctx), &samples.0);

    // The FSVD model's Jacobian by dual numbers: 13 rates against a 23-dimensional error (the filter's; the barometer offset does not enter the model).
    type D = DualSVec64<23>;
    let params = QuadrotorParams::from_config(&cfg.vehicle).cast::<D>();
    let g = D::from(9.81);
    let u = Vector4::new(7.3, 7.0, 6.9, 7.2).map(D::from);
    c.bench_function("quadrotor model Jacobian (num-dual, 13 x 23)", |b| {
        b.iter(|| {
            jacobian(
                |dx: SVector<D, 23>| {
                    let v = Vector3::new(dx[3], dx[4], dx[5]) + Vector3::new(2.0, -1.0, 0.5).map(D::from);
                    let w = Vector3::new(dx[15], dx[16], dx[17]) + Vector3::new(0.2, -0.1, 0.3).map(D::from);
                    let wm = Vector4::new(dx[18], dx[19], dx[20], dx[21]) + Vector4::repeat(D::from(487.0));
                    let q = Quaternion::new(D::from(1.0), dx[6] * 0.5, dx[7] * 0.5, dx[8] * 0.5);
                    let d = derivative(&params, g, &q, &v, &w, &wm, &u, &External::none());
                    let mut out = SVector::<D, 13>::zeros();
                    out.fixed_rows_mut::<3>(0).copy_from(&d.p_n);
                    out.fixed_rows_mut::<3>(3).copy_from(&d.v_b);
                    out.fixed_rows_mut::<3>(6).copy_from(&d.omega_b);
                    out.fixed_rows_mut::<4>(9).copy_from(&d.motor_omega);
                    out
                },
                black_box(&SVector::<f64, 23>::zeros()),
            )
        })
    });

    let mut group = c.benchmark_group("whole run");
    group.sample_size(10);
    group.bench_function("100 s reference flight, fsvd + ins", |b| {
        b.iter(|| {
            let filters: Vec<Box<dyn Filter>> = vec![Box::new(Fsvd::new(&ctx)), Box::new(InsGps::new(&ctx))];
            let mut run = OfflineRun::with_filters(&cfg, filters).expect("run");
            let mut sink = Samples(Vec::with_capacity(60_000));
            let Ok(()) = run.run(&mut sink);
            black_box(sink.0.len())
        })
    });
    group.bench_function("100 s reference flight, no filters", |b| {
        b.iter(|| {
            let mut sink = Samples(Vec::with_capacity(60_000));
            let Ok(()) = OfflineRun::new(&cfg).run(&mut sink);
            black_box(sink.0.len())
        })
    });
    group.finish();
}

criterion_group!(filter_benches, benches);
criterion_main!(filter_benches);
