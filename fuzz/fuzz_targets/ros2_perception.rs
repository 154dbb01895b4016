#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| crosswalk_fuzz_targets::ros2_perception(data));
