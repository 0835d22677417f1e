//! libFuzzer target: [`shoal_fuzz::knowledge`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = shoal_fuzz::knowledge(data);
});
