//! `cargo run --release -p shoal-example-custom-law -- [DURATION_S]`: the paper's scenario
//! under a law of one's own ([`shoal_example_custom_law::IntegralBackstepping`]), its files
//! in `runs/custom-law`.

use std::sync::Arc;

use shoal_example_custom_law::{IntegralBackstepping, run};

fn main() -> anyhow::Result<()> {
    let duration_s = match std::env::args().nth(1) {
        Some(a) => a
            .parse()
            .map_err(|e| anyhow::anyhow!("DURATION_S {a:?}: {e}"))?,
        None => 60.0,
    };
    let law = IntegralBackstepping {
        k: [1440.0, 1200.0, 1200.0],
        lambda: 800.0,
        mu: 1000.0,
        speed: 150.0,
    };
    let summary = run(Arc::new(law), duration_s, "runs/custom-law".as_ref())?;
    for a in &summary.agents {
        println!("agent {}: tracking RMS {:.4} m", a.id, a.tracking_rms_m);
    }
    Ok(())
}
