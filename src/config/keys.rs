//! Key paths into a TOML document: `vehicles[2].mass_kg`, `channel.loss`, `controller.k1`,
//! the names that `supervisor sweep`'s axes and `[set]`, `--set` and the Python package's
//! `set={...}` use to change one value of a scenario or a topology file. [`set_path`] puts a
//! value at a path (tables on the way are created; an integer becomes a float where the
//! key holds one; `[*]` is every element of a list, none of an empty one:
//! `vehicles[*].tau_limit`), [`scenario_of`] reads the result back as a scenario, so that an unknown
//! key or a value of the wrong type is refused by the scenario's own `deny_unknown_fields`
//! and validation, named.

use serde::Deserialize;
use toml::Value;

use crate::config::scenario::Scenario;

/// A key path or value that cannot be set, named (e.g. `vehicles` has 5 entries, no [7]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct KeyError(pub String);

/// A path's segments: `vehicles[2].mass_kg` → key, index, key.
#[derive(Debug, Clone, PartialEq)]
enum Seg {
    Key(String),
    Index(usize),
    /// `[*]`: every element.
    All,
}

fn segments(path: &str) -> Result<Vec<Seg>, KeyError> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let (name, mut rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        if name.is_empty() {
            return Err(KeyError(format!(
                "`{path}` is not a key path (an empty name)"
            )));
        }
        out.push(Seg::Key(name.to_string()));
        while !rest.is_empty() {
            let close = rest
                .find(']')
                .filter(|_| rest.starts_with('['))
                .ok_or_else(|| KeyError(format!("`{path}`: an index is written [n]")))?;
            if &rest[1..close] == "*" {
                out.push(Seg::All);
            } else {
                let i = rest[1..close].parse::<usize>().map_err(|_| {
                    KeyError(format!("`{path}`: {:?} is not an index", &rest[1..close]))
                })?;
                out.push(Seg::Index(i));
            }
            rest = &rest[close + 1..];
        }
    }
    Ok(out)
}

/// A value to put where `old` was: integers become floats where the key holds a float
/// (so `[1, 2]` works for a float key), element by element in arrays.
fn coerce(new: Value, old: Option<&Value>) -> Value {
    match (new, old) {
        (Value::Integer(i), Some(Value::Float(_))) => Value::Float(i as f64),
        (Value::Array(a), Some(Value::Array(o))) if !o.is_empty() => Value::Array(
            a.into_iter()
                .enumerate()
                .map(|(k, v)| coerce(v, o.get(k).or(o.first())))
                .collect(),
        ),
        (v, _) => v,
    }
}

/// Sets the key at `path` of `root` to `v` (tables on the way are created; arrays must
/// have the element).
pub fn set_path(root: &mut Value, path: &str, v: Value) -> Result<(), KeyError> {
    set_segs(root, &segments(path)?, String::new(), v)
}

/// [`set_path`] of the segments `segs` below `cur`, reached by `walked`.
fn set_segs(cur: &mut Value, segs: &[Seg], walked: String, v: Value) -> Result<(), KeyError> {
    let (mut cur, mut walked) = (cur, walked);
    for (n, seg) in segs.iter().enumerate() {
        let last = n + 1 == segs.len();
        match seg {
            Seg::Key(k) => {
                let Value::Table(t) = cur else {
                    return Err(KeyError(format!(
                        "`{walked}` is not a table, it has no key `{k}`"
                    )));
                };
                if !walked.is_empty() {
                    walked.push('.');
                }
                walked.push_str(k);
                if last {
                    let v = coerce(v, t.get(k));
                    t.insert(k.clone(), v);
                    return Ok(());
                }
                cur = t
                    .entry(k.clone())
                    .or_insert_with(|| Value::Table(toml::Table::new()));
            }
            Seg::Index(i) => {
                let Value::Array(a) = cur else {
                    return Err(KeyError(format!(
                        "`{walked}` is not a list, it has no [{i}]"
                    )));
                };
                let len = a.len();
                let Some(slot) = a.get_mut(*i) else {
                    return Err(KeyError(format!("`{walked}` has {len} entries, no [{i}]")));
                };
                walked.push_str(&format!("[{i}]"));
                if last {
                    *slot = coerce(v, Some(slot));
                    return Ok(());
                }
                cur = slot;
            }
            Seg::All => {
                let Value::Array(a) = cur else {
                    return Err(KeyError(format!("`{walked}` is not a list, it has no [*]")));
                };
                for (i, slot) in a.iter_mut().enumerate() {
                    let here = format!("{walked}[{i}]");
                    if last {
                        *slot = coerce(v.clone(), Some(slot));
                    } else {
                        set_segs(slot, &segs[n + 1..], here, v.clone())?;
                    }
                }
                return Ok(());
            }
        }
    }
    Ok(())
}

