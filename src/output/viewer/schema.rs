//! shoal's own protobuf messages in the log: `shoal.Telemetry` (a telemetry.csv row) and
//! `shoal.Links` (links.csv's rows of one receiving agent), their schemas as the
//! `FileDescriptorSet` MCAP and the Foxglove WebSocket protocol carry, and their encoding.
//!
//! The schemas are fixed, whatever the run: `shoal.Telemetry` has a field for every column
//! telemetry.csv can have ([`TELEMETRY_COLUMNS`], then [`NOISE_COLUMNS`], then
//! [`SATURATION_COLUMNS`], of [`crate::output::columns`]), named as the column and numbered in
//! that order from 1 (`t_s` = 1, `agent` = 2, … `age_s` = 34, `meas_x_m` = 35, …
//! `tau_applied_r_nm` = 43). It is proto2, so presence is explicit: a message carries exactly
//! the columns the run's telemetry.csv has (a run without measurement noise has no `meas_*`),
//! with the same values. `agent` is a `uint32`, every other field a `double`. New columns only
//! ever get new numbers.

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

use crate::output::columns::{NOISE_COLUMNS, SATURATION_COLUMNS, TELEMETRY_COLUMNS};

/// The schema name of a telemetry row.
pub const TELEMETRY: &str = "shoal.Telemetry";
/// The schema name of one agent's links at one step.
pub const LINKS: &str = "shoal.Links";
/// The schema name of the shared medium's events of one step.
pub const MEDIUM: &str = "shoal.Medium";

/// Every column a telemetry row can have, in field-number order (field = index + 1).
pub fn telemetry_fields() -> impl Iterator<Item = (&'static str, &'static str)> {
    TELEMETRY_COLUMNS
        .iter()
        .chain(&NOISE_COLUMNS)
        .chain(&SATURATION_COLUMNS)
        .copied()
}

fn field(name: &str, number: i32, ty: Type, label: Label) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.to_string()),
        number: Some(number),
        label: Some(label as i32),
        r#type: Some(ty as i32),
        json_name: Some(name.to_string()),
        ..Default::default()
    }
}

fn file_set(message: DescriptorProto, nested: Vec<DescriptorProto>) -> Vec<u8> {
    let name = message.name.clone().expect("named");
    let mut messages = vec![message];
    messages.extend(nested);
    FileDescriptorSet {
        file: vec![FileDescriptorProto {
            name: Some(format!("shoal/{}.proto", name.to_lowercase())),
            package: Some("shoal".into()),
            message_type: messages,
            syntax: Some("proto2".into()),
            ..Default::default()
        }],
    }
    .encode_to_vec()
}

/// `shoal.Telemetry`'s `FileDescriptorSet` (module docs).
pub fn telemetry_descriptor() -> Vec<u8> {
    let fields = telemetry_fields()
        .enumerate()
        .map(|(i, (name, _))| {
            let ty = if name == "agent" {
                Type::Uint32
            } else {
                Type::Double
            };
            field(name, i as i32 + 1, ty, Label::Optional)
        })
        .collect();
    file_set(
        DescriptorProto {
            name: Some("Telemetry".into()),
            field: fields,
            ..Default::default()
        },
        vec![],
    )
}

/// `shoal.Links`'s `FileDescriptorSet`: `t_s` (1, double), `agent` (2, uint32, the receiving
/// i), `links` (3, repeated `shoal.Link`: `from` 1 uint32, `age_s` 2 double (inf: never
/// heard), `sent` 3, `delivered` 4, `lost` 5 uint64, the links.csv columns).
pub fn links_descriptor() -> Vec<u8> {
    let link = DescriptorProto {
        name: Some("Link".into()),
        field: vec![
            field("from", 1, Type::Uint32, Label::Optional),
            field("age_s", 2, Type::Double, Label::Optional),
            field("sent", 3, Type::Uint64, Label::Optional),
            field("delivered", 4, Type::Uint64, Label::Optional),
            field("lost", 5, Type::Uint64, Label::Optional),
        ],
        ..Default::default()
    };
    let mut links = field("links", 3, Type::Message, Label::Repeated);
    links.type_name = Some(".shoal.Link".into());
    file_set(
        DescriptorProto {
            name: Some("Links".into()),
            field: vec![
                field("t_s", 1, Type::Double, Label::Optional),
                field("agent", 2, Type::Uint32, Label::Optional),
                links,
            ],
            ..Default::default()
        },
        vec![link],
    )
}

