//! Sums over runs that do not depend on how the runs are grouped or ordered, so a Monte Carlo
//! merged from shards gives the figures of one campaign bit for bit.
//!
//! `ExactSum` keeps the exact sum of its values as non-overlapping partials (Shewchuk's
//! algorithm, as Python's `math.fsum`): every addition is an error-free transformation, so the
//! partials always sum exactly to the values', and `value` rounds that exact real once, to
//! nearest. The exact real does not depend on the order of additions, hence neither does the
//! value. `CpuHistogram` counts tick CPU times in bins of at most 1/64 relative width, so
//! their percentiles merge exactly too.

use std::collections::BTreeMap;

/// The exact sum of finite values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExactSum {
    /// Non-overlapping, increasing in magnitude; their exact sum is the sum of every value added.
    partials: Vec<f64>,
}

impl ExactSum {
    /// Adds a finite value (callers skip NaN and infinities, which have no exact sum).
    pub fn add(&mut self, value: f64) {
        let mut x = value;
        let mut kept = 0;
        for j in 0..self.partials.len() {
            let mut y = self.partials[j];
            if x.abs() < y.abs() {
                std::mem::swap(&mut x, &mut y);
            }
            let hi = x + y;
            let lo = y - (hi - x);
            if lo != 0.0 {
                self.partials[kept] = lo;
                kept += 1;
            }
            x = hi;
        }
        self.partials.truncate(kept);
        self.partials.push(x);
    }

    /// Adds every value another sum holds.
    pub fn merge(&mut self, other: &ExactSum) {
        for p in &other.partials {
            self.add(*p);
        }
    }

    /// The exact sum rounded once to the nearest f64 (ties to even); 0 for no values.
    pub fn value(&self) -> f64 {
        let p = &self.partials;
        let Some(&top) = p.last() else {
            return 0.0;
        };
        let mut hi = top;
        let mut lo = 0.0;
        let mut n = p.len() - 1;
        while n > 0 {
            let x = hi;
            n -= 1;
            let y = p[n];
            hi = x + y;
            lo = y - (hi - x);
            if lo != 0.0 {
                break;
            }
        }
        // Round half to even when what is left below `lo` tips a tie the other way.
        if n > 0 && ((lo < 0.0 && p[n - 1] < 0.0) || (lo > 0.0 && p[n - 1] > 0.0)) {
            let y = lo * 2.0;
            let x = hi + y;
            if y == x - hi {
                hi = x;
            }
        }
        hi
    }

    /// The partials, for a shard file.
    pub fn partials(&self) -> &[f64] {
        &self.partials
    }

    /// A sum from a shard file's partials: their exact sum is kept whatever their form.
    pub fn from_values(values: &[f64]) -> Self {
        let mut sum = Self::default();
        for v in values {
            sum.add(*v);
        }
        sum
    }
}

/// Counts of tick CPU times, ns, in bins: exact below 128 ns, above in 64 bins per octave.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CpuHistogram {
    bins: BTreeMap<u32, u64>,
}

impl CpuHistogram {
    fn bin(ns: u64) -> u32 {
        if ns < 128 {
            return ns as u32;
        }
        let octave = 63 - ns.leading_zeros();
        128 + (octave - 7) * 64 + ((ns >> (octave - 6)) & 63) as u32
    }

    /// The middle of a bin, ns.
    fn centre(bin: u32) -> f64 {
        if bin < 128 {
            return bin as f64;
        }
        let octave = (bin - 128) / 64 + 7;
        let width = 1u64 << (octave - 6);
        let low = (64 + u64::from((bin - 128) % 64)) * width;
        low as f64 + width as f64 / 2.0
    }

    pub fn is_empty(&self) -> bool {
        self.bins.is_empty()
    }

    pub fn add(&mut self, ns: u64) {
        *self.bins.entry(Self::bin(ns)).or_default() += 1;
    }

    pub fn merge(&mut self, other: &CpuHistogram) {
        for (bin, count) in &other.bins {
            *self.bins.entry(*bin).or_default() += count;
        }
    }

