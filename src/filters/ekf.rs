//! The EKF core every filter shares (docs/design.md, "Filters"): named state blocks, covariance
//! propagation, gated measurement updates, and divergence detection, all on fixed-size
//! matrices so that a tick allocates nothing. It knows nothing about vehicles, the bus or the
//! clock: a filter hands it Φ, Q and each measurement's innovation, H and R, and applies the
//! returned error-state correction to its own nominal state.

use crate::messages::*;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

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

/// The largest measurement the core fuses at once (a 3-axis sensor).
pub const MAX_DIM: usize = 3;

/// One measurement of an error state of N, linearised at the current estimate. Every aid's
/// noise is uncorrelated across its axes, so R is its diagonal; rows and entries past `dim`
/// are unused.
#[derive(Debug, Clone, Copy)]
pub struct Measurement<const N: usize> {
    /// `topics::SensorRank` or `topics::AID_*`.
    pub source: u32,
    pub sample_seq: u64,
    pub t_valid_ns: u64,
    pub dim: usize,
    /// The measured values (for the record).
    pub observation: [f64; MAX_DIM],
    /// z − h(x̂).
    pub innovation: [f64; MAX_DIM],
    pub h: SMatrix<f64, MAX_DIM, N>,
    /// The diagonal of R.
    pub r: [f64; MAX_DIM],
}

impl<const N: usize> Measurement<N> {
    /// A measurement of `z.len()` axes (at most `MAX_DIM`) with innovation z − predicted, the
    /// same variance `r` on every axis and H zero, for the caller to fill in.
    pub fn new(source: u32, sample_seq: u64, t_valid_ns: u64, z: &[f64], predicted: &[f64], r: f64) -> Self {
        // An axis without a prediction keeps a NaN innovation: the core refuses it.
        let mut m = Self::with_innovation(source, sample_seq, t_valid_ns, z, &[f64::NAN; MAX_DIM], r);
        for (i, p) in predicted.iter().enumerate().take(m.dim) {
            m.innovation[i] = z[i] - p;
        }
        m
    }

    /// As `new`, with the innovation given (an angle wrapped, say).
    pub fn with_innovation(
        source: u32,
        sample_seq: u64,
        t_valid_ns: u64,
        z: &[f64],
        innovation: &[f64],
        r: f64,
    ) -> Self {
        let dim = z.len().min(MAX_DIM);
        let mut m = Self {
            source,
            sample_seq,
            t_valid_ns,
            dim,
            observation: [f64::NAN; MAX_DIM],
            innovation: [f64::NAN; MAX_DIM],
            h: SMatrix::zeros(),
            r: [f64::NAN; MAX_DIM],
        };
        for (i, &z) in z.iter().enumerate().take(dim) {
            m.observation[i] = z;
            m.r[i] = r;
        }
        for (i, &y) in innovation.iter().enumerate().take(dim) {
            m.innovation[i] = y;
        }
        m
    }

    /// H of `block` set to the identity on rows 0..block.dim (a state observed directly).
    pub fn observes(mut self, block: Block) -> Self {
        for i in 0..block.dim.min(self.dim) {
            self.h[(i, block.start + i)] = 1.0;
        }
        self
    }

    fn is_finite(&self) -> bool {
        let d = self.dim;
        self.innovation[..d]
            .iter()
            .chain(&self.observation[..d])
            .chain(&self.r[..d])
            .all(|v| v.is_finite())
            && (0..d).all(|i| self.h.row(i).iter().all(|v| v.is_finite()))
    }
}

/// The covariance is no longer a covariance: the filter must say so and reset.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("filter diverged: {0}")]
pub struct Divergence(pub String);

#[derive(Debug, Clone)]
pub struct Ekf<const N: usize> {
    p: SMatrix<f64, N, N>,
    /// States the updates must not correct while set (Schmidt–Kalman *consider* states):
    /// their gain rows are zeroed, so their doubt still widens every other state's covariance
    /// but no measurement moves them; the Joseph form keeps P right for that gain.
    pub consider: Option<Block>,
    /// Every entry of P was found finite since P last changed other than by an update. An
    /// update with a finite gain keeps a finite P finite, so after one full check only the
    /// diagonal needs watching until the next propagation.
    checked: bool,
}

impl<const N: usize> Ekf<N> {
    pub fn new(p0: SMatrix<f64, N, N>) -> Self {
        Self {
            p: p0,
            consider: None,
            checked: false,
        }
    }

    pub fn p(&self) -> &SMatrix<f64, N, N> {
        &self.p
    }

    /// P for a change other than an update (a released constraint, a restored snapshot).
    pub fn p_mut(&mut self) -> &mut SMatrix<f64, N, N> {
        self.checked = false;
        &mut self.p
    }

    /// P ← Φ P Φᵀ + Q, kept exactly symmetric. Φ's zeros are skipped (a transition is mostly
    /// identity and block-sparse) while every sum keeps the order of a dense product: its
    /// structure costs nothing to exploit, and no filter needs to describe it. (A skipped term
    /// is a finite zero, and a sum that starts at +0 is unchanged by one, to the bit.)
    pub fn propagate(&mut self, phi: &SMatrix<f64, N, N>, q: &SMatrix<f64, N, N>) {
        products(&mut self.p, phi, &nonzero_rows(phi));
        self.p += q;
        symmetrise(&mut self.p);
        self.checked = false;
    }

    /// `propagate` with a diagonal Q, given as its diagonal, and Φ's nonzeros as one mask of
    /// columns per row by a caller that knows them (`nonzero_rows`). The same bits as the dense
    /// Q (Φ P Φᵀ never holds −0, its sums starting at +0, so adding Q's zeros changes nothing)
    /// and as Φ's own nonzeros (a superset's extra terms are finite zeros added to such sums).
    pub fn propagate_structured(&mut self, phi: &SMatrix<f64, N, N>, rows: &[u64; N], q: &SVector<f64, N>) {
        row_products(&mut self.p, phi, rows);
        for (i, q) in q.iter().enumerate() {
            self.p[(i, i)] += q;
        }
        symmetrise(&mut self.p);
        self.checked = false;
    }

