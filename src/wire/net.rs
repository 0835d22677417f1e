//! What crosses a network, byte for byte: explicit little-endian encodings of the lockstep's
//! messages, independent of either side's word size, alignment or struct layout (the boards
//! of a hardware-in-the-loop setup may differ in all three), never the `#[repr(C)]` bytes of
//! the iceoryx2 payloads.
//!
//! Every message is `"SH"`, the format [`VERSION`] (u16), a kind byte, then its body; a
//! receiver refuses another version, an unknown kind, a body that ends early and bytes left
//! over, naming which ([`DecodeError`]). In a body: integers are fixed-width little-endian
//! (`u8`, `u16`, `u32`, `u64`), floats IEEE 754 binary64 little-endian (every bit kept: NaN
//! payloads, −0), a byte string or text is its `u32` length then its bytes (text UTF-8), a
//! list its `u32` length then its items. The bodies of the payloads ([`Encode`]):
//!
//! | type | body |
//! |---|---|
//! | [`EstimateMsg`] | step u64, node u32, incarnation u32, sent u32, χ̂ 6 × f64, Â 36 × f64 (column-major), position 2 × f64 |
//! | [`Control`] | seq u64, frontier u64, phase u32 |
//! | [`FateMsg`] | round u64, step u64, arrival u64, from u32, kind u32 |
//! | [`Record`] | kind u32, incarnation u32, step u64, t_s f64, then η, ν, χ̂, η̂_d, α, τ, ŴᵀS, Σ\|Ŵ\|, the weight sample, η_end, ν_end, χ̂_end, Â_end as f64 in the field order of [`Record`], sent u32, sent_end u32 |

use crate::model::agent::WEIGHT_SAMPLE_LEN;
use crate::wire::{Control, EstimateMsg, FateMsg, Record};

/// The format's version: a change of any encoding gives a new one.
pub const VERSION: u16 = 4;

/// The first two bytes of every message.
pub const MAGIC: [u8; 2] = *b"SH";

/// Why bytes are not a message this build reads.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Not a shoal message.
    #[error("not a shoal message (it starts {0:02x?}, not \"SH\")")]
    Magic(Vec<u8>),
    /// Another version of the format.
    #[error(
        "message format version {got}; this build reads version {VERSION} (run the same shoal on every host)"
    )]
    Version {
        /// The sender's version.
        got: u16,
    },
    /// A kind this version does not know.
    #[error("unknown message kind {kind} (format version {VERSION})")]
    Kind {
        /// The kind byte.
        kind: u8,
    },
    /// The message ends inside a field.
    #[error("{what}: the message ends at byte {len}, inside `{field}`")]
    Truncated {
        /// The message being read.
        what: &'static str,
        /// The field.
        field: &'static str,
        /// The message's length.
        len: usize,
    },
    /// Bytes after the end of the message.
    #[error("{what}: {extra} bytes after the end of the message")]
    Trailing {
        /// The message being read.
        what: &'static str,
        /// How many.
        extra: usize,
    },
    /// A value that is not allowed where it stands.
    #[error("{what}: `{field}` {detail}")]
    Invalid {
        /// The message being read.
        what: &'static str,
        /// The field.
        field: &'static str,
        /// What is wrong.
        detail: String,
    },
}

