//! libFuzzer target: [`shoal_fuzz::resolved_toml`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = shoal_fuzz::resolved_toml(data);
});