    /// Gates and fuses one measurement. Returns the record to publish and, when fused, the
    /// error-state correction δx that the filter applies to its nominal state.
    pub fn update(&mut self, m: &Measurement<N>) -> (Innovation, Option<SVector<f64, N>>) {
        self.update_gated(m, true)
    }

    /// As `update`; with `gated` false a finite sample is fused whatever its test ratio (which
    /// is still computed and published) — for a measurement that is the model's only source
    /// of a manoeuvre, where a rejection would turn it into a coast.
    ///
    /// The χ² gate is on the joint innovation of all axes; a measurement that passes is fused
    /// one axis at a time (R is diagonal, so that is the joint update in exact arithmetic),
    /// each a rank-one Joseph update. With consider states set the axes are fused together:
    /// a Schmidt–Kalman update taken axis by axis is not the joint one.
    pub fn update_gated(&mut self, m: &Measurement<N>, gated: bool) -> (Innovation, Option<SVector<f64, N>>) {
        let dim = m.dim;
        let mut record = Innovation {
            t_valid_ns: m.t_valid_ns,
            sample_seq: m.sample_seq,
            observation: m.observation,
            innovation: m.innovation,
            innovation_var: [f64::NAN; 3],
            test_ratio: f64::NAN,
            source: m.source,
            dim: dim as u8,
            verdict: VERDICT_FUSED,
            ..Default::default()
        };
        if dim == 0 || dim > MAX_DIM || !m.is_finite() {
            record.verdict = VERDICT_REJECTED_NOT_FINITE;
            return (record, None);
        }
        if dim == 1 && self.consider.is_none() {
            return self.update_scalar(m, gated, record);
        }
        // P Hᵀ and S = H P Hᵀ + R, padded to 3 axes with zero columns and a unit diagonal
        // (the padding leaves the used block's Cholesky factor and the NIS unchanged).
        let mut ph = SMatrix::<f64, N, MAX_DIM>::zeros();
        let mut s = Matrix3::identity();
        for a in 0..dim {
            ph.set_column(a, &self.times(&m.h.row(a).transpose()));
        }
        for a in 0..dim {
            for b in 0..dim {
                s[(a, b)] = m.h.row(a).dot(&ph.column(b).transpose());
            }
            s[(a, a)] += m.r[a];
            record.innovation_var[a] = s[(a, a)];
        }
        let y = Vector3::from_fn(|a, _| if a < dim { m.innovation[a] } else { 0.0 });
        let Some(chol) = s.cholesky() else {
            record.verdict = VERDICT_REJECTED_BAD_VARIANCE;
            return (record, None);
        };
        let nis = y.dot(&chol.solve(&y));
        if !passes(&mut record, nis, gated) {
            return (record, None);
        }
        let dx = match self.consider {
            None => self.sequential(m, &ph.column(0).into_owned()),
            Some(consider) => {
                // K = P Hᵀ S⁻¹ with the consider rows zeroed.
                let mut k = chol.solve(&ph.transpose()).transpose();
                k.rows_mut(consider.start, consider.dim).fill(0.0);
                self.joseph(&k, &ph, &s);
                k * y
            }
        };
        (record, Some(dx))
    }

    /// `update_gated` for one axis without consider states: the padded 3×3 Cholesky's
    /// arithmetic on S alone, the same bits. Its factor is diag(√S, 1, 1) and its solve of
    /// (y, 0, 0) gives ((y / √S) / √S, +0, +0); the padding's zeros add +0 to a NIS that is
    /// y² ≥ +0, unless y / √S overflowed, when they multiplied an infinity into a NaN.
    fn update_scalar(
        &mut self,
        m: &Measurement<N>,
        gated: bool,
        mut record: Innovation,
    ) -> (Innovation, Option<SVector<f64, N>>) {
        let ph = self.times(&m.h.row(0).transpose());
        let s = m.h.row(0).dot(&ph.transpose()) + m.r[0];
        record.innovation_var[0] = s;
        // The Cholesky's test of its pivot: neither zero nor below zero nor NaN.
        if s.is_nan() || s <= 0.0 {
            record.verdict = VERDICT_REJECTED_BAD_VARIANCE;
            return (record, None);
        }
        let (y, d) = (m.innovation[0], s.sqrt());
        let c = y / d;
        let nis = if c.is_finite() { y * (c / d) } else { c * 0.0 };
        if !passes(&mut record, nis, gated) {
            return (record, None);
        }
        (record, Some(self.sequential(m, &ph)))
    }

    /// The axes of `m` one after another, each against the innovation the previous ones left;
    /// `ph0` is P Hᵀ of the first axis, which the gate computed on this P.
    fn sequential(&mut self, m: &Measurement<N>, ph0: &SVector<f64, N>) -> SVector<f64, N> {
        let mut dx = SVector::<f64, N>::zeros();
        for a in 0..m.dim {
            let h = m.h.row(a).transpose();
            let ph = if a == 0 { *ph0 } else { self.times(&h) };
            let s = h.dot(&ph) + m.r[a];
            let k = ph / s;
            let y = m.innovation[a] - h.dot(&dx);
            dx.axpy(y, &k, 1.0);
            self.joseph_scalar(&k, &ph, s);
        }
        dx
    }

    /// P v for a sparse v (an H row): only its nonzero entries' columns of P are summed.
    fn times(&self, v: &SVector<f64, N>) -> SVector<f64, N> {
        // On the arrays: nalgebra's iterator over v cost more than the products.
        let mut acc = [0.0; N];
        for (&c, column) in v.as_slice().iter().zip(&self.p.data.0) {
            if c != 0.0 {
                for (o, x) in acc.iter_mut().zip(column) {
                    *o += x * c;
                }
            }
        }
        SVector::from(acc)
    }

