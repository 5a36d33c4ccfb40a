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

/// A field type that the contract allows: fixed-size primitives and fixed arrays of them.
pub trait CdrField: Sized + Copy {
    /// The field's type in a `ros2msg` schema (`float64`, `uint8[16]`, …).
    fn ros2_type() -> String;
    fn write(&self, w: &mut CdrWriter);
    fn read(r: &mut CdrReader) -> Result<Self, CdrError>;
}

macro_rules! primitive {
    ($t:ty, $name:literal) => {
        impl CdrField for $t {
            fn ros2_type() -> String {
                $name.to_string()
            }
            fn write(&self, w: &mut CdrWriter) {
                w.put(&self.to_le_bytes());
            }
            fn read(r: &mut CdrReader) -> Result<Self, CdrError> {
                Ok(<$t>::from_le_bytes(r.take()?))
            }
        }
    };
}

primitive!(u8, "uint8");
primitive!(u16, "uint16");
primitive!(u32, "uint32");
primitive!(u64, "uint64");
primitive!(i32, "int32");
primitive!(i64, "int64");
primitive!(f32, "float32");
primitive!(f64, "float64");

impl<T: CdrField, const N: usize> CdrField for [T; N] {
    fn ros2_type() -> String {
        format!("{}[{}]", T::ros2_type(), N)
    }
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
