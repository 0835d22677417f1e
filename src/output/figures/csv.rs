//! The CSV files a run directory holds (`telemetry.csv`, `weights_sample.csv`, `links.csv`),
//! read back for the figures (Figs. 4–9, the `links` figure) and the in-memory telemetry
//! ([`crate::output::memory::Memory::from_run`]): every shoal CSV starts with `t_s,agent`,
//! the rest of its columns numbers, and [`CsvTable`] groups its columns by agent.

use std::collections::BTreeMap;
use std::path::Path;

use super::FigureError;

/// A shoal CSV, its columns grouped by agent.
#[derive(Debug, Clone, Default)]
pub struct CsvTable {
    names: Vec<String>,
    by_agent: BTreeMap<u32, Vec<Vec<f64>>>,
}

impl CsvTable {
    /// Parses a shoal CSV (`t_s`, `agent`, numbers…).
    pub fn parse(text: &str, file: &Path) -> Result<Self, FigureError> {
        let bad = |why: String| FigureError::Parse {
            file: file.to_path_buf(),
            why,
        };
        let mut lines = text.lines();
        let header = lines.next().ok_or_else(|| bad("empty file".into()))?;
        let names: Vec<String> = header.split(',').map(str::to_string).collect();
        if names.len() < 2 || names[0] != "t_s" || names[1] != "agent" {
            return Err(bad(format!(
                "header {header:?} does not start with t_s,agent"
            )));
        }
        let mut by_agent: BTreeMap<u32, Vec<Vec<f64>>> = BTreeMap::new();
        for (i, line) in lines.enumerate() {
            let mut f = line.split(',');
            let mut values = Vec::with_capacity(names.len());
            for v in f.by_ref() {
                values.push(
                    v.parse::<f64>()
                        .map_err(|_| bad(format!("line {}: {v:?} is not a number", i + 2)))?,
                );
            }
            if values.len() != names.len() {
                // A run stopped mid-row leaves a partial last line: ignore only that one.
                if text.lines().count() == i + 2 {
                    break;
                }
                return Err(bad(format!(
                    "line {}: {} values for {} columns",
                    i + 2,
                    values.len(),
                    names.len()
                )));
            }
            let agent = values[1] as u32;
            let cols = by_agent
                .entry(agent)
                .or_insert_with(|| vec![Vec::new(); names.len()]);
            for (c, v) in cols.iter_mut().zip(values) {
                c.push(v);
            }
        }
        Ok(Self { names, by_agent })
    }

    /// Column `name` of agent `agent` (empty if absent).
    pub fn col(&self, agent: u32, name: &str) -> &[f64] {
        let Some(c) = self.names.iter().position(|n| n == name) else {
            return &[];
        };
        self.by_agent.get(&agent).map_or(&[], |cols| &cols[c])
    }

    /// The column names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The agents present.
    pub fn agents(&self) -> Vec<u32> {
        self.by_agent.keys().copied().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_errors_name_the_file_and_line() {
        let f = Path::new("run/telemetry.csv");
        let c = CsvTable::parse("t_s,agent,x\n0,1,2\n0,2,3\n0.1,1,4\n", f).unwrap();
        assert_eq!(c.agents(), vec![1, 2]);
        assert_eq!(c.col(1, "x"), &[2.0, 4.0]);
        assert!(c.col(1, "nope").is_empty());
        let e = CsvTable::parse("t_s,agent,x\n0,1,oops\n", f)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("run/telemetry.csv") && e.contains("line 2"),
            "{e}"
        );
        let e = CsvTable::parse("a,b\n", f).unwrap_err().to_string();
        assert!(e.contains("t_s,agent"), "{e}");
        // A run stopped mid-row: the partial last line is ignored, a partial earlier one is not.
        assert_eq!(
            CsvTable::parse("t_s,agent,x\n0,1,2\n0.1,1", f)
                .unwrap()
                .col(1, "x"),
            &[2.0]
        );
        assert!(CsvTable::parse("t_s,agent,x\n0,1\n0.1,1,2\n", f).is_err());
    }
}
