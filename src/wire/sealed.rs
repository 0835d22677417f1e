//! Sealed messages: what the members of a multi-host run send each other, and how a member
//! tells them from anything else on the wire (decision B22).
//!
//! **The key.** A key file's contents ([`Key::load`], `--key-file`), never a command-line
//! argument (which any user of the machine can read in `/proc`): every byte of it but a
//! final line break, at least [`MIN_KEY_BYTES`] of them, in a file only its owner may read.
//! `head -c 32 /dev/urandom > shoal.key && chmod 600 shoal.key` makes one. From it come, by
//! HKDF-SHA256 (RFC 5869) with a label each ([`Key::derive`]): the plan key (a run's plans
//! and the daemons' greetings), the password of zenoh's link authentication
//! ([`Key::zenoh_password`]), and each run's own key ([`Key::run_key`], salted with the fresh
//! 32-byte nonce of the run's plan): a message of one run never verifies in another.
//!
//! **The envelope** ([`seal`]): a 20-byte header, the body, a 16-byte tag.
//!
//! | bytes | field |
//! |---|---|
//! | 0..2 | `"SE"` |
//! | 2 | envelope version (1) |
//! | 3 | flags: bit 0 set = the body is encrypted |
//! | 4..8 | sender u32 LE (0: the supervisor; host h: h + 1) |
//! | 8..12 | stream u32 LE (one per sending thread) |
//! | 12..20 | sequence number u64 LE (increasing within a stream) |
//! | 20..len−16 | body: the message ([`super::host`]), or its ciphertext |
//! | len−16.. | XChaCha20-Poly1305 tag |
//!
//! The nonce is the header's sender, stream and sequence number (zero-padded to 24 bytes),
//! never used twice under one key. The tag covers the zenoh key expression the message was
//! published on, the header and the body (as associated data; encrypted bodies are the
//! ciphertext): a message moved to another key, altered in one bit, sealed under another key
//! or not sealed at all fails ([`open`]). An [`Inbox`] also refuses a message whose sequence
//! number is not above the last one taken from its stream (a replay, or a reordering), and
//! counts what it refused by key expression and reason: refused messages are dropped, never
//! fatal.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use chacha20poly1305::aead::AeadInOut;
use chacha20poly1305::{KeyInit as _, XChaCha20Poly1305, XNonce};
use hkdf::Hkdf;

/// The shortest key accepted.
pub const MIN_KEY_BYTES: usize = 16;

/// Why a key file is not used.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// It cannot be read.
    #[error("key file {file}: {source}")]
    Read {
        /// The file.
        file: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// It holds too few bytes.
    #[error(
        "key file {file}: {len} bytes; a key needs at least {MIN_KEY_BYTES} (e.g. `head -c 32 /dev/urandom > {file}`)"
    )]
    TooShort {
        /// The file.
        file: PathBuf,
        /// Its key's length.
        len: usize,
    },
    /// Others than its owner may read it.
    #[error("key file {file}: mode {mode:o} lets others read it; `chmod 600 {file}`")]
    Exposed {
        /// The file.
        file: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
}

/// A shared secret (its bytes are never printed).
#[derive(Clone)]
pub struct Key(Vec<u8>);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Key({} bytes)", self.0.len())
    }
}

impl Key {
    /// The key in `path` (module docs).
    pub fn load(path: &Path) -> Result<Self, KeyError> {
        let read = |source| KeyError::Read {
            file: path.to_path_buf(),
            source,
        };
        let meta = std::fs::metadata(path).map_err(read)?;
        let mode = std::os::unix::fs::PermissionsExt::mode(&meta.permissions()) & 0o777;
        if mode & 0o077 != 0 {
            return Err(KeyError::Exposed {
                file: path.to_path_buf(),
                mode,
            });
        }
        let mut bytes = std::fs::read(path).map_err(read)?;
        for end in [b'\n', b'\r'] {
            if bytes.last() == Some(&end) {
                bytes.pop();
            }
        }
        if bytes.len() < MIN_KEY_BYTES {
            return Err(KeyError::TooShort {
                file: path.to_path_buf(),
                len: bytes.len(),
            });
        }
        Ok(Self(bytes))
    }

    /// A key of these bytes (tests, and keys from elsewhere).
    pub fn from_bytes(bytes: &[u8]) -> Self {
        Self(bytes.to_vec())
    }
}

