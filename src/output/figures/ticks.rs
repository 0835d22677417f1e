//! The axes' tick labels of every figure (the paper's, the animation's, the sweep's).

/// An axis tick: plain for moderate values, else scientific.
pub(crate) fn tick(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// A tick of a log axis at `v` log10 units: 1, 2 or 5 times a power of ten where the tick
/// falls on one (within 0.5 %), else no label (plotters spaces a log axis's ticks evenly
/// in log units: 10^0.2 = 1.585 is no value to read).
pub(crate) fn log_tick(v: f64) -> String {
    let decade = libm::floor(v + 0.005);
    let rest = v - decade;
    [(0.0, 1.0), (libm::log10(2.0), 2.0), (libm::log10(5.0), 5.0)]
        .iter()
        .find(|(at, _)| (rest - at).abs() < 0.002)
        .map_or_else(String::new, |&(_, m)| tick(m * libm::pow(10.0, decade)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_axis_names_one_two_and_five_times_its_decades_only() {
        assert_eq!(log_tick(2.0), "100");
        assert_eq!(log_tick(-1.0), "0.1");
        assert_eq!(log_tick(0.3), "2");
        assert_eq!(log_tick(3.7), "5000");
        assert_eq!(log_tick(-2.3), "0.005");
        assert_eq!(log_tick(-4.0), "1.0e-4");
        assert_eq!(log_tick(0.2), "");
        assert_eq!(log_tick(1.8), "");
        assert_eq!(log_tick(2.999_999), "1000");
    }
}
