//! Deadline monitoring of a periodic loop (docs/design.md, "Clocks"): per tick the wake-up
//! lateness, the compute time (thread CPU and wall), the age of the output at publication, met
//! or missed and why; overruns and the ticks they skipped. Memory is bounded: lateness and
//! compute times go into 1 µs histograms, so a daemon that runs for days reports exact run
//! percentiles.

/// A histogram of durations in 1 µs bins up to `BINS` µs, and everything above in one bin
/// (whose values are kept by their maximum).
#[derive(Debug, Clone)]
pub struct Histogram {
    bins: Vec<u32>,
    over: u64,
    count: u64,
    max_ns: u64,
}

const BINS: usize = 20_000;

impl Default for Histogram {
    fn default() -> Self {
        Self {
            bins: vec![0; BINS],
            over: 0,
            count: 0,
            max_ns: 0,
        }
    }
}

impl Histogram {
    pub fn add(&mut self, ns: u64) {
        let us = (ns / 1000) as usize;
        match self.bins.get_mut(us) {
            Some(b) => *b = b.saturating_add(1),
            None => self.over += 1,
        }
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// The `pct` percentile, ns, to the bin's upper edge (0 when empty).
    pub fn percentile_ns(&self, pct: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((pct / 100.0) * self.count as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (us, &n) in self.bins.iter().enumerate() {
            seen += n as u64;
            if seen >= rank {
                return ((us as u64 + 1) * 1000).min(self.max_ns);
            }
        }
        self.max_ns
    }
}

/// Why a tick's output came after its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissCause {
    /// The loop woke so late that the budget was already spent.
    LateWake,
    /// Woke in time; the tick's own work took longer than the budget left.
    LongCompute,
}

/// One tick as the loop measured it, ns on CLOCK_MONOTONIC.
#[derive(Debug, Clone, Copy)]
pub struct TickTiming {
    pub planned_wake_ns: u64,
    pub woke_ns: u64,
    /// When the tick began to compute: its inputs were in, or the grace deadline came.
    pub started_ns: u64,
    /// The grace deadline: the latest a tick starts, whatever is missing.
    pub latest_start_ns: u64,
    /// It started at the grace deadline without an input due at t_k.
    pub inputs_late: bool,
    /// When the last input due at t_k was received, if one was: the tick's output follows it
    /// by `published_ns − input_in_ns`.
    pub input_in_ns: Option<u64>,
    pub published_ns: u64,
    pub due_ns: u64,
    /// The tick's t_k on CLOCK_MONOTONIC: the output's age is `published_ns − valid_ns`.
    pub valid_ns: u64,
    pub cpu_ns: u64,
}

#[derive(Debug, Clone, Default)]
pub struct DeadlineMonitor {
    pub ticks: u64,
    pub missed: u64,
    pub missed_late_wake: u64,
    pub missed_long_compute: u64,
    /// Ticks that started at the grace deadline without an input due at them (not a miss:
    /// the late sample is counted where it is refused).
    pub late_inputs: u64,
    /// Ticks an overrun skipped (policy: skip to the current tick, never run a backlog).
    pub skipped_ticks: u64,
    /// Overruns: times the loop found its next wake-up already past.
    pub overruns: u64,
    pub wake_late: Histogram,
    pub compute_cpu: Histogram,
    pub compute_wall: Histogram,
    pub age: Histogram,
    /// From the receipt of a tick's last due input to the output's publication.
    pub input_to_output: Histogram,
}

impl DeadlineMonitor {
    /// Records a tick; returns the cause when it missed its deadline.
    pub fn record(&mut self, t: &TickTiming) -> Option<MissCause> {
        self.ticks += 1;
        let wake_late = t.woke_ns.saturating_sub(t.planned_wake_ns);
        let wall = t.published_ns.saturating_sub(t.started_ns);
        self.wake_late.add(wake_late);
        self.compute_wall.add(wall);
        self.compute_cpu.add(t.cpu_ns);
        self.age.add(t.published_ns.saturating_sub(t.valid_ns));
        self.late_inputs += u64::from(t.inputs_late);
        if let Some(input_in) = t.input_in_ns {
            self.input_to_output.add(t.published_ns.saturating_sub(input_in));
        }
        if t.published_ns <= t.due_ns {
            return None;
        }
        self.missed += 1;
        // Late wake-up if starting by the grace deadline would have met the deadline with this
        // compute time: the loop did not get the CPU in time.
        let cause = if t.latest_start_ns + wall <= t.due_ns {
            self.missed_late_wake += 1;
            MissCause::LateWake
        } else {
            self.missed_long_compute += 1;
            MissCause::LongCompute
        };
        Some(cause)
    }

