#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| crosswalk_controller::fuzz::http_write(data));
