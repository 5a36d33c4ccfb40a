//! A filter's state declared once (`error_state!`): one list of fields gives the nominal
//! struct, the error state's named blocks in order, x ⊕ δx and y ⊖ x. A filter whose error
//! state is shorter than its declaration (the INS in flight, the plain FSVD) holds the fields
//! past its dimension constant: a correction has no rows for them.

use super::ekf::Block;
use crate::models::rotation::{exp_map, log_map};
use nalgebra::{Quaternion, SVector, UnitQuaternion, Vector3, Vector4};

/// A nominal state, or a field of one, and its tangent space: `DIM` error rows, moved by ⊕ and
/// compared by ⊖. Attitudes are moved on the body side, q ⊗ Exp(δθ).
pub trait Tangent: Copy {
    const DIM: usize;
    /// self ⊕ d; `d` may be shorter than `DIM` (rows past the filter's dimension), and the
    /// rows it lacks are held.
    fn retract(&self, d: &[f64]) -> Self;
    /// y ⊖ self into `out` (`DIM` rows, or fewer).
    fn local(&self, y: &Self, out: &mut [f64]);
}

impl Tangent for f64 {
    const DIM: usize = 1;
    fn retract(&self, d: &[f64]) -> Self {
        d.first().map_or(*self, |d| self + d)
    }
    fn local(&self, y: &Self, out: &mut [f64]) {
        if let Some(o) = out.first_mut() {
            *o = y - self;
        }
    }
}

impl<const D: usize> Tangent for [f64; D] {
    const DIM: usize = D;
    fn retract(&self, d: &[f64]) -> Self {
        std::array::from_fn(|i| d.get(i).map_or(self[i], |d| self[i] + d))
    }
    fn local(&self, y: &Self, out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate().take(D) {
            *o = y[i] - self[i];
        }
    }
}

impl Tangent for Vector3<f64> {
    const DIM: usize = 3;
    fn retract(&self, d: &[f64]) -> Self {
        match d {
            [x, y, z, ..] => self + Vector3::new(*x, *y, *z),
            _ => Vector3::from(<[f64; 3]>::from(*self).retract(d)),
        }
    }
    fn local(&self, y: &Self, out: &mut [f64]) {
        <[f64; 3]>::from(*self).local(&(*y).into(), out);
    }
}

impl Tangent for Vector4<f64> {
    const DIM: usize = 4;
    fn retract(&self, d: &[f64]) -> Self {
        match d {
            [a, b, c, e, ..] => self + Vector4::new(*a, *b, *c, *e),
            _ => Vector4::from(<[f64; 4]>::from(*self).retract(d)),
        }
    }
    fn local(&self, y: &Self, out: &mut [f64]) {
        <[f64; 4]>::from(*self).local(&(*y).into(), out);
    }
}

/// A unit attitude, renormalised after each move.
impl Tangent for UnitQuaternion<f64> {
    const DIM: usize = 3;
    fn retract(&self, d: &[f64]) -> Self {
        UnitQuaternion::from_quaternion(self.quaternion() * exp_map(&rows3(d)))
    }
    fn local(&self, y: &Self, out: &mut [f64]) {
        for (o, v) in out.iter_mut().zip(log_map(&(self.inverse() * y)).iter()) {
            *o = *v;
        }
    }
}

/// An attitude kept as a plain quaternion (a state its model also evaluates in dual numbers),
/// normalised after each move.
impl Tangent for Quaternion<f64> {
    const DIM: usize = 3;
    fn retract(&self, d: &[f64]) -> Self {
        (self * exp_map(&rows3(d))).normalize()
    }
    fn local(&self, y: &Self, out: &mut [f64]) {
        let (x, y) = (
            UnitQuaternion::from_quaternion(*self),
            UnitQuaternion::from_quaternion(*y),
        );
        x.local(&y, out);
    }
}

/// Three rows of a correction, zero where the filter has none (an attitude is all or nothing).
fn rows3(d: &[f64]) -> Vector3<f64> {
    Vector3::from_fn(|i, _| d.get(i).copied().unwrap_or(0.0))
}

/// A nominal state with an error state, moved by a filter's correction (x ⊞ δx) and compared
/// (y ⊟ x): every `Tangent`, in a filter's N rows (N ≤ `Tangent::DIM`).
pub trait ErrorState: Tangent {
    /// x ⊞ δx.
    fn boxplus<const N: usize>(&self, dx: &SVector<f64, N>) -> Self {
        self.retract(dx.as_slice())
    }
    /// self ⊟ x: the δx with x ⊞ δx = self, its first N rows.
    fn boxminus<const N: usize>(&self, x: &Self) -> SVector<f64, N> {
        let mut d = SVector::<f64, N>::zeros();
        x.local(self, d.as_mut_slice());
        d
    }
}

impl<T: Tangent> ErrorState for T {}

/// The rows of `block` a filter of `dx.len()` rows has: all, some or none.
pub fn rows(dx: &[f64], block: Block) -> &[f64] {
    let end = block.end().min(dx.len());
    dx.get(block.start..end).unwrap_or(&[])
}