/// `shoal.Medium`'s `FileDescriptorSet`: `t_s` (1, double), `transmissions` (2, repeated
/// `shoal.Transmission`: `node` 1 uint32, `start_s` 2, `airtime_s` 3 double, `bits` 4
/// uint32: those that started in the step), `receptions` (3, repeated `shoal.Reception`:
/// `from` 1, `to` 2 uint32, `sent_s` 3 double (the send step's time), `fate` 4 string
/// (`received`, `snr`, `collision`, `half_duplex`), `used_s` 5 double (received: from when
/// it is used): the fates decided after the step).
pub fn medium_descriptor() -> Vec<u8> {
    let tx = DescriptorProto {
        name: Some("Transmission".into()),
        field: vec![
            field("node", 1, Type::Uint32, Label::Optional),
            field("start_s", 2, Type::Double, Label::Optional),
            field("airtime_s", 3, Type::Double, Label::Optional),
            field("bits", 4, Type::Uint32, Label::Optional),
        ],
        ..Default::default()
    };
    let rx = DescriptorProto {
        name: Some("Reception".into()),
        field: vec![
            field("from", 1, Type::Uint32, Label::Optional),
            field("to", 2, Type::Uint32, Label::Optional),
            field("sent_s", 3, Type::Double, Label::Optional),
            field("fate", 4, Type::String, Label::Optional),
            field("used_s", 5, Type::Double, Label::Optional),
        ],
        ..Default::default()
    };
    let mut txs = field("transmissions", 2, Type::Message, Label::Repeated);
    txs.type_name = Some(".shoal.Transmission".into());
    let mut rxs = field("receptions", 3, Type::Message, Label::Repeated);
    rxs.type_name = Some(".shoal.Reception".into());
    file_set(
        DescriptorProto {
            name: Some("Medium".into()),
            field: vec![field("t_s", 1, Type::Double, Label::Optional), txs, rxs],
            ..Default::default()
        },
        vec![tx, rx],
    )
}

/// The field numbers of the columns one run's rows carry after `agent`: 3..=34, then the
/// noise columns' and the saturation columns' when the run has them.
pub fn row_fields(noise: bool, saturation: bool) -> Vec<u32> {
    let base = TELEMETRY_COLUMNS.len() as u32;
    let noise_first = base + 1;
    let sat_first = noise_first + NOISE_COLUMNS.len() as u32;
    let mut f: Vec<u32> = (3..=base).collect();
    if noise {
        f.extend(noise_first..sat_first);
    }
    if saturation {
        f.extend(sat_first..sat_first + SATURATION_COLUMNS.len() as u32);
    }
    f
}

/// Appends a `shoal.Telemetry` message to `buf`: `t_s`, `agent`, then `values` as the
/// fields `fields` ([`row_fields`]; same length).
pub fn encode_telemetry(buf: &mut Vec<u8>, t_s: f64, agent: u32, fields: &[u32], values: &[f64]) {
    debug_assert_eq!(fields.len(), values.len());
    prost::encoding::double::encode(1, &t_s, buf);
    prost::encoding::uint32::encode(2, &agent, buf);
    for (&f, v) in fields.iter().zip(values) {
        prost::encoding::double::encode(f, v, buf);
    }
}

/// One link into an agent: a `shoal.Link` message, as [`links_descriptor`] has it.
#[derive(Clone, PartialEq, Message)]
pub struct LinkMsg {
    /// The sender j.
    #[prost(uint32, optional, tag = "1")]
    pub from: Option<u32>,
    /// Age of the estimate i holds from j, s (∞: none yet).
    #[prost(double, optional, tag = "2")]
    pub age_s: Option<f64>,
    /// Messages j sent on the link so far.
    #[prost(uint64, optional, tag = "3")]
    pub sent: Option<u64>,
    /// Of those, delivered.
    #[prost(uint64, optional, tag = "4")]
    pub delivered: Option<u64>,
    /// Of those, lost.
    #[prost(uint64, optional, tag = "5")]
    pub lost: Option<u64>,
}

/// Every link into one agent at one step: a `shoal.Links` message ([`links_descriptor`]).
#[derive(Clone, PartialEq, Message)]
pub struct LinksMsg {
    /// t_k, s.
    #[prost(double, optional, tag = "1")]
    pub t_s: Option<f64>,
    /// The receiving agent i.
    #[prost(uint32, optional, tag = "2")]
    pub agent: Option<u32>,
    /// Its links of the step's epoch.
    #[prost(message, repeated, tag = "3")]
    pub links: Vec<LinkMsg>,
}