/// Every number at `path` of `root`: one (concrete path, value) per element a `[*]` stands
/// for, in order; refused, named, where the path is missing or holds anything but a number
/// (an integer is read as a float).
pub fn leaves(root: &Value, path: &str) -> Result<Vec<(String, f64)>, KeyError> {
    let mut out = Vec::new();
    leaves_of(root, &segments(path)?, String::new(), &mut out)?;
    Ok(out)
}

fn leaves_of(
    cur: &Value,
    segs: &[Seg],
    walked: String,
    out: &mut Vec<(String, f64)>,
) -> Result<(), KeyError> {
    let Some((seg, rest)) = segs.split_first() else {
        return match cur {
            Value::Float(f) => {
                out.push((walked, *f));
                Ok(())
            }
            Value::Integer(i) => {
                out.push((walked, *i as f64));
                Ok(())
            }
            other => Err(KeyError(format!(
                "`{walked}` is {}, not a number",
                other.type_str()
            ))),
        };
    };
    match seg {
        Seg::Key(k) => {
            let next = match cur {
                Value::Table(t) => t.get(k),
                _ => None,
            };
            let here = if walked.is_empty() {
                k.clone()
            } else {
                format!("{walked}.{k}")
            };
            let next = next.ok_or_else(|| KeyError(format!("`{here}`: no such key")))?;
            leaves_of(next, rest, here, out)
        }
        Seg::Index(i) => {
            let Value::Array(a) = cur else {
                return Err(KeyError(format!(
                    "`{walked}` is not a list, it has no [{i}]"
                )));
            };
            let next = a
                .get(*i)
                .ok_or_else(|| KeyError(format!("`{walked}` has {} entries, no [{i}]", a.len())))?;
            leaves_of(next, rest, format!("{walked}[{i}]"), out)
        }
        Seg::All => {
            let Value::Array(a) = cur else {
                return Err(KeyError(format!("`{walked}` is not a list, it has no [*]")));
            };
            for (i, next) in a.iter().enumerate() {
                leaves_of(next, rest, format!("{walked}[{i}]"), out)?;
            }
            Ok(())
        }
    }
}

/// The scenario a TOML value with overrides describes.
pub fn scenario_of(v: Value) -> Result<Scenario, KeyError> {
    Scenario::deserialize(v).map_err(|e| {
        KeyError(format!(
            "not a valid scenario key or value: {}",
            e.to_string().trim_end()
        ))
    })
}

/// `KEY=VALUE` as `--set` takes it: the key path before the first `=`, the value after it
/// as a TOML value (`0.3`, `true`, `[1, 2]`, `"text"`, `{ x = 1 }`), or, if it is not one,
/// as the string it is (`acoustic`). Only the form is checked here; [`set_path`] and the
/// scenario's validation check the key and the value, as for a sweep's and Python's `set`.
pub fn assignment(text: &str) -> Result<(String, Value), KeyError> {
    let Some((key, value)) = text.split_once('=') else {
        return Err(KeyError(format!(
            "`{text}` is not KEY=VALUE (e.g. channel.loss=0.3)"
        )));
    };
    let key = key.trim();
    segments(key)?;
    let value = value.trim();
    if value.is_empty() {
        return Err(KeyError(format!("`{text}`: {key} is given no value")));
    }
    let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"));
    Ok((
        key.to_string(),
        parsed.unwrap_or_else(|| Value::String(value.to_string())),
    ))
}