/// Writes a message: the header, then the body's fields in order.
#[derive(Debug, Default)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    /// A message of `kind`: the header written.
    pub fn message(kind: u8) -> Self {
        let mut w = Self::default();
        w.buf.extend_from_slice(&MAGIC);
        w.u16(VERSION);
        w.u8(kind);
        w
    }

    /// The bytes written.
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    /// A `u8`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// A flag: one byte, 0 or 1.
    pub fn flag(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    /// A `u16`, little-endian.
    pub fn u16(&mut self, v: u16) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `u32`, little-endian.
    pub fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `u64`, little-endian.
    pub fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// An `f64`, its IEEE 754 bits little-endian.
    pub fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_bits().to_le_bytes());
    }

    /// Floats one after the other (a fixed number: no length).
    pub fn f64s(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }

    /// A list of floats: its length, then the floats.
    pub fn f64_list(&mut self, v: &[f64]) {
        self.len(v.len());
        self.f64s(v);
    }

    /// A byte string: its length, then the bytes.
    pub fn bytes(&mut self, v: &[u8]) {
        self.len(v.len());
        self.buf.extend_from_slice(v);
    }

    /// Bytes of a fixed length (no length before them).
    pub fn raw(&mut self, v: &[u8]) {
        self.buf.extend_from_slice(v);
    }

    /// Text: its UTF-8 bytes as a byte string.
    pub fn str(&mut self, v: &str) {
        self.bytes(v.as_bytes());
    }

    /// A length (`u32`).
    pub fn len(&mut self, n: usize) {
        self.u32(u32::try_from(n).expect("a message field under 4 GiB"));
    }

    /// A payload's body ([`Encode`]).
    pub fn put<T: Encode>(&mut self, v: &T) {
        v.encode(self);
    }
}

/// Reads a message's fields in order; every read names its field for the error.
#[derive(Debug)]
pub struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    /// Checks the header of `buf` and returns its kind and a reader of its body; `what`
    /// names the message in errors.
    pub fn message(buf: &'a [u8], what: &'static str) -> Result<(u8, Self), DecodeError> {
        if buf.len() < 2 || buf[..2] != MAGIC {
            return Err(DecodeError::Magic(buf[..buf.len().min(2)].to_vec()));
        }
        let mut r = Self { buf, at: 2, what };
        let version = r.u16("version")?;
        if version != VERSION {
            return Err(DecodeError::Version { got: version });
        }
        let kind = r.u8("kind")?;
        Ok((kind, r))
    }

    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], DecodeError> {
        match self.buf.get(self.at..self.at + n) {
            Some(s) => {
                self.at += n;
                Ok(s)
            }
            None => Err(DecodeError::Truncated {
                what: self.what,
                field,
                len: self.buf.len(),
            }),
        }
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        Ok(self.take(N, field)?.try_into().expect("N bytes"))
    }

    /// A `u8`.
    pub fn u8(&mut self, field: &'static str) -> Result<u8, DecodeError> {
        Ok(self.array::<1>(field)?[0])
    }

    /// A flag: 0 or 1, any other byte refused (one encoding per value, so that what a
    /// message says is what its bytes say).
    pub fn flag(&mut self, field: &'static str) -> Result<bool, DecodeError> {
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(DecodeError::Invalid {
                what: self.what,
                field,
                detail: format!("is {b}, not 0 or 1"),
            }),
        }
    }

    /// A `u16`.
    pub fn u16(&mut self, field: &'static str) -> Result<u16, DecodeError> {
        Ok(u16::from_le_bytes(self.array(field)?))
    }

    /// A `u32`.
    pub fn u32(&mut self, field: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    /// A `u64`.
    pub fn u64(&mut self, field: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }

    /// An `f64`.
    pub fn f64(&mut self, field: &'static str) -> Result<f64, DecodeError> {
        Ok(f64::from_bits(u64::from_le_bytes(self.array(field)?)))
    }

    /// `N` floats.
    pub fn f64s<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], DecodeError> {
        let mut v = [0.0; N];
        for x in &mut v {
            *x = self.f64(field)?;
        }
        Ok(v)
    }

    /// A length, checked against what is left (each item at least `item_bytes` long), so a
    /// corrupt length cannot make the reader allocate.
    pub fn len(&mut self, field: &'static str, item_bytes: usize) -> Result<usize, DecodeError> {
        let n = self.u32(field)? as usize;
        if n.saturating_mul(item_bytes.max(1)) > self.buf.len() - self.at {
            return Err(DecodeError::Truncated {
                what: self.what,
                field,
                len: self.buf.len(),
            });
        }
        Ok(n)
    }

    /// A list of floats.
    pub fn f64_list(&mut self, field: &'static str) -> Result<Vec<f64>, DecodeError> {
        let n = self.len(field, 8)?;
        (0..n).map(|_| self.f64(field)).collect()
    }

    /// A byte string.
    pub fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], DecodeError> {
        let n = self.len(field, 1)?;
        self.take(n, field)
    }

    /// `N` bytes (no length before them).
    pub fn raw<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], DecodeError> {
        self.array(field)
    }

    /// Text.
    pub fn str(&mut self, field: &'static str) -> Result<&'a str, DecodeError> {
        let b = self.bytes(field)?;
        std::str::from_utf8(b).map_err(|e| DecodeError::Invalid {
            what: self.what,
            field,
            detail: format!("is not UTF-8 ({e})"),
        })
    }

    /// A payload's body ([`Encode`]).
    pub fn get<T: Encode>(&mut self) -> Result<T, DecodeError> {
        T::decode(self)
    }

    /// The end of the message: nothing may follow.
    pub fn finish(self) -> Result<(), DecodeError> {
        match self.buf.len() - self.at {
            0 => Ok(()),
            extra => Err(DecodeError::Trailing {
                what: self.what,
                extra,
            }),
        }
    }
}