/// The envelope's first bytes.
pub const MAGIC: [u8; 2] = *b"SE";
/// The envelope's version.
pub const VERSION: u8 = 1;
/// The header's length.
pub const HEADER_BYTES: usize = 20;
/// The tag's length.
pub const TAG_BYTES: usize = 16;
/// What a sealed message adds to its body.
pub const OVERHEAD: usize = HEADER_BYTES + TAG_BYTES;
const ENCRYPTED: u8 = 1;

/// A 32-byte key derived from a [`Key`].
#[derive(Clone)]
pub struct Subkey([u8; 32]);

impl std::fmt::Debug for Subkey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Subkey(..)")
    }
}

impl Key {
    /// HKDF-SHA256 of the key with `salt` and the label `info`.
    pub fn derive(&self, salt: Option<&[u8]>, info: &[u8]) -> Subkey {
        let mut out = [0u8; 32];
        Hkdf::<sha2::Sha256>::new(salt, &self.0)
            .expand(info, &mut out)
            .expect("32 bytes is a valid HKDF-SHA256 length");
        Subkey(out)
    }

    /// The key of plans and greetings.
    pub fn plan_key(&self) -> Subkey {
        self.derive(None, b"shoal plan v1")
    }

    /// The key of run `run_id` whose plan carries `nonce`.
    pub fn run_key(&self, nonce: &[u8; 32], run_id: &str) -> Subkey {
        let mut info = b"shoal run v1 ".to_vec();
        info.extend_from_slice(run_id.as_bytes());
        self.derive(Some(nonce), &info)
    }

    /// The password of zenoh's link authentication (`transport/auth/usrpwd`), as hex.
    pub fn zenoh_password(&self) -> String {
        self.derive(None, b"shoal zenoh usrpwd v1")
            .0
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

/// `n` bytes from the operating system's random source (nonces and challenges: never the
/// simulation's randomness, which is seeded).
pub fn random<const N: usize>() -> [u8; N] {
    let mut b = [0u8; N];
    getrandom::fill(&mut b).expect("the operating system's random source");
    b
}

/// Who sealed a message, and where in its stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Origin {
    /// 0: the supervisor; host h: h + 1.
    pub sender: u32,
    /// The sending thread's stream.
    pub stream: u32,
    /// The message's place in its stream.
    pub seq: u64,
}

fn nonce(o: &Origin) -> XNonce {
    let mut n = [0u8; 24];
    n[..4].copy_from_slice(&o.sender.to_le_bytes());
    n[4..8].copy_from_slice(&o.stream.to_le_bytes());
    n[8..16].copy_from_slice(&o.seq.to_le_bytes());
    n.into()
}

fn header(o: &Origin, encrypt: bool) -> [u8; HEADER_BYTES] {
    let mut h = [0u8; HEADER_BYTES];
    h[..2].copy_from_slice(&MAGIC);
    h[2] = VERSION;
    h[3] = if encrypt { ENCRYPTED } else { 0 };
    h[4..8].copy_from_slice(&o.sender.to_le_bytes());
    h[8..12].copy_from_slice(&o.stream.to_le_bytes());
    h[12..20].copy_from_slice(&o.seq.to_le_bytes());
    h
}

/// The associated data: the key expression (length first), the header, and the body
/// unless it is encrypted.
fn associated(key_expr: &str, header: &[u8], body: Option<&[u8]>) -> Vec<u8> {
    let k = key_expr.as_bytes();
    let mut a = Vec::with_capacity(4 + k.len() + header.len() + body.map_or(0, <[u8]>::len));
    a.extend_from_slice(&(k.len() as u32).to_le_bytes());
    a.extend_from_slice(k);
    a.extend_from_slice(header);
    if let Some(b) = body {
        a.extend_from_slice(b);
    }
    a
}

/// `body` sealed under `key` for `key_expr` by `origin` (encrypted if `encrypt`).
pub fn seal(key: &Subkey, key_expr: &str, origin: Origin, encrypt: bool, body: &[u8]) -> Vec<u8> {
    let aead = XChaCha20Poly1305::new(&key.0.into());
    let head = header(&origin, encrypt);
    let mut out = Vec::with_capacity(OVERHEAD + body.len());
    out.extend_from_slice(&head);
    out.extend_from_slice(body);
    let tag = if encrypt {
        let aad = associated(key_expr, &head, None);
        aead.encrypt_inout_detached(&nonce(&origin), &aad, (&mut out[HEADER_BYTES..]).into())
    } else {
        let aad = associated(key_expr, &head, Some(body));
        aead.encrypt_inout_detached(&nonce(&origin), &aad, (&mut [][..]).into())
    }
    .expect("a message under 256 GiB");
    out.extend_from_slice(&tag);
    out
}

/// Why a message was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Refusal {
    /// Not an envelope of this version (too short, another magic or version).
    Malformed,
    /// Its tag is not this key's for this key expression: forged, altered, sealed under
    /// another key (another run's), moved from another key expression, or not sealed.
    Forged,
    /// Encrypted where the run is not, or the other way round.
    WrongMode,
    /// Its sequence number is not above the last one taken from its stream: a replay or a
    /// reordering.
    Replayed,
    /// Authentic, from a sender that may not send on this key expression.
    WrongSender,
}

