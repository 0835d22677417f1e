//! libFuzzer target: [`shoal_fuzz::hosts_toml`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = shoal_fuzz::hosts_toml(data);
});