/// A payload with a body of its own (the table in the module docs).
pub trait Encode: Sized {
    /// Writes the body.
    fn encode(&self, w: &mut Writer);
    /// Reads the body.
    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError>;
}

impl Encode for EstimateMsg {
    fn encode(&self, w: &mut Writer) {
        w.u64(self.step);
        w.u32(self.node);
        w.u32(self.incarnation);
        w.u32(self.sent);
        w.f64s(&self.chi);
        w.f64s(&self.a);
        w.f64s(&self.position);
    }

    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            step: r.u64("estimate.step")?,
            node: r.u32("estimate.node")?,
            incarnation: r.u32("estimate.incarnation")?,
            sent: r.u32("estimate.sent")?,
            _pad: 0,
            chi: r.f64s("estimate.chi")?,
            a: r.f64s("estimate.a")?,
            position: r.f64s("estimate.position")?,
        })
    }
}

impl Encode for FateMsg {
    fn encode(&self, w: &mut Writer) {
        w.u64(self.round);
        w.u64(self.step);
        w.u64(self.arrival);
        w.u32(self.from);
        w.u32(self.kind);
    }

    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            round: r.u64("fate.round")?,
            step: r.u64("fate.step")?,
            arrival: r.u64("fate.arrival")?,
            from: r.u32("fate.from")?,
            kind: r.u32("fate.kind")?,
        })
    }
}

impl Encode for Control {
    fn encode(&self, w: &mut Writer) {
        w.u64(self.seq);
        w.u64(self.frontier);
        w.u32(self.phase);
    }

    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            seq: r.u64("control.seq")?,
            frontier: r.u64("control.frontier")?,
            phase: r.u32("control.phase")?,
            _pad: 0,
        })
    }
}

impl Encode for Record {
    fn encode(&self, w: &mut Writer) {
        w.u32(self.kind);
        w.u32(self.incarnation);
        w.u64(self.step);
        w.f64(self.t_s);
        for v in [
            &self.eta[..],
            &self.nu,
            &self.chi_hat,
            &self.eta_ref,
            &self.alpha,
            &self.tau,
            &self.nn,
            &self.w_abs_sum,
            &self.w_sample,
            &[self.law_s],
            &self.eta_end,
            &self.nu_end,
            &self.est_chi,
            &self.est_a,
        ] {
            w.f64s(v);
        }
        w.u32(self.sent);
        w.u32(self.sent_end);
    }