impl Refusal {
    /// The reason's name in `summary.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            Refusal::Malformed => "malformed",
            Refusal::Forged => "forged",
            Refusal::WrongMode => "wrong_mode",
            Refusal::Replayed => "replayed",
            Refusal::WrongSender => "wrong_sender",
        }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Refusal::Malformed => "not a sealed message of this version",
            Refusal::Forged => "its tag is not the run key's for this key expression",
            Refusal::WrongMode => "encrypted where the run is not, or the other way round",
            Refusal::Replayed => "its sequence number is not above its stream's last",
            Refusal::WrongSender => "its sender may not send on this key expression",
        })
    }
}

/// A message opened: who sealed it, whether it was encrypted, and its body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Opened {
    /// Who sealed it.
    pub origin: Origin,
    /// Whether its body was encrypted.
    pub encrypted: bool,
    /// The body.
    pub body: Vec<u8>,
}

/// The message in `sealed` if its tag is `key`'s for `key_expr` (no sequence check: that is
/// an [`Inbox`]'s).
pub fn open(key: &Subkey, key_expr: &str, sealed: &[u8]) -> Result<Opened, Refusal> {
    if sealed.len() < OVERHEAD || sealed[..2] != MAGIC || sealed[2] != VERSION {
        return Err(Refusal::Malformed);
    }
    if sealed[3] & !ENCRYPTED != 0 {
        return Err(Refusal::Malformed);
    }
    let (head, rest) = sealed.split_at(HEADER_BYTES);
    let (body, tag) = rest.split_at(rest.len() - TAG_BYTES);
    let u32_at = |i: usize| u32::from_le_bytes(head[i..i + 4].try_into().expect("4 bytes"));
    let origin = Origin {
        sender: u32_at(4),
        stream: u32_at(8),
        seq: u64::from_le_bytes(head[12..20].try_into().expect("8 bytes")),
    };
    let encrypted = head[3] & ENCRYPTED != 0;
    let aead = XChaCha20Poly1305::new(&key.0.into());
    let tag = tag.try_into().expect("16 bytes");
    let mut out = body.to_vec();
    let ok = if encrypted {
        let aad = associated(key_expr, head, None);
        aead.decrypt_inout_detached(&nonce(&origin), &aad, (&mut out[..]).into(), tag)
    } else {
        let aad = associated(key_expr, head, Some(body));
        aead.decrypt_inout_detached(&nonce(&origin), &aad, (&mut [][..]).into(), tag)
    };
    ok.map_err(|_| Refusal::Forged)?;
    Ok(Opened {
        origin,
        encrypted,
        body: out,
    })
}

/// The body of a sealed message that is not encrypted, without verifying it (what a member
/// without the key may still read, to say why it cannot take part).
pub fn body_unverified(sealed: &[u8]) -> Option<&[u8]> {
    (sealed.len() >= OVERHEAD && sealed[..2] == MAGIC && sealed[3] & ENCRYPTED == 0)
        .then(|| &sealed[HEADER_BYTES..sealed.len() - TAG_BYTES])
}

/// One sending thread's side of a run: its origin and the next sequence number.
#[derive(Debug)]
pub struct Sealer {
    key: Subkey,
    sender: u32,
    stream: u32,
    next: AtomicU64,
    encrypt: bool,
}

impl Sealer {
    /// A stream `stream` of `sender` under `key`, from sequence number 1.
    pub fn new(key: Subkey, sender: u32, stream: u32, encrypt: bool) -> Self {
        Self {
            key,
            sender,
            stream,
            next: AtomicU64::new(1),
            encrypt,
        }
    }

    /// `body` sealed for `key_expr`, with the stream's next sequence number.
    pub fn seal(&self, key_expr: &str, body: &[u8]) -> Vec<u8> {
        let origin = Origin {
            sender: self.sender,
            stream: self.stream,
            seq: self.next.fetch_add(1, Ordering::SeqCst),
        };
        seal(&self.key, key_expr, origin, self.encrypt, body)
    }
}

