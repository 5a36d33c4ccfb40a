//! The EKF core both filters share (docs/design.md, "Filters"): named state blocks, covariance
//! propagation, gated sequential measurement updates in Joseph form, and divergence detection.
//! It knows nothing about vehicles, the bus or the clock: a filter hands it Φ, Q and each
//! measurement's innovation, H and R, and applies the returned error-state correction to its
//! own nominal state.

use crate::messages::*;
use nalgebra::{DMatrix, DVector};

/// A named slice of the error state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Block {
    pub name: &'static str,
    pub start: usize,
    pub dim: usize,
}

impl Block {
    pub const fn new(name: &'static str, start: usize, dim: usize) -> Self {
        Self { name, start, dim }
    }
    pub const fn end(&self) -> usize {
        self.start + self.dim
    }
    /// The block right after this one.
    pub const fn then(&self, name: &'static str, dim: usize) -> Block {
        Block::new(name, self.end(), dim)
    }
}

/// χ² gate per measurement dimension, at 1 − 1e-4: a healthy sensor at 100 Hz is rejected
/// about once per 100 s, a fault almost always.
pub const CHI2_GATE: [f64; 3] = [15.137, 18.421, 21.108];

/// One measurement, linearised at the current estimate.
pub struct Measurement {
    /// `topics::SensorRank` or `topics::AID_*`.
    pub source: u32,
    pub sample_seq: u64,
    pub t_valid_ns: u64,
    /// The measured values (for the record).
    pub observation: DVector<f64>,
    /// z − h(x̂).
    pub innovation: DVector<f64>,
    pub h: DMatrix<f64>,
    pub r: DMatrix<f64>,
}

/// The covariance is no longer a covariance: the filter must say so and reset.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("filter diverged: {0}")]
pub struct Divergence(pub String);

#[derive(Debug, Clone)]
pub struct Ekf {
    pub p: DMatrix<f64>,
    /// States the updates must not correct while set (Schmidt–Kalman *consider* states):
    /// their gain rows are zeroed, so their doubt still widens every other state's covariance
    /// but no measurement moves them; the Joseph form keeps P right for that gain.
    pub consider: Option<Block>,
}

fn padded(v: &DVector<f64>) -> [f64; 3] {
    let mut out = [f64::NAN; 3];
    for (o, x) in out.iter_mut().zip(v.iter()) {
        *o = *x;
    }
    out
}

impl Ekf {
    pub fn new(p0: DMatrix<f64>) -> Self {
        Self { p: p0, consider: None }
    }

    pub fn dim(&self) -> usize {
        self.p.nrows()
    }

    /// P ← Φ P Φᵀ + Q, kept exactly symmetric.
    pub fn propagate(&mut self, phi: &DMatrix<f64>, q: &DMatrix<f64>) {
        self.p = phi * &self.p * phi.transpose() + q;
        self.symmetrise();
    }

    fn symmetrise(&mut self) {
        let n = self.dim();
        for i in 0..n {
            for j in (i + 1)..n {
                let m = 0.5 * (self.p[(i, j)] + self.p[(j, i)]);
                self.p[(i, j)] = m;
                self.p[(j, i)] = m;
            }
        }
    }

    /// Gates and fuses one measurement. Returns the record to publish and, when fused, the
    /// error-state correction δx = K y that the filter applies to its nominal state.
    pub fn update(&mut self, m: &Measurement) -> (Innovation, Option<DVector<f64>>) {
        self.update_gated(m, true)
    }