    /// The (bin, count) pairs, for a shard file.
    pub fn bins(&self) -> impl Iterator<Item = (u32, u64)> + '_ {
        self.bins.iter().map(|(b, c)| (*b, *c))
    }

    /// A histogram from a shard file's pairs.
    pub fn from_bins(bins: impl IntoIterator<Item = (u32, u64)>) -> Self {
        let mut h = Self::default();
        for (bin, count) in bins {
            *h.bins.entry(bin).or_default() += count;
        }
        h
    }

    /// The `pct` percentile as `stats::percentile` takes it, each time its bin's middle; NaN
    /// when empty.
    pub fn percentile(&self, pct: f64) -> f64 {
        let n: u64 = self.bins.values().sum();
        if n == 0 {
            return f64::NAN;
        }
        let rank = pct / 100.0 * (n - 1) as f64;
        let (lo, hi) = (rank.floor() as u64, rank.ceil() as u64);
        let at = |r: u64| {
            let mut seen = 0;
            for (bin, count) in &self.bins {
                seen += count;
                if r < seen {
                    return Self::centre(*bin);
                }
            }
            f64::NAN
        };
        let (a, b) = (at(lo), at(hi));
        a + (b - a) * (rank - lo as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::seq::SliceRandom;
    use rand::{Rng, SeedableRng};

    /// Values of every magnitude and sign, as a lost filter's NEES beside a bias error.
    fn values(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let mantissa: f64 = rng.random_range(-1.0..1.0);
                mantissa * 10f64.powi(rng.random_range(-20..20))
            })
            .collect()
    }

    #[test]
    fn the_sum_is_the_same_in_any_order_and_any_grouping() {
        let v = values(5_000, 7);
        let whole = ExactSum::from_values(&v);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        for _ in 0..20 {
            let mut shuffled = v.clone();
            shuffled.shuffle(&mut rng);
            let cut = rng.random_range(0..shuffled.len());
            let mut a = ExactSum::from_values(&shuffled[..cut]);
            a.merge(&ExactSum::from_values(&shuffled[cut..]));
            assert_eq!(a.value().to_bits(), whole.value().to_bits());
        }
    }

    #[test]
    fn the_sum_is_exact_where_a_plain_sum_is_not() {
        assert_eq!(ExactSum::from_values(&[1e100, 1.0, -1e100]).value(), 1.0);
        assert_eq!(ExactSum::from_values(&[0.1; 10]).value(), 1.0);
        // 1 + 2^-53 + 2^-106 rounds up, which rounding each addition would not.
        let tie = ExactSum::from_values(&[1.0, 2f64.powi(-53), 2f64.powi(-106)]);
        assert_eq!(tie.value(), 1.0 + f64::EPSILON);
        assert_eq!(ExactSum::default().value(), 0.0);
    }

    #[test]
    fn histogram_bins_are_exact_below_128_ns_and_within_a_64th_above() {
        for ns in [
            0u64,
            1,
            127,
            128,
            129,
            1_000,
            54_321,
            790_000,
            123_456_789,
            u64::MAX / 2,
        ] {
            let centre = CpuHistogram::centre(CpuHistogram::bin(ns));
            if ns < 128 {
                assert_eq!(centre, ns as f64);
            }
            assert!((centre - ns as f64).abs() <= ns as f64 / 128.0 + 0.5, "{ns}: {centre}");
        }
        let mut a = CpuHistogram::default();
        let mut b = CpuHistogram::default();
        for ns in 0..1000 {
            a.add(ns);
            b.add(ns * 1000);
        }
        let mut ab = a.clone();
        ab.merge(&b);
        let mut ba = b.clone();
        ba.merge(&a);
        assert_eq!(ab, ba);
        let mut small = CpuHistogram::default();
        for ns in 0..100 {
            small.add(ns);
        }
        assert_eq!(
            small.percentile(50.0),
            49.5,
            "as `stats::percentile` where bins are exact"
        );
    }
}