/// What an [`Inbox`] refused: count by key expression and reason.
pub type Rejected = BTreeMap<(String, Refusal), u64>;

/// The receiving side of one key expression of a run: opens what arrives, refuses replays
/// and reorderings per stream, and counts what it refused. Memory is bounded: a stream
/// is remembered only once a message of it verified (streams come from members), and the
/// counts are by reason.
#[derive(Debug)]
pub struct Inbox {
    key: Subkey,
    key_expr: String,
    encrypted: bool,
    /// The senders that may send here (`None`: any member).
    senders: Option<Vec<u32>>,
    last: Mutex<HashMap<(u32, u32), u64>>,
    rejected: Mutex<BTreeMap<Refusal, u64>>,
}

impl Inbox {
    /// The inbox of `key_expr` under `key`; the run is encrypted or not; only `senders` may
    /// send on it (`None`: any).
    pub fn new(key: Subkey, key_expr: &str, encrypted: bool, senders: Option<Vec<u32>>) -> Self {
        Self {
            key,
            key_expr: key_expr.to_string(),
            encrypted,
            senders,
            last: Mutex::new(HashMap::new()),
            rejected: Mutex::new(BTreeMap::new()),
        }
    }

    /// The body of `sealed` if it is authentic, in its mode, from a sender of this key
    /// expression and newer than its stream's last; else `None`, counted.
    pub fn take(&self, sealed: &[u8]) -> Option<Vec<u8>> {
        match self.check(sealed) {
            Ok(body) => Some(body),
            Err(why) => {
                *self
                    .rejected
                    .lock()
                    .expect("the counts")
                    .entry(why)
                    .or_insert(0) += 1;
                None
            }
        }
    }

    fn check(&self, sealed: &[u8]) -> Result<Vec<u8>, Refusal> {
        let m = open(&self.key, &self.key_expr, sealed)?;
        if m.encrypted != self.encrypted {
            return Err(Refusal::WrongMode);
        }
        if let Some(s) = &self.senders
            && !s.contains(&m.origin.sender)
        {
            return Err(Refusal::WrongSender);
        }
        let mut last = self.last.lock().expect("the streams");
        let seen = last.entry((m.origin.sender, m.origin.stream)).or_insert(0);
        if m.origin.seq <= *seen {
            return Err(Refusal::Replayed);
        }
        *seen = m.origin.seq;
        Ok(m.body)
    }

    /// What it refused so far.
    pub fn rejected(&self) -> Rejected {
        self.rejected
            .lock()
            .expect("the counts")
            .iter()
            .map(|(&why, &n)| ((self.key_expr.clone(), why), n))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn key_file(dir: &Path, name: &str, bytes: &[u8], mode: u32) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        p
    }

    fn origin(seq: u64) -> Origin {
        Origin {
            sender: 2,
            stream: 7,
            seq,
        }
    }

    #[test]
    fn only_the_same_key_and_key_expression_open_a_message_and_every_bit_counts() {
        let (a, b) = (
            Key::from_bytes(b"0123456789abcdef0123"),
            Key::from_bytes(b"0123456789abcdef0124"),
        );
        let nonce = [5u8; 32];
        let (ka, kb) = (a.run_key(&nonce, "r"), b.run_key(&nonce, "r"));
        for encrypt in [false, true] {
            let sealed = seal(&ka, "shoal/run/r/up/a", origin(3), encrypt, b"the records");
            assert_eq!(sealed.len(), 11 + OVERHEAD);
            assert_eq!(
                &sealed[HEADER_BYTES..HEADER_BYTES + 11] == b"the records",
                !encrypt,
                "the body is in the clear only when not encrypted"
            );
            let m = open(&ka, "shoal/run/r/up/a", &sealed).unwrap();
            assert_eq!(m.body, b"the records");
            assert_eq!((m.origin, m.encrypted), (origin(3), encrypt));
            assert_eq!(open(&kb, "shoal/run/r/up/a", &sealed), Err(Refusal::Forged));
            assert_eq!(
                open(&ka, "shoal/run/r/up/b", &sealed),
                Err(Refusal::Forged),
                "moved to another key expression"
            );
            let other_run = a.run_key(&[6u8; 32], "r");
            assert_eq!(
                open(&other_run, "shoal/run/r/up/a", &sealed),
                Err(Refusal::Forged),
                "another run's key"
            );
            for i in 0..sealed.len() {
                for bit in 0..8 {
                    let mut bad = sealed.clone();
                    bad[i] ^= 1 << bit;
                    assert!(
                        open(&ka, "shoal/run/r/up/a", &bad).is_err(),
                        "byte {i} bit {bit} flipped"
                    );
                }
            }
            for len in 0..sealed.len() {
                assert!(open(&ka, "shoal/run/r/up/a", &sealed[..len]).is_err());
            }
        }
        assert_eq!(
            open(&ka, "k", b"SH\x01\x00 not sealed at all"),
            Err(Refusal::Malformed)
        );
    }

