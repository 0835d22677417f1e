//! Signed messages: what a host daemon runs only if it comes from a supervisor that holds
//! the same key. A signed message is the message's bytes followed by their HMAC-SHA256 tag
//! (32 bytes) under the shared key; [`verify`] checks the tag in constant time and returns
//! the message.
//!
//! The key is a file's contents ([`Key::load`], `--key-file`), never a command-line
//! argument (which any user of the machine can read in `/proc`): every byte of it but a
//! final line break, at least [`MIN_KEY_BYTES`] of them, in a file only its owner may read.
//! `head -c 32 /dev/urandom > shoal.key && chmod 600 shoal.key` makes one.

use std::path::{Path, PathBuf};

use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;

/// The shortest key accepted.
pub const MIN_KEY_BYTES: usize = 16;

/// The tag's length.
pub const TAG_BYTES: usize = 32;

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

    fn mac(&self) -> Hmac<Sha256> {
        <Hmac<Sha256> as KeyInit>::new_from_slice(&self.0).expect("HMAC takes keys of any length")
    }
}

/// `message` followed by its tag under `key`.
pub fn sign(key: &Key, mut message: Vec<u8>) -> Vec<u8> {
    let mut mac = key.mac();
    mac.update(&message);
    message.extend_from_slice(&mac.finalize().into_bytes());
    message
}

/// The message of `signed` if its tag is `key`'s, else `None` (a message signed with
/// another key, altered, or not signed at all).
pub fn verify<'a>(key: &Key, signed: &'a [u8]) -> Option<&'a [u8]> {
    let split = signed.len().checked_sub(TAG_BYTES)?;
    let (message, tag) = signed.split_at(split);
    let mut mac = key.mac();
    mac.update(message);
    mac.verify_slice(tag).ok().map(|()| message)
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

    #[test]
    fn only_the_same_key_verifies_and_only_the_message_it_signed() {
        let (a, b) = (
            Key::from_bytes(b"0123456789abcdef0123"),
            Key::from_bytes(b"0123456789abcdef0124"),
        );
        let signed = sign(&a, b"the plan".to_vec());
        assert_eq!(signed.len(), 8 + TAG_BYTES);
        assert_eq!(verify(&a, &signed), Some(&b"the plan"[..]));
        assert_eq!(verify(&b, &signed), None, "another key");
        for i in 0..signed.len() {
            let mut bad = signed.clone();
            bad[i] ^= 1;
            assert_eq!(verify(&a, &bad), None, "byte {i} changed");
        }
        assert_eq!(
            verify(&a, &signed[..TAG_BYTES - 1]),
            None,
            "shorter than a tag"
        );
        assert_eq!(verify(&a, b"the plan"), None, "not signed");
    }

    #[test]
    fn a_key_file_must_be_private_and_long_enough() {
        let dir = tempfile::tempdir().unwrap();
        let good = key_file(dir.path(), "good.key", b"0123456789abcdef\n", 0o600);
        let k = Key::load(&good).unwrap();
        // The line break is not part of the key; the key is never printed.
        assert_eq!(
            verify(&Key::from_bytes(b"0123456789abcdef"), &sign(&k, vec![1])),
            Some(&[1u8][..])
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
