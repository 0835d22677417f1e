//! Writes every target's seeds into its corpus (`corpus/<target>/seed-<name>`):
//! `cargo run --release -p shoal-fuzz --features hosts --example seeds`.

fn main() -> std::io::Result<()> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("libfuzzer/corpus");
    for (target, name, bytes) in shoal_fuzz::seeds() {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join(format!("seed-{name}")), bytes)?;
    }
    Ok(())
}