    #[test]
    fn an_inbox_refuses_replays_reorderings_wrong_modes_and_senders_and_counts_them() {
        let k = Key::from_bytes(b"0123456789abcdef").run_key(&[1; 32], "r");
        let key = "shoal/run/r/down/a";
        let inbox = Inbox::new(k.clone(), key, false, Some(vec![0, 2]));
        let s = Sealer::new(k.clone(), 2, 7, false);
        let (m1, m2, m3) = (s.seal(key, b"1"), s.seal(key, b"2"), s.seal(key, b"3"));
        assert_eq!(inbox.take(&m1).as_deref(), Some(&b"1"[..]));
        assert_eq!(inbox.take(&m3).as_deref(), Some(&b"3"[..]), "a gap is fine");
        assert_eq!(inbox.take(&m2), None, "older than the last: reordered");
        assert_eq!(inbox.take(&m3), None, "replayed");
        // Another stream of the same sender has its own numbers.
        let t = Sealer::new(k.clone(), 2, 8, false);
        assert_eq!(inbox.take(&t.seal(key, b"x")).as_deref(), Some(&b"x"[..]));
        let e = Sealer::new(k.clone(), 0, 0, true);
        assert_eq!(
            inbox.take(&e.seal(key, b"e")),
            None,
            "encrypted in a clear run"
        );
        let stranger = Sealer::new(k, 5, 0, false);
        assert_eq!(
            inbox.take(&stranger.seal(key, b"s")),
            None,
            "a sender of another key"
        );
        assert_eq!(inbox.take(b"random bytes"), None);
        let mut flipped = m1.clone();
        flipped[HEADER_BYTES] ^= 4;
        assert_eq!(inbox.take(&flipped), None);
        let r = inbox.rejected();
        let n = |why| r.get(&(key.to_string(), why)).copied().unwrap_or(0);
        assert_eq!(n(Refusal::Replayed), 2);
        assert_eq!(n(Refusal::WrongMode), 1);
        assert_eq!(n(Refusal::WrongSender), 1);
        assert_eq!(n(Refusal::Malformed), 1);
        assert_eq!(n(Refusal::Forged), 1);
    }

    #[test]
    fn derived_keys_differ_by_label_salt_and_run() {
        let k = Key::from_bytes(b"0123456789abcdef");
        let bytes = |s: Subkey| s.0;
        assert_ne!(bytes(k.plan_key()), bytes(k.run_key(&[0; 32], "r")));
        assert_ne!(
            bytes(k.run_key(&[0; 32], "r")),
            bytes(k.run_key(&[1; 32], "r"))
        );
        assert_ne!(
            bytes(k.run_key(&[0; 32], "r")),
            bytes(k.run_key(&[0; 32], "s"))
        );
        assert_eq!(k.zenoh_password().len(), 64);
        assert_ne!(
            k.zenoh_password(),
            Key::from_bytes(b"0123456789abcdeg").zenoh_password()
        );
        assert_ne!(random::<16>(), random::<16>());
    }

    #[test]
    fn a_key_file_must_be_private_and_long_enough() {
        let dir = tempfile::tempdir().unwrap();
        let good = key_file(dir.path(), "good.key", b"0123456789abcdef\n", 0o600);
        let k = Key::load(&good).unwrap();
        // The line break is not part of the key; the key is never printed.
        assert_eq!(
            k.plan_key().0,
            Key::from_bytes(b"0123456789abcdef").plan_key().0
        );
        assert_eq!(format!("{k:?}"), "Key(16 bytes)");
        let open = key_file(dir.path(), "open.key", b"0123456789abcdef", 0o644);
        let e = Key::load(&open).unwrap_err();
        assert!(matches!(e, KeyError::Exposed { mode: 0o644, .. }), "{e}");
        assert!(e.to_string().contains("chmod 600"), "{e}");
        let short = key_file(dir.path(), "short.key", b"tooshort\n", 0o600);
        let e = Key::load(&short).unwrap_err();
        assert!(matches!(e, KeyError::TooShort { len: 8, .. }), "{e}");
        let e = Key::load(&dir.path().join("none.key")).unwrap_err();
        assert!(e.to_string().contains("none.key"), "{e}");
    }
}
