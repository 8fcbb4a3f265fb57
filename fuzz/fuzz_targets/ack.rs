//! `proto::decode_ack` under [`mindbridge_fuzz::check`].
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| mindbridge_fuzz::check(data, proto::decode_ack));
