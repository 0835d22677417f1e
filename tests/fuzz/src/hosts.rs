//! The targets of the multi-host run's decoders (the `hosts` feature).

use crate::{FILE, Outcome, names};
use shoal::run::hosts::HostsFile;
use shoal::wire::host::{Down, Hello, PlanMsg, PlanReply, Up};
use shoal::wire::net::DecodeError;
use shoal::wire::sealed::{self, HEADER_BYTES, Inbox, Key, Origin, Refusal, Subkey};

fn check<T>(
    data: &[u8],
    decode: fn(&[u8]) -> Result<T, DecodeError>,
    encode: fn(&T) -> Vec<u8>,
) -> Outcome {
    let m = decode(data).map_err(|e| e.to_string())?;
    assert_eq!(
        encode(&m),
        data,
        "a decoded message re-encodes to other bytes"
    );
    Ok(())
}

/// [`shoal::wire::host`]: the bytes as each of the five messages; what decodes re-encodes
/// to the same bytes.
pub fn wire_host(data: &[u8]) -> Outcome {
    let results = [
        check(data, Down::from_bytes, Down::to_bytes),
        check(data, Up::from_bytes, Up::to_bytes),
        check(data, PlanMsg::from_bytes, PlanMsg::to_bytes),
        check(data, PlanReply::from_bytes, PlanReply::to_bytes),
        check(data, Hello::from_bytes, Hello::to_bytes),
    ];
    let first_error = results.iter().find_map(|r| r.clone().err());
    match results.iter().any(Result::is_ok) {
        true => Ok(()),
        false => Err(first_error.expect("five errors")),
    }
}

/// The run key the sealed target's messages are under.
pub fn key() -> Subkey {
    Key::from_bytes(b"shoal fuzz key: thirty-two bytes or more").run_key(&[7; 32], "fuzz")
}

/// The key expression they travel on.
pub const KEY_EXPR: &str = "shoal/run/fuzz/up/a";

/// The sealed envelope. The first byte chooses:
/// - 0..=127: the rest is one message for [`sealed::open`] and [`sealed::body_unverified`];
///   what opens re-seals to the same bytes;
/// - 128..=191: the rest is messages for one [`Inbox`], each a length byte then that many
///   bytes; every message is taken or counted, and a stream's accepted numbers rise;
/// - 192..=255: the rest is an origin (16 bytes), a byte to flip and a body: sealed, it
///   opens to itself; with that byte flipped, it does not.
pub fn sealed(data: &[u8]) -> Outcome {
    let Some((&mode, rest)) = data.split_first() else {
        return Ok(());
    };
    let key = key();
    match mode {
        0..=127 => {
            let _ = sealed::body_unverified(rest);
            let m = sealed::open(&key, KEY_EXPR, rest).map_err(|e| e.to_string())?;
            assert_eq!(
                sealed::seal(&key, KEY_EXPR, m.origin, m.encrypted, &m.body),
                rest,
                "an opened message re-seals to other bytes"
            );
            Ok(())
        }
        128..=191 => {
            let inbox = Inbox::new(self::key(), KEY_EXPR, mode & 1 == 1, None);
            let (mut taken, mut offered) = (0u64, 0u64);
            let mut last = std::collections::HashMap::new();
            let mut at = rest;
            while let Some((&n, tail)) = at.split_first() {
                let (m, tail) = tail.split_at(usize::from(n).min(tail.len()));
                at = tail;
                offered += 1;
                if let Some(body) = inbox.take(m) {
                    taken += 1;
                    let o = sealed::open(&key, KEY_EXPR, m).expect("what an inbox takes opens");
                    assert_eq!(o.body, body);
                    let seen = last.insert((o.origin.sender, o.origin.stream), o.origin.seq);
                    assert!(
                        seen < Some(o.origin.seq),
                        "an inbox took a stream's number twice or out of order"
                    );
                }
            }
            let refused: u64 = inbox.rejected().values().sum();
            assert_eq!(taken + refused, offered, "an inbox lost count of a message");
            Ok(())
        }
        _ => {
            if rest.len() < 17 {
                return Ok(());
            }
            let (o, rest) = rest.split_at(16);
            let origin = Origin {
                sender: u32::from_le_bytes(o[..4].try_into().expect("4 bytes")),
                stream: u32::from_le_bytes(o[4..8].try_into().expect("4 bytes")),
                seq: u64::from_le_bytes(o[8..16].try_into().expect("8 bytes")),
            };
            let (flip, body) = (usize::from(rest[0]), &rest[1..]);
            let encrypt = mode & 1 == 1;
            let mut s = sealed::seal(&key, KEY_EXPR, origin, encrypt, body);
            let m = sealed::open(&key, KEY_EXPR, &s).expect("a sealed message opens");
            assert_eq!(
                (m.origin, m.encrypted, &m.body[..]),
                (origin, encrypt, body)
            );
            assert_eq!(sealed::body_unverified(&s).is_some(), !encrypt);
            let i = flip % s.len();
            s[i] ^= 1 << (flip % 8);
            let why = sealed::open(&key, KEY_EXPR, &s).expect_err("a flipped bit went unnoticed");
            assert!(
                matches!(why, Refusal::Forged | Refusal::Malformed),
                "a flipped bit at {i} (header {HEADER_BYTES} bytes) refused as {why:?}"
            );
            Ok(())
        }
    }
}

/// hosts.toml.
pub fn hosts_toml(data: &[u8]) -> Outcome {
    let Some(t) = crate::text(data) else {
        return Ok(());
    };
    match HostsFile::parse(t, FILE) {
        Ok(_) => Ok(()),
        Err(e) => names(e, FILE),
    }
}
