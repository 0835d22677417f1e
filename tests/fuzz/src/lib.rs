//! The fuzz harness of every decoder of bytes that come from outside a shoal process
//! (issue 24): one function per target, called by the libFuzzer builds in `libfuzzer/` and
//! by the replay of the committed corpora in `tests/corpus.rs` on the stable toolchain.
//!
//! A target returns the decoder's error text for input it refuses and panics when the
//! decoder breaks its contract, which is more than "no panic":
//! - what a decoder accepts re-encodes to the same bytes (the wire formats, the sealed
//!   envelope), or at least decodes again to the same value (TOML, W̄ files, command lines);
//! - what a file decoder refuses names the file (`fuzz.toml`, `fuzz.wbar`, `fuzz.csv`);
//! - an [`Inbox`](shoal::wire::sealed::Inbox) accepts a stream's sequence numbers only
//!   rising, and counts every message it refuses.
//!
//! | target | decoder | `hosts` feature |
//! |---|---|---|
//! | `wire_net` | [`shoal::wire::net`]'s payloads (estimate, control, fate, record) | no |
//! | `wire_host` | [`shoal::wire::host`]'s `Down`, `Up`, `PlanMsg`, `PlanReply`, `Hello` | yes |
//! | `sealed` | [`shoal::wire::sealed`]: `open`, an `Inbox`, `seal`/`open` round trips | yes |
//! | `agent_command` | the `agent` command line ([`AgentCommand::parse_from`]) | no |
//! | `knowledge` | W̄ files ([`Knowledge::from_bytes`], [`Knowledge::decode_for`]) | no |
//! | `scenario_toml` | scenario files ([`Scenario::from_toml`], then validation) | no |
//! | `topology` | topology files ([`Topology::from_toml`]) and generator specs (`ring:5`) | no |
//! | `sweep_toml` | sweep files ([`Sweep::from_toml`]) | no |
//! | `hosts_toml` | hosts.toml (`HostsFile::parse`) | yes |
//! | `resolved_toml` | a run's resolved.toml, as agents and host daemons read it ([`Resolved::parse`]) | no |
//! | `figures_csv` | the CSV files figures are drawn from ([`CsvTable::parse`]) | no |
//! | `ros2_command` | a ROS 2 node's command ([`decode_wrench_stamped`]) and rmw_zenoh's attachment ([`Attachment::decode`]) | no |

use shoal::config::plan::Resolved;
use shoal::config::scenario::Scenario;
use shoal::model::weights::Knowledge;
use shoal::output::figures::csv::CsvTable;
use shoal::sweep::Sweep;
use shoal::wire::net::{Encode, Reader, Writer};
use shoal::wire::ros2::cdr;
use shoal::wire::ros2::messages::decode_wrench_stamped;
use shoal::wire::ros2::rmw::Attachment;
use shoal::wire::{AgentCommand, Control, EstimateMsg, FateMsg, Record};
use shoal::world::topology::{Generated, Topology};
use std::path::Path;

#[cfg(feature = "hosts")]
mod hosts;
#[cfg(feature = "hosts")]
pub use hosts::{hosts_toml, sealed, wire_host};
mod seeds;
pub use seeds::seeds;

/// What a target did with one input: the decoder's refusal, or nothing to say.
pub type Outcome = Result<(), String>;