    /// `joseph` for one axis: P ← P + k (s k − P h)ᵀ − (P h) kᵀ on the upper triangle,
    /// mirrored.
    fn joseph_scalar(&mut self, k: &SVector<f64, N>, ph: &SVector<f64, N>, s: f64) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU was just found to have AVX2.
            return unsafe { rank_one_joseph_avx2(&mut self.p, &k.data.0[0], &ph.data.0[0], s) };
        }
        rank_one_joseph(&mut self.p, &k.data.0[0], &ph.data.0[0], s);
    }

    /// P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ = P − K (P Hᵀ)ᵀ − P Hᵀ Kᵀ + K S Kᵀ, valid for any
    /// gain, computed on the upper triangle and mirrored so that P stays exactly symmetric.
    /// `k` and `ph` have as many columns as `s` is used; the rest are zero.
    fn joseph<const C: usize>(&mut self, k: &SMatrix<f64, N, C>, ph: &SMatrix<f64, N, C>, s: &Matrix3<f64>) {
        let ks = SMatrix::<f64, N, C>::from_fn(|i, a| (0..C).map(|b| k[(i, b)] * s[(b, a)]).sum());
        // Column j's upper part at once, each entry's terms in the order a = 0, 1, …: the
        // columns of K S, K and P Hᵀ are contiguous, so the entries are vectorised. The
        // upper triangle is read only before it is written, so it is mirrored after.
        let (ks_s, k_s, ph_s) = (ks.as_slice(), k.as_slice(), ph.as_slice());
        for j in 0..N {
            let mut d = [0.0; N];
            for a in 0..C {
                let (kj, phj) = (k[(j, a)], ph[(j, a)]);
                let col = a * N..a * N + j + 1;
                for (((d, ks), ki), phi) in d[..=j]
                    .iter_mut()
                    .zip(&ks_s[col.clone()])
                    .zip(&k_s[col.clone()])
                    .zip(&ph_s[col])
                {
                    *d += ks * kj - ki * phj - phi * kj;
                }
            }
            for (p, d) in self.p.as_mut_slice()[j * N..j * N + j + 1].iter_mut().zip(&d) {
                *p += d;
            }
        }
        for j in 0..N {
            for i in 0..j {
                self.p[(j, i)] = self.p[(i, j)];
            }
        }
    }

    /// NaN, infinity or a non-positive variance anywhere: the filter cannot go on.
    pub fn check(&mut self) -> Result<(), Divergence> {
        if !self.checked {
            if !all_finite(&self.p) {
                let v = self.p.iter().copied().find(|v| !v.is_finite()).unwrap_or(f64::NAN);
                return Err(Divergence(format!("covariance holds {v}")));
            }
            self.checked = true;
        }
        // On the bits, without an early exit, so that the loop has no branch: 0 < v < ∞ is
        // exactly 1 ≤ bits(v) < bits(∞), unsigned (a negative, −0 and NaN lie above, and +0
        // less one wraps to the top); the variance is looked for only when there is one.
        let p = self.p.as_slice();
        let mut bad = false;
        for i in 0..N {
            bad |= p[i * (N + 1)].to_bits().wrapping_sub(1) >= f64::INFINITY.to_bits() - 1;
        }
        if bad {
            if let Some((i, v)) = (0..N)
                .map(|i| (i, p[i * (N + 1)]))
                .find(|(_, v)| !(*v > 0.0 && *v < f64::INFINITY))
            {
                return Err(Divergence(format!("variance {i} is {v}")));
            }
        }
        Ok(())
    }

    /// The 3 × 3 sub-matrix at the start of two 3-dimensional blocks.
    pub fn block3(&self, a: Block, b: Block) -> Matrix3<f64> {
        self.p.fixed_view::<3, 3>(a.start, b.start).into_owned()
    }

    /// Upper triangle xx, xy, xz, yy, yz, zz of a 3-dimensional block (the contract's layout).
    pub fn upper_triangle(&self, b: Block) -> [f64; 6] {
        let p = |i: usize, j: usize| self.p[(b.start + i, b.start + j)];
        [p(0, 0), p(0, 1), p(0, 2), p(1, 1), p(1, 2), p(2, 2)]
    }

    pub fn diagonal<const D: usize>(&self, b: Block) -> [f64; D] {
        std::array::from_fn(|i| {
            if i < b.dim {
                self.p[(b.start + i, b.start + i)]
            } else {
                f64::NAN
            }
        })
    }

    /// Var of one state.
    pub fn var(&self, i: usize) -> f64 {
        self.p[(i, i)]
    }

    /// Covariance of J δx for a 3 × N Jacobian: J P Jᵀ over J's nonzero columns only (a
    /// Jacobian reads a few blocks), each sum in the order of the dense product.
    pub fn covariance_of(&self, j: &SMatrix<f64, 3, N>) -> Matrix3<f64> {
        // On plain arrays, over the span of J's nonzero columns (a Jacobian reads one or two
        // neighbouring blocks): nalgebra's 3-vector views and an index per term cost more than
        // the few products they hold. Each product and sum is the one its vector operation
        // computed; a zero of J or of P in the span adds a finite zero to a sum that started
        // at +0, which changes no bit.
        let (js, p) = (j.as_slice(), self.p.as_slice());
        let nonzero = |k: &usize| js[3 * k..3 * k + 3].iter().any(|v| *v != 0.0);
        let (Some(lo), Some(hi)) = ((0..N).find(nonzero), (0..N).rev().find(nonzero)) else {
            return Matrix3::zeros();
        };
        let span = &js[3 * lo..3 * (hi + 1)];
        // (J P) over the span: column c of J P sums J's columns l by P[l, c].
        let mut jp = [[0.0; 3]; N];
        for (slot, p_c) in jp.iter_mut().zip(p.chunks_exact(N).skip(lo)).take(hi + 1 - lo) {
            for (j, &p) in span.chunks_exact(3).zip(&p_c[lo..=hi]) {
                for (s, j) in slot.iter_mut().zip(j) {
                    *s += j * p;
                }
            }
        }
        let mut cov = Matrix3::zeros();
        for b in 0..3 {
            let mut column = [0.0; 3];
            for (col, j) in jp.iter().zip(span.chunks_exact(3)) {
                let f = j[b];
                for (r, c) in column.iter_mut().zip(col) {
                    *r += c * f;
                }
            }
            cov.set_column(b, &Vector3::from(column));
        }
        cov
    }
}

