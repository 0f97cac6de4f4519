//! libFuzzer target: `rigidflow::fuzzing::image_payload` (see src/fuzzing.rs for what it reads).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| rigidflow::fuzzing::image_payload(data));
