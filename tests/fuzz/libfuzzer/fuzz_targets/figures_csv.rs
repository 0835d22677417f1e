//! libFuzzer target: [`shoal_fuzz::figures_csv`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = shoal_fuzz::figures_csv(data);
});
