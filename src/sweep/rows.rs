//! A benchmark document's statistics ([`super::benchmark`], [`super::least`]): the runs of
//! a sweep by table and row of its `[benchmark]`, and a cell's mean with its 95 %
//! confidence interval (Student's t).

use std::fmt::Write as _;

use super::spec::{BenchmarkSpec, Sweep};
use super::table::RunResult;

/// Student's t quantile t₀.₉₇₅ with `df` degrees of freedom: the table for 1..=30, then the
/// Cornish–Fisher expansion about z₀.₉₇₅ = 1.959964 (within 1e-4 there).
pub fn t975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        _ => {
            let (z, n) = (1.959_964f64, df as f64);
            let (z3, z5) = (z * z * z, z * z * z * z * z);
            z + (z3 + z) / (4.0 * n) + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * n * n)
        }
    }
}

/// Mean and 95 % half-width of `v` (half-width NaN with fewer than two values).
pub fn mean_ci(v: &[f64]) -> (f64, f64) {
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, f64::NAN);
    }
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
    (mean, t975(n - 1) * (var / n as f64).sqrt())
}

/// Three significant digits, in scientific notation outside [0.01, 10⁴).
pub(super) fn sig(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if !(1e-2..1e4).contains(&a) {
        format!("{v:.2e}")
    } else {
        let decimals = (2 - libm::floor(libm::log10(a)) as i32).max(0) as usize;
        format!("{v:.decimals$}")
    }
}

/// A cell: `mean ± hw` over the finite values, and how many were not finite.
pub(super) fn cell(vals: &[f64]) -> String {
    let finite: Vec<f64> = vals.iter().copied().filter(|v| v.is_finite()).collect();
    let never = vals.len() - finite.len();
    let mut s = match finite.len() {
        0 if never > 0 => return "∞".into(),
        0 => return "–".into(),
        1 => sig(finite[0]),
        _ => {
            let (m, hw) = mean_ci(&finite);
            format!("{} ± {}", sig(m), sig(hw))
        }
    };
    if never > 0 {
        let _ = write!(s, " ({never} ∞)");
    }
    s
}

/// One table: its name, and its rows (name, runs).
pub(super) struct Table<'a> {
    pub(super) name: String,
    pub(super) rows: Vec<(String, Vec<&'a RunResult>)>,
}

/// The tables of `outcomes` by `spec` (in order of first appearance).
pub(super) fn tables<'a>(
    sweep: &Sweep,
    spec: &BenchmarkSpec,
    outcomes: &'a [RunResult],
) -> Vec<Table<'a>> {
    let pos = |key: &str| {
        sweep
            .axes
            .iter()
            .position(|a| a.key == key)
            .expect("checked")
    };
    let t = spec.tables.as_deref().map(pos);
    let rows: Vec<usize> = spec.rows.iter().map(|r| pos(r)).collect();
    let mut out: Vec<Table> = Vec::new();
    for o in outcomes {
        let name = t.map_or_else(|| sweep.name.clone(), |t| o.params[t].clone());
        // (An empty value, a `label` that names only some rows, adds nothing.)
        let row = rows
            .iter()
            .map(|&r| o.params[r].clone())
            .filter(|v| !v.is_empty())
            .collect::<Vec<_>>()
            .join(", ");
        let table = match out.iter_mut().position(|x| x.name == name) {
            Some(i) => &mut out[i],
            None => {
                out.push(Table {
                    name,
                    rows: Vec::new(),
                });
                out.last_mut().expect("pushed")
            }
        };
        match table.rows.iter_mut().find(|(r, _)| *r == row) {
            Some((_, runs)) => runs.push(o),
            None => table.rows.push((row, vec![o])),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_confidence_interval_is_students() {
        // n = 10 values 1..=10: mean 5.5, s = 3.0277, t(9) = 2.262: hw = 2.166.
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        let (m, hw) = mean_ci(&v);
        assert_eq!(m, 5.5);
        assert!(
            (hw - 2.262 * 3.027_650_354 / 10f64.sqrt()).abs() < 1e-9,
            "{hw}"
        );
        assert!(mean_ci(&[2.0]).1.is_nan());
        // The expansion continues the table.
        assert!((t975(31) - 2.040).abs() < 2e-3, "{}", t975(31));
        assert!((t975(120) - 1.980).abs() < 1e-3, "{}", t975(120));
        assert!(t975(10_000) > 1.96 && t975(10_000) < 1.961);
    }

    #[test]
    fn a_cell_counts_what_never_settled_and_shows_three_digits() {
        assert_eq!(cell(&[1.0, 1.0]), "1.00 ± 0");
        assert_eq!(cell(&[f64::INFINITY, f64::INFINITY]), "∞");
        assert_eq!(cell(&[]), "–");
        assert_eq!(cell(&[0.123, f64::INFINITY]), "0.123 (1 ∞)");
        assert_eq!(sig(123456.0), "1.23e5");
        assert_eq!(sig(32469.0), "3.25e4");
        assert_eq!(sig(12.3456), "12.3");
        assert_eq!(sig(0.001234), "1.23e-3");
    }
}