/// One transmission on the shared medium: a `shoal.Transmission` ([`medium_descriptor`]).
#[derive(Clone, PartialEq, Message)]
pub struct TransmissionMsg {
    /// The node.
    #[prost(uint32, optional, tag = "1")]
    pub node: Option<u32>,
    /// Its start, s.
    #[prost(double, optional, tag = "2")]
    pub start_s: Option<f64>,
    /// Its airtime, s.
    #[prost(double, optional, tag = "3")]
    pub airtime_s: Option<f64>,
    /// Its bits.
    #[prost(uint32, optional, tag = "4")]
    pub bits: Option<u32>,
}

/// One message's fate at one receiver: a `shoal.Reception` ([`medium_descriptor`]).
#[derive(Clone, PartialEq, Message)]
pub struct ReceptionMsg {
    /// The sender.
    #[prost(uint32, optional, tag = "1")]
    pub from: Option<u32>,
    /// The receiver.
    #[prost(uint32, optional, tag = "2")]
    pub to: Option<u32>,
    /// Its send step's time, s.
    #[prost(double, optional, tag = "3")]
    pub sent_s: Option<f64>,
    /// `received`, `snr`, `collision` or `half_duplex`.
    #[prost(string, optional, tag = "4")]
    pub fate: Option<String>,
    /// When received: from when it is used, s.
    #[prost(double, optional, tag = "5")]
    pub used_s: Option<f64>,
}

/// The shared medium at one step: a `shoal.Medium` message ([`medium_descriptor`]).
#[derive(Clone, PartialEq, Message)]
pub struct MediumMsg {
    /// t_k, s.
    #[prost(double, optional, tag = "1")]
    pub t_s: Option<f64>,
    /// The transmissions that started in the step.
    #[prost(message, repeated, tag = "2")]
    pub transmissions: Vec<TransmissionMsg>,
    /// The fates decided after it.
    #[prost(message, repeated, tag = "3")]
    pub receptions: Vec<ReceptionMsg>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_telemetry_schema_names_every_column_in_order() {
        let set = FileDescriptorSet::decode(telemetry_descriptor().as_slice()).unwrap();
        let m = &set.file[0].message_type[0];
        assert_eq!(set.file[0].package(), "shoal");
        assert_eq!(m.name(), "Telemetry");
        let names: Vec<&str> = m.field.iter().map(|f| f.name()).collect();
        let cols: Vec<&str> = telemetry_fields().map(|(c, _)| c).collect();
        assert_eq!(names, cols);
        assert_eq!(m.field[33].name(), "age_s");
        assert_eq!(m.field[33].number(), 34);
        assert_eq!(m.field[42].name(), "tau_applied_r_nm");
        assert_eq!(m.field[42].number(), 43);
        assert_eq!(m.field[1].r#type(), Type::Uint32);
        assert!(
            m.field
                .iter()
                .filter(|f| f.name() != "agent")
                .all(|f| f.r#type() == Type::Double)
        );
    }

    #[test]
    fn row_fields_follow_the_columns_of_the_run() {
        assert_eq!(row_fields(false, false), (3..=34).collect::<Vec<_>>());
        assert_eq!(
            row_fields(false, true),
            (3..=34).chain(41..=43).collect::<Vec<_>>()
        );
        assert_eq!(row_fields(true, true), (3..=43).collect::<Vec<_>>());
    }

    /// What a decoder of the descriptor reads back: the fields, by number, as written.
    #[test]
    fn an_encoded_row_decodes_field_by_field() {
        let fields = row_fields(true, false);
        let values: Vec<f64> = (0..fields.len()).map(|i| i as f64 * 0.5 - 3.0).collect();
        let mut buf = Vec::new();
        encode_telemetry(&mut buf, 1.25, 3, &fields, &values);
        let mut b = buf.as_slice();
        let mut seen = Vec::new();
        while !b.is_empty() {
            let (tag, wire) = prost::encoding::decode_key(&mut b).unwrap();
            let ctx = prost::encoding::DecodeContext::default();
            if tag == 2 {
                let mut v = 0u32;
                prost::encoding::uint32::merge(wire, &mut v, &mut b, ctx).unwrap();
                seen.push((tag, f64::from(v)));
            } else {
                let mut v = 0f64;
                prost::encoding::double::merge(wire, &mut v, &mut b, ctx).unwrap();
                seen.push((tag, v));
            }
        }
        let mut want = vec![(1, 1.25), (2, 3.0)];
        want.extend(fields.iter().zip(&values).map(|(&f, &v)| (f, v)));
        assert_eq!(seen, want);
    }
}
