//! libFuzzer target: [`shoal_fuzz::sweep_toml`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = shoal_fuzz::sweep_toml(data);
});