/// The mutable rows of `block` a filter of `out.len()` rows has.
pub fn rows_mut(out: &mut [f64], block: Block) -> &mut [f64] {
    let end = block.end().min(out.len());
    match out.get_mut(block.start..end) {
        Some(r) => r,
        None => &mut [],
    }
}

/// Declares a filter's nominal state and its error-state layout at once:
///
/// ```text
/// error_state! {
///     /// The INS's state.
///     pub struct Nominal {
///         p: Vector3<f64> => P,
///         q: UnitQuaternion<f64> => ATT,
///     }
/// }
/// ```
///
/// gives the struct, a `Block` constant per field in declaration order (named after the
/// field, `Tangent::DIM` rows each, as visible as the struct), and `Tangent` (⊞ and ⊟ field by field), so that a
/// declared state is itself a field of another. A generic struct (`struct State<T> { p:
/// Vector3<T> => P }`, for a model also evaluated in dual numbers) takes its layout and its
/// `Tangent` from `State<f64>`. An optional `constrain(x) { … }` after the struct brings a
/// corrected state back into its domain.
#[macro_export]
macro_rules! error_state {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident $(<$t:ident>)? {
            $( $(#[$fmeta:meta])* $field:ident : $ty:ty => $block:ident ),* $(,)?
        }
        $( constrain($x:ident) $constrain:block )?
    ) => {
        $(#[$meta])*
        $vis struct $name $(<$t: nalgebra::RealField + Copy>)? {
            $( $(#[$fmeta])* pub $field: $ty, )*
        }

        $crate::error_state!(@blocks $vis [$($t)?] 0usize; $( $field : $ty => $block ),*);

        impl $crate::filters::state::Tangent for $name $(<$crate::error_state!(@f64 $t)>)? {
            const DIM: usize = 0 $( + $block.dim )*;

            fn retract(&self, d: &[f64]) -> Self {
                let next = Self {
                    $( $field: $crate::filters::state::Tangent::retract(
                        &self.$field,
                        $crate::filters::state::rows(d, $block),
                    ), )*
                };
                $( let next = {
                    let mut $x = next;
                    $constrain
                    $x
                }; )?
                next
            }

            fn local(&self, y: &Self, out: &mut [f64]) {
                $( $crate::filters::state::Tangent::local(
                    &self.$field,
                    &y.$field,
                    $crate::filters::state::rows_mut(out, $block),
                ); )*
            }
        }
    };
    (@f64 $t:ident) => { f64 };
    (@blocks $vis:vis [$($t:ident)?] $start:expr; $field:ident : $ty:ty => $block:ident $(, $rf:ident : $rt:ty => $rb:ident)*) => {
        #[allow(dead_code)]
        $vis const $block: $crate::filters::ekf::Block = $crate::filters::ekf::Block::new(stringify!($field), $start, {
            // The layout is that of the f64 state.
            $( #[allow(dead_code)] type $t = f64; )?
            <$ty as $crate::filters::state::Tangent>::DIM
        });
        $crate::error_state!(@blocks $vis [$($t)?] $block.end(); $( $rf : $rt => $rb ),*);
    };
    (@blocks $vis:vis [$($t:ident)?] $start:expr;) => {};
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SVector;

    crate::error_state! {
        #[derive(Debug, Clone, Copy, PartialEq)]
        struct Example {
            p: Vector3<f64> => P,
            q: UnitQuaternion<f64> => ATT,
            offset: f64 => OFFSET,
            mount: [f64; 2] => MOUNT,
        }
        constrain(x) {
            x.offset = x.offset.max(0.0);
        }
    }

    fn example() -> Example {
        Example {
            p: Vector3::new(1.0, 2.0, 3.0),
            q: UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
            offset: 5.0,
            mount: [0.01, -0.02],
        }
    }

    #[test]
    fn the_blocks_follow_the_declaration() {
        assert_eq!((P.start, P.dim), (0, 3));
        assert_eq!((ATT.start, ATT.dim, ATT.name), (3, 3, "q"));
        assert_eq!((OFFSET.start, OFFSET.dim), (6, 1));
        assert_eq!((MOUNT.start, MOUNT.dim), (7, 2));
        assert_eq!(<Example as Tangent>::DIM, 9);
    }

    /// (x ⊕ δ) ⊖ x = δ for the whole declaration, and a shorter filter holds the rest.
    #[test]
    fn retract_and_local_are_inverse_and_a_short_filter_holds_the_tail() {
        let x = example();
        let d = SVector::<f64, 9>::from_fn(|i, _| 1e-3 * (i as f64 + 1.0));
        let y = x.boxplus(&d);
        assert!((y.boxminus::<9>(&x) - d).norm() < 1e-12);
        let short = SVector::<f64, 7>::from_fn(|i, _| d[i]);
        let z = x.boxplus(&short);
        assert_eq!(z.mount, x.mount);
        assert!((z.boxminus::<7>(&x) - short).norm() < 1e-12);
        let clamped = x.boxplus(&SVector::<f64, 9>::from_fn(|i, _| if i == 6 { -10.0 } else { 0.0 }));
        assert_eq!(clamped.offset, 0.0, "constrained");
    }
}
