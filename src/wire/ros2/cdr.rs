//! CDR as ROS 2 serialises its messages (XCDR1, little endian): a four-byte encapsulation
//! header `00 01 00 00`, then every primitive aligned to its own size (at most 8) counted
//! from the byte after the header, a string as a `u32` length that counts its terminating
//! NUL, the bytes and the NUL, a sequence as a `u32` count and its elements, a fixed array as
//! its elements. [`Writer`] writes it; [`Reader`] reads it, bounds-checked: outside bytes
//! (a ROS 2 node's command) can make it fail, never panic or allocate without limit.

/// The encapsulation header of little-endian plain CDR.
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A CDR payload being written (after [`Writer::new`], the header is in).
#[derive(Debug)]
pub struct Writer<'a> {
    buf: &'a mut Vec<u8>,
}

impl<'a> Writer<'a> {
    /// Clears `buf` and writes the encapsulation header.
    pub fn new(buf: &'a mut Vec<u8>) -> Self {
        buf.clear();
        buf.extend_from_slice(&HEADER_LE);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - HEADER_LE.len();
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `uint32` (also a sequence's count).
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `bool`.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    /// A `string`.
    pub fn string(&mut self, s: &str) {
        self.u32(u32::try_from(s.len() + 1).expect("a short string"));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A sequence's count.
    pub fn count(&mut self, n: usize) {
        self.u32(u32::try_from(n).expect("a short sequence"));
    }
}

/// Why a CDR payload could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// It does not start with the little-endian CDR header.
    #[error("not little-endian CDR (the header is {0:02x?}, not 00 01 00 00)")]
    Header(Vec<u8>),
    /// It ends before the message does.
    #[error("ends at byte {0}, inside the message")]
    Short(usize),
    /// A string is not NUL-terminated UTF-8.
    #[error("a string at byte {0} is not NUL-terminated UTF-8")]
    String(usize),
    /// Bytes are left after the message.
    #[error("{0} bytes after the end of the message")]
    Trailing(usize),
}

/// A CDR payload being read.
#[derive(Debug)]
pub struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// Checks the header (little-endian plain CDR; the options bytes are not read).
    pub fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        match data.get(..4) {
            Some([0x00, 0x01, _, _]) => Ok(Self { data, pos: 4 }),
            _ => Err(CdrError::Header(data.iter().take(4).copied().collect())),
        }
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8], CdrError> {
        let rel = self.pos - 4;
        let start = self.pos + (align - rel % align) % align;
        let end = start
            .checked_add(n)
            .ok_or(CdrError::Short(self.data.len()))?;
        let s = self
            .data
            .get(start..end)
            .ok_or(CdrError::Short(self.data.len()))?;
        self.pos = end;
        Ok(s)
    }

    /// An `int32`.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.take(4, 4)?.try_into().expect("4")))
    }

    /// A `uint32`.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.take(4, 4)?.try_into().expect("4")))
    }

    /// A `float64`.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.take(8, 8)?.try_into().expect("8")))
    }

    /// A `string`.
    pub fn string(&mut self) -> Result<&'a str, CdrError> {
        let at = self.pos;
        let n = self.u32()? as usize;
        let s = self.take(n, 1)?;
        match s.split_last() {
            Some((0, text)) => std::str::from_utf8(text).map_err(|_| CdrError::String(at)),
            _ => Err(CdrError::String(at)),
        }
    }

    /// Nothing may follow the message but padding to a multiple of 4 (which some writers add).
    pub fn end(&self) -> Result<(), CdrError> {
        let left = self.data.len() - self.pos;
        if left < 4 && self.data[self.pos..].iter().all(|&b| b == 0) {
            Ok(())
        } else {
            Err(CdrError::Trailing(left))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_after_the_header_and_reads_back() {
        let mut buf = Vec::new();
        let mut w = Writer::new(&mut buf);
        w.bool(true);
        w.f64(1.5);
        w.string("map");
        w.i32(-7);
        assert_eq!(&buf[..4], &HEADER_LE);
        // bool at 0, f64 at 8, string length at 16, "map\0" at 20, i32 at 24.
        assert_eq!(buf.len(), 4 + 28);
        assert_eq!(&buf[4 + 8..4 + 16], &1.5f64.to_le_bytes());
        assert_eq!(&buf[4 + 16..4 + 24], &[4, 0, 0, 0, b'm', b'a', b'p', 0]);
        let mut r = Reader::new(&buf).unwrap();
        r.take(1, 1).unwrap();
        assert_eq!(r.f64().unwrap(), 1.5);
        assert_eq!(r.string().unwrap(), "map");
        assert_eq!(r.i32().unwrap(), -7);
        r.end().unwrap();
    }

    #[test]
    fn bad_payloads_are_errors() {
        assert!(matches!(
            Reader::new(&[1, 0, 0, 0]),
            Err(CdrError::Header(_))
        ));
        assert!(matches!(Reader::new(&[0, 1]), Err(CdrError::Header(_))));
        let mut r = Reader::new(&[0, 1, 0, 0, 1, 2]).unwrap();
        assert_eq!(r.f64(), Err(CdrError::Short(6)));
        // A string claiming 4 GiB.
        let mut r = Reader::new(&[0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff]).unwrap();
        assert!(r.string().is_err());
        // Not NUL-terminated.
        let mut r = Reader::new(&[0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b']).unwrap();
        assert_eq!(r.string(), Err(CdrError::String(4)));
        let r = Reader::new(&[0, 1, 0, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(r.end(), Err(CdrError::Trailing(5)));
    }
}