/// `Ekf::joseph_scalar` on P.
#[inline(always)]
fn rank_one_joseph<const N: usize>(p: &mut SMatrix<f64, N, N>, k: &[f64; N], ph: &[f64; N], s: f64) {
    for (j, col) in p.as_mut_slice().chunks_exact_mut(N).enumerate() {
        let (a, b) = (s * k[j] - ph[j], k[j]);
        // Rows 0..=j in whole lanes of 4, so that the loop is vectorised without a remainder
        // (but at the matrix's end): the rows under the diagonal that this takes too are
        // overwritten by the mirror.
        let end = ((j / 4 + 1) * 4).min(N);
        let (col, k, ph) = (&mut col[..end], &k[..end], &ph[..end]);
        let mut lanes = col.chunks_exact_mut(4);
        let (mut k4, mut ph4) = (k.chunks_exact(4), ph.chunks_exact(4));
        for ((p, ki), phi) in (&mut lanes).zip(&mut k4).zip(&mut ph4) {
            for ((p, ki), phi) in p.iter_mut().zip(ki).zip(phi) {
                *p += ki * a - phi * b;
            }
        }
        for ((p, ki), phi) in lanes
            .into_remainder()
            .iter_mut()
            .zip(k4.remainder())
            .zip(ph4.remainder())
        {
            *p += ki * a - phi * b;
        }
    }
    for j in 0..N {
        for i in 0..j {
            p[(j, i)] = p[(i, j)];
        }
    }
}

/// `rank_one_joseph` compiled for AVX2, the same bits (`transition_products_avx2`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn rank_one_joseph_avx2<const N: usize>(p: &mut SMatrix<f64, N, N>, k: &[f64; N], ph: &[f64; N], s: f64) {
    rank_one_joseph(p, k, ph, s)
}

/// The χ² gate: sets the record's test ratio from the NIS of its `dim` axes and, on a
/// rejection, its verdict. `gated` false passes any ratio but NaN.
fn passes(record: &mut Innovation, nis: f64, gated: bool) -> bool {
    record.test_ratio = nis / CHI2_GATE[usize::from(record.dim) - 1];
    if record.test_ratio.is_nan() || (gated && record.test_ratio > 1.0) {
        record.verdict = if record.test_ratio.is_finite() {
            VERDICT_REJECTED_GATE
        } else {
            VERDICT_REJECTED_NOT_FINITE
        };
        return false;
    }
    true
}

/// Φ's nonzeros row by row, as a mask of their columns: the only terms of both products of
/// `transition_products`. Built from Φ's contiguous columns without a branch, so that finding
/// them costs a few instructions per column rather than a test and a store per entry.
pub fn nonzero_rows<const N: usize>(phi: &SMatrix<f64, N, N>) -> [u64; N] {
    const { assert!(N <= 64, "a row's nonzeros are a mask of 64 bits") };
    let mut rows = [0u64; N];
    for (k, column) in phi.as_slice().chunks_exact(N).enumerate() {
        for (mask, f) in rows.iter_mut().zip(column) {
            *mask |= u64::from(*f != 0.0) << k;
        }
    }
    rows
}

/// P ← Φ P Φᵀ (`transition_products`), compiled for AVX2 where the CPU has it.
fn products<const N: usize>(p: &mut SMatrix<f64, N, N>, phi: &SMatrix<f64, N, N>, rows: &[u64; N]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU was just found to have AVX2.
        return unsafe { transition_products_avx2(p, phi, rows) };
    }
    transition_products(p, phi, rows)
}

/// P ← Φ P Φᵀ for `Ekf::propagate`, P exactly symmetric, over the terms in `rows`.
#[inline(always)]
fn transition_products<const N: usize>(p: &mut SMatrix<f64, N, N>, phi: &SMatrix<f64, N, N>, rows: &[u64; N]) {
    // Row i of T = Φ P sums P's rows k, which are its columns (P is exactly symmetric):
    // contiguous, so it is built as U = Tᵀ, column i, and turned. (Stored straight into T's
    // row, the sum is split into scalars for the scattered stores and repacked every term.)
    let mut u = SMatrix::<f64, N, N>::zeros();
    for (i, (&row, column)) in rows.iter().zip(u.as_mut_slice().chunks_exact_mut(N)).enumerate() {
        column.copy_from_slice(&weighted_columns(p, phi, i, row));
    }
    let t = u.transpose();
    // Φ P Φᵀ = T Φᵀ: column j sums T's columns k weighted by Φ's row j, where nonzero.
    for (j, (&row, column)) in rows.iter().zip(p.as_mut_slice().chunks_exact_mut(N)).enumerate() {
        column.copy_from_slice(&weighted_columns(&t, phi, j, row));
    }
}

/// Σ_k Φ[i, k] · m's column k over the columns k in `row`, Φ's row i's mask, k ascending: a
/// column of either product of `transition_products`. Summed in a local that stays in
/// registers (as in `mul`); f·x and x·f are the same bits. On the arrays of columns, so that
/// one test of k (a mask's bits lie below N) bounds both reads.
#[inline(always)]
fn weighted_columns<const N: usize>(m: &SMatrix<f64, N, N>, phi: &SMatrix<f64, N, N>, i: usize, row: u64) -> [f64; N] {
    let (m_c, phi_c) = (&m.data.0, &phi.data.0);
    let mut acc = [0.0; N];
    let mut rest = row;
    while rest != 0 {
        let k = rest.trailing_zeros() as usize;
        rest &= rest - 1;
        let (Some(column), Some(phi_k)) = (m_c.get(k), phi_c.get(k)) else {
            break;
        };
        let f = phi_k[i];
        for (o, x) in acc.iter_mut().zip(column) {
            *o += f * x;
        }
    }
    acc
}

/// `transition_products` compiled for AVX2 (4 lanes where the baseline has 2). Without FMA
/// the lanes do the baseline's multiplications and additions in its order: the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn transition_products_avx2<const N: usize>(
    p: &mut SMatrix<f64, N, N>,
    phi: &SMatrix<f64, N, N>,
    rows: &[u64; N],
) {
    transition_products(p, phi, rows)
}