    /// As `update`; with `gated` false a finite sample is fused whatever its test ratio (which
    /// is still computed and published) — for a measurement that is the model's only source
    /// of a manoeuvre, where a rejection would turn it into a coast.
    pub fn update_gated(&mut self, m: &Measurement, gated: bool) -> (Innovation, Option<DVector<f64>>) {
        let dim = m.innovation.len();
        let mut record = Innovation {
            t_valid_ns: m.t_valid_ns,
            sample_seq: m.sample_seq,
            observation: padded(&m.observation),
            innovation: padded(&m.innovation),
            innovation_var: [f64::NAN; 3],
            test_ratio: f64::NAN,
            source: m.source,
            dim: dim as u8,
            verdict: VERDICT_FUSED,
            ..Default::default()
        };
        let finite = |x: &DMatrix<f64>| x.iter().all(|v| v.is_finite());
        if !m.innovation.iter().all(|v| v.is_finite())
            || !m.observation.iter().all(|v| v.is_finite())
            || !finite(&m.h)
            || !finite(&m.r)
        {
            record.verdict = VERDICT_REJECTED_NOT_FINITE;
            return (record, None);
        }
        let ph_t = &self.p * m.h.transpose();
        let s = &m.h * &ph_t + &m.r;
        for i in 0..dim {
            record.innovation_var[i] = s[(i, i)];
        }
        let Some(chol) = s.clone().cholesky() else {
            record.verdict = VERDICT_REJECTED_BAD_VARIANCE;
            return (record, None);
        };
        let s_inv_y = chol.solve(&m.innovation);
        let nis = m.innovation.dot(&s_inv_y);
        record.test_ratio = nis / CHI2_GATE[dim.clamp(1, 3) - 1];
        if record.test_ratio.is_nan() || (gated && record.test_ratio > 1.0) {
            record.verdict = if record.test_ratio.is_finite() {
                VERDICT_REJECTED_GATE
            } else {
                VERDICT_REJECTED_NOT_FINITE
            };
            return (record, None);
        }
        // K = P Hᵀ S⁻¹; Joseph form keeps P symmetric positive definite under rounding.
        let mut k = chol.solve(&ph_t.transpose()).transpose();
        if let Some(b) = self.consider {
            k.rows_mut(b.start, b.dim).fill(0.0);
        }
        let dx = &k * &m.innovation;
        let i_kh = DMatrix::identity(self.dim(), self.dim()) - &k * &m.h;
        self.p = &i_kh * &self.p * i_kh.transpose() + &k * &m.r * k.transpose();
        self.symmetrise();
        (record, Some(dx))
    }

    /// NaN, infinity or a non-positive variance anywhere: the filter cannot go on.
    pub fn check(&self) -> Result<(), Divergence> {
        if let Some(v) = self.p.iter().find(|v| !v.is_finite()) {
            return Err(Divergence(format!("covariance holds {v}")));
        }
        for i in 0..self.dim() {
            if self.p[(i, i)] <= 0.0 {
                return Err(Divergence(format!("variance {i} is {}", self.p[(i, i)])));
            }
        }
        Ok(())
    }

    /// The block × block sub-matrix.
    pub fn block(&self, a: Block, b: Block) -> DMatrix<f64> {
        self.p.view((a.start, b.start), (a.dim, b.dim)).into_owned()
    }

    /// Upper triangle xx, xy, xz, yy, yz, zz of a 3-dimensional block (the contract's layout).
    pub fn upper_triangle(&self, b: Block) -> [f64; 6] {
        let p = |i: usize, j: usize| self.p[(b.start + i, b.start + j)];
        [p(0, 0), p(0, 1), p(0, 2), p(1, 1), p(1, 2), p(2, 2)]
    }

    pub fn diagonal<const N: usize>(&self, b: Block) -> [f64; N] {
        std::array::from_fn(|i| {
            if i < b.dim {
                self.p[(b.start + i, b.start + i)]
            } else {
                f64::NAN
            }
        })
    }
}

/// exp(A) by scaling and squaring: a Taylor series of order 8 on A / 2^s with ‖A / 2^s‖₁ ≤ ½
/// (truncation below 1e-8), squared s times — exact enough for a transition whose poles
/// times the step are far outside a series' radius.
pub fn expm(a: &DMatrix<f64>) -> DMatrix<f64> {
    let norm = (0..a.ncols()).map(|j| a.column(j).lp_norm(1)).fold(0.0, f64::max);
    let squarings = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as i32
    } else {
        0
    };
    let b = a / 2f64.powi(squarings);
    let n = a.nrows();
    // Horner: I + B (I + B/2 (I + B/3 (… (I + B/8)))).
    let mut e = DMatrix::identity(n, n);
    for k in (1..=8).rev() {
        e = DMatrix::identity(n, n) + &b * e / k as f64;
    }
    for _ in 0..squarings {
        e = &e * &e;
    }
    e
}

/// The record of a sample refused before any fusion (late, not finite, …).
pub fn refused(source: u32, t_valid_ns: u64, sample_seq: u64, verdict: u8) -> Innovation {
    Innovation {
        t_valid_ns,
        sample_seq,
        source,
        verdict,
        observation: [f64::NAN; 3],
        innovation: [f64::NAN; 3],
        innovation_var: [f64::NAN; 3],
        test_ratio: f64::NAN,
        ..Default::default()
    }
}

/// H for a measurement that observes `block` directly (identity there, zero elsewhere).
pub fn h_identity(n: usize, block: Block) -> DMatrix<f64> {
    let mut h = DMatrix::zeros(block.dim, n);
    for i in 0..block.dim {
        h[(i, block.start + i)] = 1.0;
    }
    h
}