    /// The next tick to run after one that ended at `now_ns`: the next on the grid, or — after
    /// an overrun — the latest whose wake-up has come, the ticks between being skipped.
    pub fn next_tick(&mut self, k: u64, now_ns: u64, wake_of: impl Fn(u64) -> u64) -> u64 {
        let mut next = k + 1;
        if wake_of(next) < now_ns {
            self.overruns += 1;
            while wake_of(next + 1) <= now_ns {
                next += 1;
                self.skipped_ticks += 1;
            }
        }
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_the_histogram_are_exact_to_the_microsecond() {
        let mut h = Histogram::default();
        for us in 1..=1000u64 {
            h.add(us * 1000 - 500);
        }
        assert_eq!(h.percentile_ns(50.0), 500_000);
        assert_eq!(h.percentile_ns(99.0), 990_000);
        assert_eq!(h.max_ns(), 999_500);
        h.add(50_000_000);
        assert_eq!(h.max_ns(), 50_000_000);
        assert_eq!(h.percentile_ns(100.0), 50_000_000);
    }

    #[test]
    fn a_miss_is_blamed_on_the_wake_up_or_the_compute() {
        let mut m = DeadlineMonitor::default();
        let base = TickTiming {
            planned_wake_ns: 0,
            woke_ns: 100_000,
            started_ns: 300_000,
            latest_start_ns: 1_000_000,
            inputs_late: false,
            input_in_ns: Some(250_000),
            published_ns: 1_200_000,
            due_ns: 2_000_000,
            valid_ns: 0,
            cpu_ns: 90_000,
        };
        assert_eq!(m.record(&base), None);
        let late_wake = TickTiming {
            woke_ns: 2_500_000,
            started_ns: 2_500_000,
            published_ns: 2_600_000,
            ..base
        };
        assert_eq!(m.record(&late_wake), Some(MissCause::LateWake));
        let long = TickTiming {
            published_ns: 3_000_000,
            ..base
        };
        assert_eq!(m.record(&long), Some(MissCause::LongCompute));
        // Its inputs late, it started at the grace deadline and still made it.
        let waited = TickTiming {
            started_ns: 1_000_000,
            inputs_late: true,
            input_in_ns: None,
            published_ns: 1_500_000,
            ..base
        };
        assert_eq!(m.record(&waited), None);
        assert_eq!(
            (
                m.ticks,
                m.missed,
                m.missed_late_wake,
                m.missed_long_compute,
                m.late_inputs
            ),
            (4, 2, 1, 1, 1)
        );
        // Three ticks had their inputs, the one at the grace deadline did not.
        assert_eq!(m.input_to_output.count(), 3);
        assert_eq!(m.input_to_output.max_ns(), 3_000_000 - 250_000);
    }

    #[test]
    fn an_overrun_skips_to_the_current_tick() {
        let mut m = DeadlineMonitor::default();
        let wake = |k: u64| k * 10;
        assert_eq!(m.next_tick(3, 35, wake), 4);
        assert_eq!(m.overruns, 0);
        // Tick 3 ended at 67: ticks 4 and 5 are past, 6 has come; 7 has not.
        assert_eq!(m.next_tick(3, 67, wake), 6);
        assert_eq!((m.overruns, m.skipped_ticks), (1, 2));
    }
}