/// P ← Φ P Φᵀ for `Ekf::propagate_structured`, compiled for AVX2 where the CPU has it.
fn row_products<const N: usize>(p: &mut SMatrix<f64, N, N>, phi: &SMatrix<f64, N, N>, rows: &[u64; N]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU was just found to have AVX2.
        return unsafe { row_transition_products_avx2(p, phi, rows) };
    }
    row_transition_products(p, phi, rows)
}

/// `transition_products` with each row of T = Φ P stored into T as it is summed, without U
/// and its transpose: for the strapdown's 16 states the scattered stores cost less than
/// turning U (for the FSVD's 23 the sum was split into scalars, which cost more).
#[inline(always)]
fn row_transition_products<const N: usize>(p: &mut SMatrix<f64, N, N>, phi: &SMatrix<f64, N, N>, rows: &[u64; N]) {
    let mut t = SMatrix::<f64, N, N>::zeros();
    for (i, &row) in rows.iter().enumerate() {
        let acc = weighted_columns(p, phi, i, row);
        for (column, v) in t.data.0.iter_mut().zip(acc) {
            column[i] = v;
        }
    }
    for (j, (&row, column)) in rows.iter().zip(p.data.0.iter_mut()).enumerate() {
        *column = weighted_columns(&t, phi, j, row);
    }
}

/// `row_transition_products` compiled for AVX2, the same bits (`transition_products_avx2`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn row_transition_products_avx2<const N: usize>(
    p: &mut SMatrix<f64, N, N>,
    phi: &SMatrix<f64, N, N>,
    rows: &[u64; N],
) {
    row_transition_products(p, phi, rows)
}

/// Makes `p` exactly symmetric: each pair of entries becomes their mean.
fn symmetrise<const N: usize>(p: &mut SMatrix<f64, N, N>) {
    for i in 0..N {
        for j in (i + 1)..N {
            let m = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
}

/// Whether every entry of `m` is finite: 0·x is ±0 for a finite x and NaN otherwise, and
/// their sums, kept in lanes, are vectorised where a test per entry is not.
fn all_finite<const N: usize>(m: &SMatrix<f64, N, N>) -> bool {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU was just found to have AVX2.
        return unsafe { all_finite_avx2(m) };
    }
    finite_lanes(m)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn all_finite_avx2<const N: usize>(m: &SMatrix<f64, N, N>) -> bool {
    finite_lanes(m)
}

#[inline(always)]
fn finite_lanes<const N: usize>(m: &SMatrix<f64, N, N>) -> bool {
    let mut lanes = [0.0; 8];
    let chunks = m.as_slice().chunks_exact(8);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (l, x) in lanes.iter_mut().zip(chunk) {
            *l += x * 0.0;
        }
    }
    for x in rest {
        lanes[0] += x * 0.0;
    }
    lanes.iter().all(|l| *l == 0.0)
}

/// exp(A) by balancing, scaling and squaring: A is balanced first (`balance`), then a Taylor
/// series of order 8 on A / 2^s with ‖A / 2^s‖₁ ≤ ½ (truncation below 1e-8) is squared s
/// times — exact enough for a transition whose poles times the step are far outside a
/// series' radius.
pub fn expm<const M: usize>(a: &SMatrix<f64, M, M>) -> SMatrix<f64, M, M> {
    expm_with_constants::<M, M>(a)
}

/// `expm` of a transition whose rows from Q on are zero: states that are constants, such as
/// estimated parameters. exp(A) is then [[e^A₁₁, Γ], [0, I]] and every power and product on
/// the way keeps the zero block, so only the first Q rows are summed in full. The same bits
/// as `expm` (and `expm` itself where a row from Q on is not zero).
pub fn expm_with_constants<const M: usize, const Q: usize>(a: &SMatrix<f64, M, M>) -> SMatrix<f64, M, M> {
    const { assert!(Q <= M) };
    if (Q..M).any(|i| a.row(i).iter().any(|x| *x != 0.0)) {
        return expm(a);
    }
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU was just found to have AVX2.
        return unsafe { expm_avx2::<M, Q>(a) };
    }
    expm_scaled::<M, Q>(a)
}

/// `expm` compiled for AVX2, the same bits (`transition_products_avx2`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn expm_avx2<const M: usize, const Q: usize>(a: &SMatrix<f64, M, M>) -> SMatrix<f64, M, M> {
    expm_scaled::<M, Q>(a)
}

#[inline(always)]
fn expm_scaled<const M: usize, const Q: usize>(a: &SMatrix<f64, M, M>) -> SMatrix<f64, M, M> {
    // An infinite entry would never let the balancing's halving settle nor the squarings end:
    // a transition that is not finite is reported as such, by the covariance check, at once.
    if !finite_lanes(a) {
        return SMatrix::from_element(f64::NAN);
    }
    let (d, balanced) = balance::<M, Q>(a);
    let mut e = expm_balanced::<M, Q>(&balanced);
    // D's entries are powers of two: their reciprocals and ratios are exact, and a product by
    // one is the quotient.
    for j in 0..M {
        let inv = 1.0 / d[j];
        for i in 0..M {
            e[(i, j)] *= d[i] * inv;
        }
    }
    e
}