    fn decode(r: &mut Reader<'_>) -> Result<Self, DecodeError> {
        Ok(Self {
            kind: r.u32("record.kind")?,
            incarnation: r.u32("record.incarnation")?,
            step: r.u64("record.step")?,
            t_s: r.f64("record.t_s")?,
            eta: r.f64s("record.eta")?,
            nu: r.f64s("record.nu")?,
            chi_hat: r.f64s("record.chi_hat")?,
            eta_ref: r.f64s("record.eta_ref")?,
            alpha: r.f64s("record.alpha")?,
            tau: r.f64s("record.tau")?,
            nn: r.f64s("record.nn")?,
            w_abs_sum: r.f64s("record.w_abs_sum")?,
            w_sample: r.f64s::<WEIGHT_SAMPLE_LEN>("record.w_sample")?,
            law_s: r.f64("record.law_s")?,
            eta_end: r.f64s("record.eta_end")?,
            nu_end: r.f64s("record.nu_end")?,
            est_chi: r.f64s("record.est_chi")?,
            est_a: r.f64s("record.est_a")?,
            sent: r.u32("record.sent")?,
            sent_end: r.u32("record.sent_end")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every float field a distinct value, and the awkward ones: −0, NaN with a payload,
    /// infinities, a subnormal.
    fn floats(seed: u64, n: usize) -> Vec<f64> {
        let odd = [
            -0.0,
            f64::from_bits(0x7ff8_0000_dead_beef),
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::from_bits(1),
        ];
        (0..n)
            .map(|k| match odd.get(k) {
                Some(&v) => v,
                None => (seed as f64 + k as f64) * 1.000_000_1e-3 - 0.5,
            })
            .collect()
    }

    fn estimate() -> EstimateMsg {
        let f = floats(1, 44);
        EstimateMsg {
            step: 0x0102_0304_0506_0708,
            node: 7,
            incarnation: 3,
            sent: 1,
            _pad: 0,
            chi: f[..6].try_into().unwrap(),
            a: f[6..42].try_into().unwrap(),
            position: f[42..].try_into().unwrap(),
        }
    }

    fn record() -> Record {
        let f = floats(2, 200);
        let mut r = Record::signal(1, 4, 99);
        r.t_s = 1.98;
        r.eta = f[..3].try_into().unwrap();
        r.w_sample.copy_from_slice(&f[10..10 + WEIGHT_SAMPLE_LEN]);
        r.est_a.copy_from_slice(&f[100..136]);
        r.nu_end = [-0.0, 1.0, f64::NAN];
        r
    }

    fn round_trip<T: Encode>(v: &T, kind: u8) -> T {
        let mut w = Writer::message(kind);
        w.put(v);
        let bytes = w.into_bytes();
        let (k, mut r) = Reader::message(&bytes, "test").unwrap();
        assert_eq!(k, kind);
        let back = r.get::<T>().unwrap();
        r.finish().unwrap();
        back
    }

    /// Bit for bit (NaN ≠ NaN for `==`).
    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn payloads_come_back_bit_for_bit() {
        let e = estimate();
        let b = round_trip(&e, 1);
        assert_eq!(
            (b.step, b.node, b.incarnation),
            (e.step, e.node, e.incarnation)
        );
        assert_eq!(bits(&b.chi), bits(&e.chi));
        assert_eq!(bits(&b.a), bits(&e.a));
        assert_eq!(bits(&b.position), bits(&e.position));
        let r = record();
        let b = round_trip(&r, 2);
        assert_eq!(
            (b.kind, b.incarnation, b.step),
            (r.kind, r.incarnation, r.step)
        );
        for (x, y) in [
            (&b.eta[..], &r.eta[..]),
            (&b.w_sample, &r.w_sample),
            (&b.est_a, &r.est_a),
            (&b.nu_end, &r.nu_end),
        ] {
            assert_eq!(bits(x), bits(y));
        }
        assert_eq!(b.t_s.to_bits(), r.t_s.to_bits());
        let c = Control {
            seq: 5,
            frontier: 1 << 40,
            phase: 2,
            _pad: 0,
        };
        assert_eq!(round_trip(&c, 3), c);
    }

    #[test]
    fn the_bytes_are_little_endian_whatever_the_machine() {
        // The contract itself: a control message, byte for byte.
        let mut w = Writer::message(9);
        w.put(&Control {
            seq: 0x0102,
            frontier: 3,
            phase: 1,
            _pad: 0,
        });
        w.f64(-2.0);
        assert_eq!(
            w.into_bytes(),
            [
                b'S', b'H', 4, 0, 9, // magic, version 4, kind 9
                2, 1, 0, 0, 0, 0, 0, 0, // seq
                3, 0, 0, 0, 0, 0, 0, 0, // frontier
                1, 0, 0, 0, // phase
                0, 0, 0, 0, 0, 0, 0, 0xc0, // −2.0
            ]
        );
        // An estimate is 8 + 4 + 4 + 4 + 44 × 8 bytes after the header, a record its fields.
        let mut w = Writer::message(1);
        w.put(&estimate());
        assert_eq!(w.into_bytes().len(), 5 + 20 + 44 * 8);
        let mut w = Writer::message(2);
        w.put(&record());
        let floats = 1 + 3 * 7 + 6 + WEIGHT_SAMPLE_LEN + 1 + 3 + 3 + 6 + 36;
        assert_eq!(w.into_bytes().len(), 5 + 16 + floats * 8 + 8);
    }

    #[test]
    fn bad_bytes_are_refused_naming_what_is_wrong() {
        let mut w = Writer::message(1);
        w.put(&estimate());
        let good = w.into_bytes();
        assert_eq!(
            Reader::message(b"XY\x01\x00\x01", "estimate").unwrap_err(),
            DecodeError::Magic(b"XY".to_vec())
        );
        let mut other = good.clone();
        other[2] = 1;
        let e = Reader::message(&other, "estimate").unwrap_err();
        assert_eq!(e, DecodeError::Version { got: 1 });
        assert!(e.to_string().contains("version 1"), "{e}");
        // Cut inside Â: the error names the field.
        let (_, mut r) = Reader::message(&good[..5 + 16 + 10 * 8], "estimate").unwrap();
        let e = r.get::<EstimateMsg>().unwrap_err();
        assert!(
            matches!(
                e,
                DecodeError::Truncated {
                    field: "estimate.a",
                    ..
                }
            ),
            "{e}"
        );
        let mut longer = good.clone();
        longer.push(0);
        let (_, mut r) = Reader::message(&longer, "estimate").unwrap();
        r.get::<EstimateMsg>().unwrap();
        assert_eq!(
            r.finish().unwrap_err(),
            DecodeError::Trailing {
                what: "estimate",
                extra: 1
            }
        );
        // A length beyond the message is refused before anything is allocated.
        let mut w = Writer::message(4);
        w.u32(u32::MAX);
        let bytes = w.into_bytes();
        let (_, mut r) = Reader::message(&bytes, "list").unwrap();
        assert!(matches!(
            r.f64_list("values"),
            Err(DecodeError::Truncated {
                field: "values",
                ..
            })
        ));
        // Text must be UTF-8; lists, bytes and text come back.
        let mut w = Writer::message(5);
        w.bytes(&[0xff, 0xfe]);
        w.f64_list(&[1.0, -0.0]);
        w.str("ring ✓");
        let bytes = w.into_bytes();
        let (_, mut r) = Reader::message(&bytes, "mixed").unwrap();
        let raw = r.bytes("raw").unwrap();
        assert_eq!(raw, [0xff, 0xfe]);
        assert_eq!(bits(&r.f64_list("list").unwrap()), bits(&[1.0, -0.0]));
        assert_eq!(r.str("text").unwrap(), "ring ✓");
        r.finish().unwrap();
        let (_, mut r) = Reader::message(&bytes, "mixed").unwrap();
        assert!(matches!(
            r.str("text"),
            Err(DecodeError::Invalid { field: "text", .. })
        ));
    }
}
