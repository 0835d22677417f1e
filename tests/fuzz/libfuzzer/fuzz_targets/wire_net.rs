//! libFuzzer target: [`shoal_fuzz::wire_net`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = shoal_fuzz::wire_net(data);
});
