//! libFuzzer target: [`shoal_fuzz::ros2_command`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = shoal_fuzz::ros2_command(data);
});
