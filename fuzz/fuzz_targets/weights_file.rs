//! The weights reader of `models::weights` (the safetensors file inside a weights message or a
//! checkpoint) under [`mindbridge_fuzz::check_weights_file`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mindbridge_fuzz::check_weights_file(data));