/// A value as a sweep shows it (its TOML form, floats with their point, so a CSV reader
/// types the column as written; strings without quotes).
pub fn show(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Float(f) => ryu::Buffer::new().format(*f).to_string(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_reach_into_tables_and_lists_and_integers_become_floats() {
        let mut v = Value::try_from(Scenario::paper()).unwrap();
        set_path(&mut v, "vehicles[2].mass_kg", Value::Integer(21)).unwrap();
        set_path(
            &mut v,
            "controller.k1",
            toml::from_str::<toml::Table>("a = [1, 2, 3]").unwrap()["a"].clone(),
        )
        .unwrap();
        set_path(&mut v, "fleet.spacing_m", Value::Float(3.0)).unwrap();
        let s = Scenario::deserialize(v.clone()).unwrap();
        assert_eq!(s.vehicles[2].mass_kg, 21.0);
        assert_eq!(s.controller.k1, [1.0, 2.0, 3.0]);
        assert_eq!(s.fleet.unwrap().spacing_m, 3.0);
        assert!(
            set_path(&mut v, "name.x", Value::Integer(1))
                .unwrap_err()
                .to_string()
                .contains("`name` is not a table")
        );
        assert!(
            set_path(&mut v, "vehicles[x]", Value::Integer(1))
                .unwrap_err()
                .to_string()
                .contains("is not an index")
        );
        assert!(set_path(&mut v, "a..b", Value::Integer(1)).is_err());
    }

    #[test]
    fn a_star_sets_every_element_and_none_of_an_empty_list() {
        let mut v = Value::try_from(Scenario::paper()).unwrap();
        let limit = toml::from_str::<toml::Table>("a = [3, 2, 1]").unwrap()["a"].clone();
        set_path(&mut v, "vehicles[*].tau_limit", limit.clone()).unwrap();
        let s = Scenario::deserialize(v).unwrap();
        assert!(
            s.vehicles
                .iter()
                .all(|x| x.tau_limit == Some([3.0, 2.0, 1.0]))
        );
        let mut empty = Value::try_from(Scenario::paper()).unwrap();
        empty.as_table_mut().unwrap()["vehicles"] = Value::Array(Vec::new());
        set_path(&mut empty, "vehicles[*].tau_limit", limit.clone()).unwrap();
        assert_eq!(empty["vehicles"], Value::Array(Vec::new()));
        assert!(
            set_path(&mut empty, "seed[*]", limit)
                .unwrap_err()
                .to_string()
                .contains("`seed` is not a list, it has no [*]")
        );
    }

    #[test]
    fn an_assignment_is_a_key_path_and_a_toml_value_or_a_word() {
        let a = |t: &str| assignment(t).unwrap();
        assert_eq!(
            a("channel.loss=0.3"),
            ("channel.loss".into(), Value::Float(0.3))
        );
        assert_eq!(a(" seed = 7 "), ("seed".into(), Value::Integer(7)));
        assert_eq!(
            a("channel.model=acoustic").1,
            Value::String("acoustic".into())
        );
        assert_eq!(a("name=\"a b\"").1, Value::String("a b".into()));
        assert_eq!(a("a=[1, 2]").1.as_array().map(Vec::len), Some(2));
        assert_eq!(a("x=a=b").1, Value::String("a=b".into()));
        for bad in ["channel.loss", "=0.3", "channel.loss=", "a..b=1", "v[x]=1"] {
            assert!(assignment(bad).is_err(), "{bad}");
        }
    }
}
