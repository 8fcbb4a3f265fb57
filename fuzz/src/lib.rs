//! The one check every fuzz target makes (fuzz/fuzz_targets/): a decoder on any bytes returns `Ok` or
//! `Err`, never panics; whatever it accepts is the canonical encoding of what it decoded to, and no other
//! decoder accepts it too.

use proto::{
    Limits, Message, Reject, decode_control, decode_experience, decode_report, decode_weights, encode,
};

/// Runs `decode` on `data` and panics (a finding) if an accepted input breaks the rules above.
pub fn check<T: Message>(data: &[u8], decode: fn(&[u8], &Limits) -> Result<T, Reject>) {
    let limits = Limits::default();
    if let Ok(msg) = decode(data, &limits) {
        assert_eq!(encode(&msg), data, "accepted bytes are not the canonical encoding");
        let accepted = [
            decode_experience(data, &limits).is_ok(),
            decode_weights(data, &limits).is_ok(),
            decode_report(data, &limits).is_ok(),
            decode_control(data, &limits).is_ok(),
        ];
        assert_eq!(accepted.iter().filter(|&&ok| ok).count(), 1, "one input decoded as two message types");
    }
}