/// D and D⁻¹ A D for a diagonal D of powers of two that gives each state's row and column
/// like norms (Osborne's balancing, as LAPACK's gebal does it), so exp(A) = D exp(D⁻¹ A D) D⁻¹
/// exactly. A transition mixes units — a tilt's radians against a rate's rad/s, m/s against a
/// rotor's rad/s — and its norm, which sets the squarings, is then far above its spectral
/// radius: the FSVD's standing vehicle's ‖F h‖₁ is 131 for poles |λ| h ≈ 0.5. A's rows from Q
/// on are zero (`expm_with_constants`): those states are never scaled (their row's sum is 0),
/// and their rows add only zeros to the other states' column sums, so neither is summed.
#[inline(always)]
fn balance<const M: usize, const Q: usize>(a: &SMatrix<f64, M, M>) -> ([f64; M], SMatrix<f64, M, M>) {
    let mut d = [1.0; M];
    let mut b = *a;
    // Bᵀ alongside B, so that a column's and a row's magnitudes are both contiguous.
    let mut bt = a.transpose();
    for _sweep in 0..8 {
        let mut changed = false;
        // A scaling changes later states' sums: after one, each state's are summed on its own,
        // in the same order.
        let (cs, rs) = state_sums::<M, Q>(&b, &bt);
        for i in 0..Q {
            let (c, r) = if changed {
                // B's column i and Bᵀ's (B's row i).
                let (col, row) = (&b.as_slice()[i * M..(i + 1) * M], &bt.as_slice()[i * M..(i + 1) * M]);
                let (mut c, mut r) = (0.0, 0.0);
                for (k, (x, y)) in col[..Q].iter().zip(&row[..Q]).enumerate() {
                    let off = k != i;
                    c += if off { x.abs() } else { 0.0 };
                    r += if off { y.abs() } else { 0.0 };
                }
                for y in &row[Q..] {
                    r += y.abs();
                }
                (c, r)
            } else {
                (cs[i], rs[i])
            };
            if c == 0.0 || r == 0.0 {
                continue;
            }
            // Scaling state i by f multiplies its column by f and divides its row by f.
            let (mut f, mut cf, mut rf) = (1.0, c, r);
            while cf < rf / 2.0 {
                f *= 2.0;
                cf *= 2.0;
                rf /= 2.0;
            }
            while cf >= rf * 2.0 {
                f /= 2.0;
                cf /= 2.0;
                rf *= 2.0;
            }
            if cf + rf < 0.95 * (c + r) {
                changed = true;
                d[i] *= f;
                // f is a power of two: dividing by it is multiplying by its exact reciprocal.
                let inv = 1.0 / f;
                scale_state::<M, Q>(&mut b, &mut bt, i, f, inv);
            }
        }
        if !changed {
            break;
        }
    }
    (d, b)
}

/// Every state's off-diagonal column and row sums of B (Bᵀ its transpose) at once, each
/// summed over k in ascending order as a state's own sums are (the diagonal adds +0, which
/// leaves a sum of magnitudes unchanged to the bit): they are vectorised across the states,
/// where one state's sum is a chain of dependent additions.
#[inline(always)]
fn state_sums<const M: usize, const Q: usize>(b: &SMatrix<f64, M, M>, bt: &SMatrix<f64, M, M>) -> ([f64; Q], [f64; Q]) {
    let (mut c, mut r) = ([0.0; Q], [0.0; Q]);
    for k in 0..Q {
        let (col, row) = (&bt.as_slice()[k * M..k * M + Q], &b.as_slice()[k * M..k * M + Q]);
        for (i, ((c, r), (x, y))) in c.iter_mut().zip(r.iter_mut()).zip(col.iter().zip(row)).enumerate() {
            let off = i != k;
            *c += if off { x.abs() } else { 0.0 };
            *r += if off { y.abs() } else { 0.0 };
        }
    }
    for k in Q..M {
        for (r, y) in r.iter_mut().zip(&b.as_slice()[k * M..k * M + Q]) {
            *r += y.abs();
        }
    }
    (c, r)
}

/// State i's column of B times f and its row times inv (the diagonal times both, in that
/// order), Bᵀ kept its transpose: each on the contiguous copy, B's column and Bᵀ's (B's row),
/// then copied across to the strided one. Rows from Q on are zero and stay so.
#[inline(always)]
fn scale_state<const M: usize, const Q: usize>(
    b: &mut SMatrix<f64, M, M>,
    bt: &mut SMatrix<f64, M, M>,
    i: usize,
    f: f64,
    inv: f64,
) {
    let diagonal = b[(i, i)] * f * inv;
    for x in &mut b.as_mut_slice()[i * M..i * M + Q] {
        *x *= f;
    }
    for x in &mut bt.as_mut_slice()[i * M..(i + 1) * M] {
        *x *= inv;
    }
    b[(i, i)] = diagonal;
    bt[(i, i)] = diagonal;
    for k in 0..M {
        b[(i, k)] = bt[(k, i)];
    }
    for k in 0..Q {
        bt[(i, k)] = b[(k, i)];
    }
}

