//! `OUT/rosbag/`: the run as a rosbag2 bag that `ros2 bag info` lists and `ros2 bag play`
//! replays (ROS 2 Jazzy): `metadata.yaml` (rosbag2's metadata, version 8) and one MCAP file,
//! `rosbag_0.mcap`, with the `ros2` profile, a `ros2msg` schema per type (its definition and
//! those it refers to, [`crate::wire::ros2::types::schema_text`]), a `cdr` channel per topic
//! with its `offered_qos_profiles` and `topic_type_hash`, zstd chunks, and a summary with
//! statistics; the MCAP metadata record `rosbag2` holds the same metadata as
//! `serialized_metadata`. Log time = simulated time, from 0. The file is written as the run
//! goes and finished however the run ends short of being killed; `metadata.yaml` is written
//! last, atomically, so a bag directory with one is complete.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use super::{Publish, QOS, Topic, topics};
use crate::output::sink::{OutputError, write_err};
use crate::wire::ros2::types;

/// The bag's directory in the run directory.
pub const BAG_DIR: &str = "rosbag";
/// Its one MCAP file.
pub const BAG_FILE: &str = "rosbag_0.mcap";

/// Removes a previous run's bag from `out` (every run that writes one replaces it, and a run
/// that does not leaves none).
pub fn remove(out: &Path) -> Result<(), OutputError> {
    let d = out.join(BAG_DIR);
    if d.is_dir() {
        std::fs::remove_dir_all(&d).map_err(write_err(&d))?;
    }
    Ok(())
}

fn mcap_err(file: &Path) -> impl Fn(mcap::McapError) -> OutputError + '_ {
    move |e| OutputError::Write {
        file: file.to_path_buf(),
        source: std::io::Error::other(e),
    }
}

/// A bag being written.
pub struct Bag {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    dir: PathBuf,
    file: PathBuf,
    topics: Vec<Topic>,
    channels: Vec<u16>,
    counts: Vec<u64>,
    first_ns: Option<u64>,
    last_ns: u64,
}

impl Bag {
    /// The bag of a run of `n` agents in `out/rosbag/` (a previous one is removed).
    pub fn create(out: &Path, n: u32) -> Result<Self, OutputError> {
        remove(out)?;
        let dir = out.join(BAG_DIR);
        std::fs::create_dir_all(&dir).map_err(write_err(&dir))?;
        let file = dir.join(BAG_FILE);
        let f = File::create(&file).map_err(write_err(&file))?;
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .library(format!("shoal {}", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(4 << 20))
            .create(BufWriter::new(f))
            .map_err(mcap_err(&file))?;
        let topics = topics(n);
        let mut schemas: BTreeMap<&str, u16> = BTreeMap::new();
        let mut channels = Vec::with_capacity(topics.len());
        let qos = QOS.rosbag2_yaml();
        for t in &topics {
            let schema = match schemas.get(t.ty.name) {
                Some(&id) => id,
                None => {
                    let id = w
                        .add_schema(t.ty.name, "ros2msg", types::schema_text(&t.ty).as_bytes())
                        .map_err(mcap_err(&file))?;
                    schemas.insert(t.ty.name, id);
                    id
                }
            };
            let meta = BTreeMap::from([
                ("offered_qos_profiles".to_string(), qos.clone()),
                ("topic_type_hash".to_string(), types::rihs01(&t.ty)),
            ]);
            channels.push(
                w.add_channel(schema, &t.name, "cdr", &meta)
                    .map_err(mcap_err(&file))?,
            );
        }
        Ok(Self {
            writer: Some(w),
            dir,
            file,
            counts: vec![0; topics.len()],
            topics,
            channels,
            first_ns: None,
            last_ns: 0,
        })
    }

    /// rosbag2's metadata (version 8, as ROS 2 Jazzy writes it).
    fn metadata(&self) -> String {
        let start = self.first_ns.unwrap_or(0);
        let duration = self.last_ns.saturating_sub(start);
        let total: u64 = self.counts.iter().sum();
        let qos = yaml_string(&QOS.rosbag2_yaml());
        let mut y = String::new();
        y.push_str("rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n");
        y.push_str(&format!(
            "  duration:\n    nanoseconds: {duration}\n  starting_time:\n    nanoseconds_since_epoch: {start}\n  message_count: {total}\n  topics_with_message_count:\n"
        ));
        for (t, c) in self.topics.iter().zip(&self.counts) {
            y.push_str(&format!(
                "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles: {qos}\n        type_description_hash: {}\n      message_count: {c}\n",
                t.name,
                t.ty.name,
                types::rihs01(&t.ty)
            ));
        }
        y.push_str(&format!(
            "  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n    - {BAG_FILE}\n  files:\n    - path: {BAG_FILE}\n      starting_time:\n        nanoseconds_since_epoch: {start}\n      duration:\n        nanoseconds: {duration}\n      message_count: {total}\n  custom_data: ~\n  ros_distro: jazzy\n"
        ));
        y
    }
}

/// `s` as a YAML double-quoted scalar.
fn yaml_string(s: &str) -> String {
    let mut o = String::with_capacity(s.len() + 8);
    o.push('"');
    for c in s.chars() {
        match c {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            '\n' => o.push_str("\\n"),
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

impl Publish for Bag {
    fn put(&mut self, topic: usize, ns: u64, data: &[u8]) -> Result<(), OutputError> {
        let Some(w) = self.writer.as_mut() else {
            return Ok(());
        };
        let seq = self.counts[topic];
        self.counts[topic] += 1;
        self.first_ns = Some(self.first_ns.map_or(ns, |f| f.min(ns)));
        self.last_ns = self.last_ns.max(ns);
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: self.channels[topic],
                sequence: seq as u32,
                log_time: ns,
                publish_time: ns,
            },
            data,
        )
        .map_err(mcap_err(&self.file))
    }

    fn close(&mut self, status: &str) -> Result<(), OutputError> {
        let Some(mut w) = self.writer.take() else {
            return Ok(());
        };
        let meta = self.metadata();
        let body = meta
            .strip_prefix("rosbag2_bagfile_information:\n")
            .expect("the metadata's one key");
        // As rosbag2's MCAP storage does: the metadata without its top-level key.
        let unindented: String = body
            .lines()
            .map(|l| l.strip_prefix("  ").unwrap_or(l))
            .collect::<Vec<_>>()
            .join("\n");
        w.write_metadata(&mcap::records::Metadata {
            name: "rosbag2".into(),
            metadata: BTreeMap::from([
                ("serialized_metadata".to_string(), unindented),
                ("ROS_DISTRO".to_string(), "jazzy".to_string()),
                ("shoal_status".to_string(), status.to_string()),
            ]),
        })
        .map_err(mcap_err(&self.file))?;
        w.finish().map_err(mcap_err(&self.file))?;
        let f = w
            .into_inner()
            .into_inner()
            .map_err(|e| OutputError::Write {
                file: self.file.clone(),
                source: e.into_error(),
            })?;
        f.sync_all().map_err(write_err(&self.file))?;
        let yaml = self.dir.join("metadata.yaml");
        crate::model::weights::write_atomic(&yaml, meta.as_bytes()).map_err(write_err(&yaml))
    }
}
