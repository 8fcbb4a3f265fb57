//! `proto::decode_experience` under [`mindbridge_fuzz::check`], and `proto::parse_experience`
//! against it ([`mindbridge_fuzz::check_experience`]).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mindbridge_fuzz::check_experience(data));
