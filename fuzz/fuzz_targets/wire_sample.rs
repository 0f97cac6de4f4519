//! libFuzzer target: `rigidflow::fuzzing::wire_sample` (see src/fuzzing.rs for what it reads).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| rigidflow::fuzzing::wire_sample(data));
