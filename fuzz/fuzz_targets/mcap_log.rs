//! libFuzzer target: `rigidflow::fuzzing::mcap_log` (see src/fuzzing.rs for what it reads).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| rigidflow::fuzzing::mcap_log(data));