/// The exponential of a balanced A whose rows from Q on are zero (`expm_with_constants`);
/// balancing keeps them zero, as it scales a zero row by a power of two.
#[inline(always)]
fn expm_balanced<const M: usize, const Q: usize>(a: &SMatrix<f64, M, M>) -> SMatrix<f64, M, M> {
    let norm = (0..M).map(|j| a.column(j).lp_norm(1)).fold(0.0, f64::max);
    let squarings = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as i32
    } else {
        0
    };
    // A power of two's reciprocal is exact: the product is the quotient.
    let b = a * 2f64.powi(-squarings);
    // The lowest order whose truncation bound ‖B‖^(k+1)/(k+1)! is within that of order 8 at
    // ‖B‖ = ½: a short step's transition needs fewer terms.
    let scaled = norm / 2f64.powi(squarings);
    let bound = 0.5f64.powi(9) / 362_880.0;
    let mut order = 1;
    let mut term = scaled * scaled / 2.0;
    while order < 8 && term > bound {
        order += 1;
        term *= scaled / (order + 1) as f64;
    }
    let mut e = if order <= 5 {
        // Horner: I + B (I + B/2 (I + B/3 (… (I + B/k)))), k − 1 products.
        let id = SMatrix::<f64, M, M>::identity();
        let mut e = id + b / order as f64;
        for k in (1..order).rev() {
            e = id + mul_constants::<M, Q>(&b, &e) / k as f64;
        }
        e
    } else {
        // Paterson–Stockmeyer: Σ_{i<4} Bⁱ/i! + B⁴ Σ_{i≥4} B^(i−4)/i!, four products.
        let b2 = mul_constants::<M, Q>(&b, &b);
        let b3 = mul_constants::<M, Q>(&b2, &b);
        let b4 = mul_constants::<M, Q>(&b2, &b2);
        let c = |i: usize| {
            if i <= order {
                1.0 / (1..=i).map(|j| j as f64).product::<f64>()
            } else {
                0.0
            }
        };
        // Entry by entry in one pass, in the order of the expressions
        // I + B + B²c₂ + B³c₃ and I c₄ + B c₅ + B² c₆ + B³ c₇ + B⁴ c₈ (no temporaries).
        // Written over B² and B³, each entry after it is read, column by column.
        let (c2, c3, c4, c5, c6, c7, c8) = (c(2), c(3), c(4), c(5), c(6), c(7), c(8));
        let (mut low, mut high) = (b2, b3);
        for (j, (((l, h), x1), x4)) in low
            .as_mut_slice()
            .chunks_exact_mut(M)
            .zip(high.as_mut_slice().chunks_exact_mut(M))
            .zip(b.as_slice().chunks_exact(M))
            .zip(b4.as_slice().chunks_exact(M))
            .enumerate()
        {
            for (i, (((l, h), &x1), &x4)) in l.iter_mut().zip(h.iter_mut()).zip(x1).zip(x4).enumerate() {
                // I's entry.
                let one = if i == j { 1.0 } else { 0.0 };
                let (x2, x3) = (*l, *h);
                *l = one + x1 + x2 * c2 + x3 * c3;
                *h = one * c4 + x1 * c5 + x2 * c6 + x3 * c7 + x4 * c8;
            }
        }
        for (l, e) in low
            .as_mut_slice()
            .iter_mut()
            .zip(mul_constants::<M, Q>(&b4, &high).as_slice())
        {
            *l += e;
        }
        low
    };
    for _ in 0..squarings {
        e = mul_constants::<M, Q>(&e, &e);
    }
    e
}

/// A B of two M × M matrices whose rows from Q on are zero left of column Q (`expm`'s powers,
/// its polynomials and their squares): the product's are too, its corner from (Q, Q) is the
/// corners' product, and its first Q rows are summed as `mul_columns` sums them, B's zeros
/// skipped. Every sum has the order of the full product's (the terms it leaves out are
/// finite zeros, which leave a sum that starts at +0 unchanged to the bit).
#[inline(always)]
fn mul_constants<const M: usize, const Q: usize>(a: &SMatrix<f64, M, M>, b: &SMatrix<f64, M, M>) -> SMatrix<f64, M, M> {
    // Every entry is written below. Zeroed first, a matrix of more than 2 kB is a call to
    // memset, which fills it a byte a step (`rep stosb`); any other value is a few vector
    // stores, and NaN would show an entry left out.
    let mut out = SMatrix::<f64, M, M>::from_element(f64::NAN);
    let a = a.as_slice();
    for (j, column) in out.as_mut_slice().chunks_exact_mut(M).enumerate() {
        let mut acc = [0.0; Q];
        for k in 0..M {
            let c = b[(k, j)];
            if c == 0.0 {
                continue;
            }
            for (o, x) in acc.iter_mut().zip(&a[k * M..k * M + Q]) {
                *o += x * c;
            }
        }
        column[..Q].copy_from_slice(&acc);
        for (i, out) in column.iter_mut().enumerate().skip(Q) {
            let mut s = 0.0;
            if j >= Q {
                for k in Q..M {
                    let c = b[(k, j)];
                    if c != 0.0 {
                        s += a[k * M + i] * c;
                    }
                }
            }
            *out = s;
        }
    }
    out
}

/// A B for fixed sizes, column by column on contiguous slices so that the inner loop is
/// vectorised (nalgebra's static product runs a strided kernel); the sums keep its order.
/// B's zeros are skipped: a transition's powers are sparse, and a finite 0·x adds nothing.
pub fn mul<const R: usize, const K: usize, const C: usize>(
    a: &SMatrix<f64, R, K>,
    b: &SMatrix<f64, K, C>,
) -> SMatrix<f64, R, C> {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU was just found to have AVX2.
        return unsafe { mul_avx2(a, b) };
    }
    mul_columns(a, b)
}

/// `mul` compiled for AVX2, the same bits (`transition_products_avx2`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn mul_avx2<const R: usize, const K: usize, const C: usize>(
    a: &SMatrix<f64, R, K>,
    b: &SMatrix<f64, K, C>,
) -> SMatrix<f64, R, C> {
    mul_columns(a, b)
}