/// A target: the name of its corpus directory, and the function.
pub type Target = (&'static str, fn(&[u8]) -> Outcome);

/// Every target this build has (the `hosts` ones with that feature).
pub const TARGETS: &[Target] = &[
    ("wire_net", wire_net),
    #[cfg(feature = "hosts")]
    ("wire_host", wire_host),
    #[cfg(feature = "hosts")]
    ("sealed", sealed),
    ("agent_command", agent_command),
    ("knowledge", knowledge),
    ("scenario_toml", scenario_toml),
    ("topology", topology),
    ("sweep_toml", sweep_toml),
    #[cfg(feature = "hosts")]
    ("hosts_toml", hosts_toml),
    ("resolved_toml", resolved_toml),
    ("figures_csv", figures_csv),
    ("ros2_command", ros2_command),
];

/// Every target of any build, for the replay's check that each corpus has its target.
pub const ALL_TARGETS: [&str; 12] = [
    "wire_net",
    "wire_host",
    "sealed",
    "agent_command",
    "knowledge",
    "scenario_toml",
    "topology",
    "sweep_toml",
    "hosts_toml",
    "resolved_toml",
    "figures_csv",
    "ros2_command",
];

/// The name file decoders are given, which their errors must name.
pub const FILE: &str = "fuzz.toml";

/// A refusal from a file decoder: it must name the file.
pub(crate) fn names(e: impl std::fmt::Display, file: &str) -> Outcome {
    let text = e.to_string();
    assert!(
        text.contains(file),
        "the error does not name the file {file}: {text}"
    );
    Err(text)
}

/// A message of `kind` with `body`, in [`shoal::wire::net`]'s framing.
fn decode_as<T: Encode>(data: &[u8]) -> Result<(u8, T), String> {
    let (kind, mut r) = Reader::message(data, "fuzz").map_err(|e| e.to_string())?;
    let t: T = r.get().map_err(|e| e.to_string())?;
    r.finish().map_err(|e| e.to_string())?;
    Ok((kind, t))
}

fn round_trip<T: Encode>(data: &[u8]) -> Outcome {
    let (kind, t) = decode_as::<T>(data)?;
    let mut w = Writer::message(kind);
    w.put(&t);
    assert_eq!(
        w.into_bytes(),
        data,
        "a decoded payload re-encodes to other bytes"
    );
    Ok(())
}

/// [`shoal::wire::net`]: the bytes as an estimate, a control state, a medium's fate and a
/// record; what
/// decodes re-encodes to the same bytes.
pub fn wire_net(data: &[u8]) -> Outcome {
    let results = [
        round_trip::<EstimateMsg>(data),
        round_trip::<Control>(data),
        round_trip::<FateMsg>(data),
        round_trip::<Record>(data),
    ];
    results.into_iter().find(Result::is_ok).unwrap_or_else(|| {
        let e = round_trip::<EstimateMsg>(data).unwrap_err();
        assert!(!e.is_empty());
        Err(e)
    })
}

/// The `agent` command line: the bytes split at NUL into arguments after the program
/// name; what parses gives the same command back from [`AgentCommand::to_args`].
pub fn agent_command(data: &[u8]) -> Outcome {
    use std::os::unix::ffi::OsStrExt;
    let args = std::iter::once(std::ffi::OsStr::new("agent"))
        .chain(data.split(|&b| b == 0).map(std::ffi::OsStr::from_bytes));
    match AgentCommand::parse_from(args) {
        Ok(c) => {
            let again =
                AgentCommand::parse_from(std::iter::once("agent".into()).chain(c.to_args()))
                    .unwrap_or_else(|e| panic!("to_args of {c:?} does not parse: {e}"));
            assert_eq!(again, c, "to_args does not give the same command");
            Ok(())
        }
        Err(e) => {
            let text = e.to_string();
            assert!(!text.is_empty());
            Err(text)
        }
    }
}

/// W̄ files. The first byte chooses: even, the bytes are a file as they are; odd, they are
/// a file's content after its magic and version, and the harness adds those and the right
/// checksum (so the fuzzer gets past the checksum to the decoder). What decodes encodes
/// and decodes again to the same knowledge; a refusal names the file.
pub fn knowledge(data: &[u8]) -> Outcome {
    let Some((&mode, rest)) = data.split_first() else {
        return Ok(());
    };
    let bytes = if mode & 1 == 0 {
        rest.to_vec()
    } else {
        shoal::model::weights::file_bytes(rest)
    };
    let file = Path::new("fuzz.wbar");
    match Knowledge::from_bytes(&bytes, file) {
        Ok(k) => {
            let again = Knowledge::from_bytes(&k.to_bytes(), file).expect("its own bytes decode");
            assert_eq!(
                again.to_bytes(),
                k.to_bytes(),
                "W̄ does not survive its own encoding"
            );
            match Knowledge::decode_for(&bytes, file, 1, &k.lattice) {
                Ok(_) => assert_eq!(k.agent, 1),
                Err(e) => return names(e, "fuzz.wbar"),
            }
            Ok(())
        }
        Err(e) => names(e, "fuzz.wbar"),
    }
}

/// Text, if the bytes are UTF-8 and name no special file (a sweep may name a scenario file,
/// and `/dev/zero` never ends). TOML's `\u` and `\U` escapes could spell such a path, so text
/// holding them is left out too; every other escape stays in.
fn text(data: &[u8]) -> Option<&str> {
    let t = std::str::from_utf8(data).ok()?;
    (!["/dev", "/proc", "/sys", "\\u", "\\U"]
        .iter()
        .any(|s| t.contains(s)))
    .then_some(t)
}

/// Scenario files: parsed, then validated; a scenario that parses serialises to TOML that
/// parses to the same scenario (what resolved.toml relies on).
pub fn scenario_toml(data: &[u8]) -> Outcome {
    let Some(t) = text(data) else { return Ok(()) };
    let s = match Scenario::from_toml(t, FILE) {
        Ok(s) => s,
        Err(e) => return names(e, FILE),
    };
    let written = toml::to_string(&s).expect("a scenario serialises");
    let again = Scenario::from_toml(&written, FILE).expect("a written scenario parses");
    assert_eq!(
        toml::to_string(&again).expect("a scenario serialises"),
        written,
        "a scenario changes when written and read again"
    );
    s.validate(FILE).map(|_| ()).or_else(|e| names(e, FILE))
}

/// Topology files, and generator specs such as `ring:5` (parsed; built when small).
pub fn topology(data: &[u8]) -> Outcome {
    let Some(t) = text(data) else { return Ok(()) };
    if let Some(g) = Generated::parse(t) {
        let g = g.map_err(|e| e.to_string())?;
        if g.agents() <= 64 {
            g.topology().map_err(|e| e.to_string())?;
        }
        return Ok(());
    }
    match Topology::from_toml(t, FILE) {
        Ok(top) => {
            let written = toml::to_string(top.file()).expect("a topology serialises");
            let again = Topology::from_toml(&written, FILE).expect("a written topology parses");
            assert_eq!(
                again.file(),
                top.file(),
                "a topology changes when written and read again"
            );
            Ok(())
        }
        Err(e) => names(e, FILE),
    }
}

/// Sweep files (with the paper's scenario and a ring unless they name others).
pub fn sweep_toml(data: &[u8]) -> Outcome {
    let Some(t) = text(data) else { return Ok(()) };
    let file = Path::new("/nonexistent-shoal-fuzz").join(FILE);
    match Sweep::from_toml(t, &file) {
        Ok(_) => Ok(()),
        Err(e) => names(e, FILE),
    }
}

/// resolved.toml, checked as an agent and a host daemon check it.
pub fn resolved_toml(data: &[u8]) -> Outcome {
    let Some(t) = text(data) else { return Ok(()) };
    match Resolved::parse(t, FILE) {
        Ok(_) => Ok(()),
        Err(e) => names(e, FILE),
    }
}

/// The CSV files figures are drawn from.
pub fn figures_csv(data: &[u8]) -> Outcome {
    let Ok(t) = std::str::from_utf8(data) else {
        return Ok(());
    };
    match CsvTable::parse(t, Path::new("fuzz.csv")) {
        Ok(_) => Ok(()),
        Err(e) => names(e, "fuzz.csv"),
    }
}

/// A ROS 2 node's bytes (`--ros2-external`): the payload as a `WrenchStamped`, the same bytes
/// as rmw_zenoh's attachment. A command that decodes encodes to one that decodes to the
/// same values (bit for bit; CDR's padding bytes are not read, so they need not be zero) and
/// is no longer than the input up to the padding some writers add at its end; an attachment
/// re-encodes to the same bytes.
pub fn ros2_command(data: &[u8]) -> Outcome {
    let wrench = decode_wrench_stamped(data).map(|c| {
        let mut buf = Vec::new();
        let mut w = cdr::Writer::new(&mut buf);
        w.i32(c.stamp.sec);
        w.u32(c.stamp.nanosec);
        w.string(&c.frame_id);
        for v in c.force.iter().chain(&c.torque) {
            w.f64(*v);
        }
        let again = decode_wrench_stamped(&buf).expect("a command re-encoded decodes");
        let bits = |c: &shoal::wire::ros2::messages::WrenchCommand| {
            (
                c.stamp,
                c.frame_id.clone(),
                c.force.map(f64::to_bits),
                c.torque.map(f64::to_bits),
            )
        };
        assert_eq!(
            bits(&again),
            bits(&c),
            "a command re-encoded decodes to another"
        );
        assert!(buf.len() <= data.len() && data.len() - buf.len() < 4);
    });
    match Attachment::decode(data) {
        Some(a) => {
            assert_eq!(
                a.encode()[..],
                data[..],
                "an attachment re-encodes to other bytes"
            );
            Ok(())
        }
        None => wrench.map_err(|e| e.to_string()),
    }
}
