//! OMG CDR (little endian, XCDR1 plain) encoding of the contract's fixed-size structs.
//!
//! CDR aligns every primitive to its own size, counted from the first byte after the 4-byte
//! encapsulation header. The contract orders fields largest first, so the CDR body equals the
//! `repr(C)` layout without its trailing padding — but the codec below does the alignment
//! itself, so a field order that breaks that rule still encodes correctly (docs/design.md,
//! "Pitfalls").

use thiserror::Error;

/// Encapsulation header for CDR little endian (`CDR_LE`), options zero.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

#[derive(Debug, Error, PartialEq, Eq)]
pub enum CdrError {
    #[error("CDR payload too short: {needed} bytes needed, {got} present")]
    Truncated { needed: usize, got: usize },
    #[error("CDR encapsulation {0:02x?} is not CDR little endian (00 01 00 00)")]
    BadEncapsulation([u8; 4]),
    #[error("CDR payload has {0} trailing bytes after the last field")]
    TrailingBytes(usize),
}

/// Appends aligned primitives after the encapsulation header.
pub struct CdrWriter<'a> {
    buf: &'a mut Vec<u8>,
    origin: usize,
}

impl<'a> CdrWriter<'a> {
    pub fn new(buf: &'a mut Vec<u8>) -> Self {
        buf.extend_from_slice(&CDR_LE_HEADER);
        let origin = buf.len();
        Self { buf, origin }
    }

    fn align(&mut self, size: usize) {
        while !(self.buf.len() - self.origin).is_multiple_of(size) {
            self.buf.push(0);
        }
    }

    pub fn put(&mut self, bytes: &[u8]) {
        self.align(bytes.len());
        self.buf.extend_from_slice(bytes);
    }
}

/// Reads aligned primitives after checking the encapsulation header.
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    pub fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        if data.len() < 4 {
            return Err(CdrError::Truncated {
                needed: 4,
                got: data.len(),
            });
        }
        let header = [data[0], data[1], data[2], data[3]];
        if header != CDR_LE_HEADER {
            return Err(CdrError::BadEncapsulation(header));
        }
        Ok(Self {
            body: &data[4..],
            pos: 0,
        })
    }

    pub fn take<const N: usize>(&mut self) -> Result<[u8; N], CdrError> {
        let start = self.pos.div_ceil(N) * N;
        let end = start + N;
        let chunk = self.body.get(start..end).ok_or(CdrError::Truncated {
            needed: end + 4,
            got: self.body.len() + 4,
        })?;
        self.pos = end;
        let mut out = [0u8; N];
        out.copy_from_slice(chunk);
        Ok(out)
    }

    pub fn finish(self) -> Result<(), CdrError> {
        match self.body.len() - self.pos {
            0 => Ok(()),
            n => Err(CdrError::TrailingBytes(n)),
        }
    }
}

/// The primitive a contract field is made of: what the schemas and the generated bindings
/// (`messages::bindings`) name it by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    U8,
    U16,
    U32,
    U64,
    I32,
    I64,
    F32,
    F64,
}

impl Scalar {
    /// Its name in a `ros2msg` schema.
    pub fn ros2_name(self) -> &'static str {
        match self {
            Scalar::U8 => "uint8",
            Scalar::U16 => "uint16",
            Scalar::U32 => "uint32",
            Scalar::U64 => "uint64",
            Scalar::I32 => "int32",
            Scalar::I64 => "int64",
            Scalar::F32 => "float32",
            Scalar::F64 => "float64",
        }
    }
}

/// A field type that the contract allows: fixed-size primitives and fixed arrays of them.
pub trait CdrField: Sized + Copy {
    /// The primitive, alone or as the array's element.
    const SCALAR: Scalar;
    /// The array's length; `None` for a primitive.
    const LEN: Option<usize>;
    /// The field's type in a `ros2msg` schema (`float64`, `uint8[16]`, …).
    fn ros2_type() -> String {
        match Self::LEN {
            None => Self::SCALAR.ros2_name().to_string(),
            Some(n) => format!("{}[{n}]", Self::SCALAR.ros2_name()),
        }
    }
    fn write(&self, w: &mut CdrWriter);
    fn read(r: &mut CdrReader) -> Result<Self, CdrError>;
}

macro_rules! primitive {
    ($t:ty, $scalar:ident) => {
        impl CdrField for $t {
            const SCALAR: Scalar = Scalar::$scalar;
            const LEN: Option<usize> = None;
            fn write(&self, w: &mut CdrWriter) {
                w.put(&self.to_le_bytes());
            }
            fn read(r: &mut CdrReader) -> Result<Self, CdrError> {
                Ok(<$t>::from_le_bytes(r.take()?))
            }
        }
    };
}

primitive!(u8, U8);
primitive!(u16, U16);
primitive!(u32, U32);
primitive!(u64, U64);
primitive!(i32, I32);
primitive!(i64, I64);
primitive!(f32, F32);
primitive!(f64, F64);

impl<T: CdrField, const N: usize> CdrField for [T; N] {
    const SCALAR: Scalar = T::SCALAR;
    // Arrays of arrays would need a layout the schemas and bindings do not describe.
    const LEN: Option<usize> = {
        assert!(T::LEN.is_none(), "the contract has no nested arrays");
        Some(N)
    };
    fn write(&self, w: &mut CdrWriter) {
        for item in self {
            item.write(w);
        }
    }
    fn read(r: &mut CdrReader) -> Result<Self, CdrError> {
        let mut out = [T::read(r)?; N];
        for slot in out.iter_mut().skip(1) {
            *slot = T::read(r)?;
        }
        Ok(out)
    }
}