#[inline(always)]
fn mul_columns<const R: usize, const K: usize, const C: usize>(
    a: &SMatrix<f64, R, K>,
    b: &SMatrix<f64, K, C>,
) -> SMatrix<f64, R, C> {
    let mut out = SMatrix::<f64, R, C>::zeros();
    let a = a.as_slice();
    for j in 0..C {
        // The column is summed in a local of fixed size, which stays in registers: an
        // accumulation into the matrix is loaded and stored again for every term.
        let mut acc = [0.0; R];
        for k in 0..K {
            let c = b[(k, j)];
            if c == 0.0 {
                continue;
            }
            for (o, x) in acc.iter_mut().zip(&a[k * R..(k + 1) * R]) {
                *o += x * c;
            }
        }
        out.as_mut_slice()[j * R..(j + 1) * R].copy_from_slice(&acc);
    }
    out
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

#[cfg(test)]
mod tests {
    use super::*;

    use nalgebra::Matrix2;

    /// Repeatable uniform numbers in [−0.5, 0.5) from `seed` (a 64-bit LCG's top 53 bits).
    fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        }
    }

    /// The covariance check's finiteness lanes see a non-finite entry wherever it stands, off
    /// the diagonal and in the remainder after the last full lane of 8 (6² = 4 · 8 + 4, whose
    /// remainder holds three off-diagonal entries), and let the largest finite values pass.
    #[test]
    fn a_non_finite_covariance_entry_is_found_anywhere() {
        non_finite_entries_are_found::<6>();
        non_finite_entries_are_found::<23>();
    }

    fn non_finite_entries_are_found<const N: usize>() {
        let mut ekf = Ekf::new(SMatrix::<f64, N, N>::identity());
        assert!(ekf.check().is_ok());
        for (i, j) in (0..N).flat_map(|i| (0..N).map(move |j| (i, j))) {
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                ekf.p_mut()[(i, j)] = bad;
                assert!(ekf.check().is_err(), "N = {N}: {bad} at ({i}, {j}) not reported");
            }
            ekf.p_mut()[(i, j)] = if i == j { f64::MAX } else { -f64::MAX };
            assert!(ekf.check().is_ok(), "N = {N}: a finite entry at ({i}, {j}) reported");
            ekf.p_mut()[(i, j)] = if i == j { 1.0 } else { 0.0 };
        }
    }

    #[test]
    fn the_exponential_of_a_non_finite_matrix_is_not_finite_and_returns() {
        for bad in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
            let mut a = SMatrix::<f64, 4, 4>::identity();
            a[(1, 2)] = bad;
            assert!(expm(&a).iter().all(|x| x.is_nan()), "{bad}");
        }
    }

    /// With constants' rows (zero from Q on), the exponential that multiplies only the first Q
    /// rows gives `expm`'s bits, its Horner and Paterson–Stockmeyer orders and with or without
    /// squarings, and exactly [0, I] in those rows.
    #[test]
    fn the_exponential_with_constants_is_expm_to_the_bit() {
        let mut next = uniform(19);
        for scale in [1e-4, 0.02, 0.3, 1.0, 4.0] {
            for _ in 0..8 {
                let mut a = SMatrix::<f64, 19, 19>::from_fn(|i, _| if i < 16 { next() * scale } else { 0.0 });
                // Unbalanced units, as a transition's: some rows and columns far larger.
                for k in [2, 9, 17] {
                    a.column_mut(k).scale_mut(64.0);
                }
                let (want, got) = (expm(&a), expm_with_constants::<19, 16>(&a));
                assert!(want.iter().all(|x| x.is_finite()), "scale {scale}: not finite");
                assert!(
                    want.iter().zip(got.iter()).all(|(w, g)| w.to_bits() == g.to_bits()),
                    "scale {scale}"
                );
                for i in 16..19 {
                    for j in 0..19 {
                        assert_eq!(got[(i, j)], if i == j { 1.0 } else { 0.0 });
                    }
                }
            }
        }
    }

    /// exp of a 2 × 2 matrix in closed form: e^s (cos ω I + sin ω / ω (A − s I)) with s half
    /// the trace and ω² = det(A − s I) (cosh and sinh where that is negative).
    fn expm2(a: &Matrix2<f64>) -> Matrix2<f64> {
        let s = a.trace() / 2.0;
        let shifted = a - Matrix2::identity() * s;
        let w2 = shifted.determinant();
        let (c, sinc) = if w2 > 0.0 {
            let w = w2.sqrt();
            (w.cos(), w.sin() / w)
        } else {
            let w = (-w2).sqrt();
            (w.cosh(), if w > 0.0 { w.sinh() / w } else { 1.0 })
        };
        (Matrix2::identity() * c + shifted * sinc) * s.exp()
    }

    /// The joint (consider) Joseph update, vectorised over a column, against its entries
    /// summed one at a time as the update was first written: the same bits.
    #[test]
    fn the_joint_joseph_update_is_its_entrywise_sum_to_the_bit() {
        const N: usize = 7;
        let mut next = uniform(7);
        let a = SMatrix::<f64, N, N>::from_fn(|_, _| next());
        let p0 = a * a.transpose() + SMatrix::<f64, N, N>::identity();
        let k = SMatrix::<f64, N, 3>::from_fn(|_, _| next());
        let ph = SMatrix::<f64, N, 3>::from_fn(|_, _| next());
        let s = Matrix3::from_fn(|i, j| if i == j { 2.0 } else { 0.1 * next() });
        let mut ekf = Ekf::new(p0);
        ekf.joseph(&k, &ph, &s);
        let ks = SMatrix::<f64, N, 3>::from_fn(|i, a| (0..3).map(|b| k[(i, b)] * s[(b, a)]).sum());
        let mut want = p0;
        for j in 0..N {
            for i in 0..=j {
                let mut d = 0.0;
                for a in 0..3 {
                    d += ks[(i, a)] * k[(j, a)] - k[(i, a)] * ph[(j, a)] - ph[(i, a)] * k[(j, a)];
                }
                let v = want[(i, j)] + d;
                want[(i, j)] = v;
                want[(j, i)] = v;
            }
        }
        assert!(ekf.p().iter().zip(want.iter()).all(|(g, w)| g.to_bits() == w.to_bits()));
    }

    /// Stiff, badly scaled 2 × 2 blocks side by side — a standing vehicle's tilt against its
    /// rate (‖A‖₁ = 131 for poles |λ| ≈ 0.5), a rotor against a velocity, a slow drift — each
    /// block of exp(A) against its closed form.
    #[test]
    fn the_exponential_matches_closed_forms_of_stiff_badly_scaled_blocks() {
        let blocks = [
            Matrix2::new(0.0, 0.002, -65_600.0 * 0.002, -790.0 * 0.002),
            Matrix2::new(-0.08, 0.0, 3.25, -0.02),
            Matrix2::new(0.0, 1e-3, 0.0, 0.0),
            Matrix2::new(-2.0, 40.0, -0.01, -3.0),
        ];
        let mut a = SMatrix::<f64, 8, 8>::zeros();
        for (k, b) in blocks.iter().enumerate() {
            a.fixed_view_mut::<2, 2>(2 * k, 2 * k).copy_from(b);
        }
        let e = expm(&a);
        for (k, b) in blocks.iter().enumerate() {
            let want = expm2(b);
            let got = e.fixed_view::<2, 2>(2 * k, 2 * k);
            let err = (got - want).norm();
            assert!(err < 1e-8 * want.norm(), "block {k}: {got} vs {want}");
        }
        // Nothing leaks between blocks.
        for j in 0..8 {
            for i in 0..8 {
                if i / 2 != j / 2 {
                    assert_eq!(e[(i, j)], 0.0);
                }
            }
        }
    }
}
