//! The one check every fuzz target makes (fuzz/fuzz_targets/): a decoder on any bytes returns `Ok` or
//! `Err`, never panics; whatever it accepts is the canonical encoding of what it decoded to, and no other
//! decoder accepts it too.

use proto::{
    Limits, Message, Reject, decode_ack, decode_control, decode_experience, decode_report, decode_weights, encode,
    parse_experience,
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
            decode_ack(data, &limits).is_ok(),
        ];
        assert_eq!(accepted.iter().filter(|&&ok| ok).count(), 1, "one input decoded as two message types");
    }
}

/// [`check`] for experience batches, and the in-place reader (`proto::parse_experience`, what the
/// learner runs on every received batch) agrees with the decoder: it reads the same batch from
/// what the decoder accepts, and rejects what it rejects with the same rejection (a malformed
/// input's text aside).
pub fn check_experience(data: &[u8]) {
    check(data, decode_experience);
    let limits = Limits::default();
    match (decode_experience(data, &limits), parse_experience(data, &limits)) {
        (Ok(decoded), Ok(view)) => assert_eq!(view.to_owned(), decoded, "the in-place reader reads another batch"),
        (Err(Reject::Malformed(_)), Err(Reject::Malformed(_))) => {}
        (Err(a), Err(b)) => assert_eq!(a, b, "the in-place reader rejects otherwise"),
        (a, b) => panic!("the decoder says {:?}, the in-place reader {:?}", a.map(|_| ()), b.map(|_| ())),
    }
}

/// The model [`check_weights_file`] loads into: a small Q-network, its architecture text and hash.
pub struct Target {
    pub dqn: models::dqn::Dqn,
    pub arch: String,
    pub hash: String,
}

impl Target {
    pub fn new() -> Target {
        let cfg = models::dqn::DqnConfig { input_dim: 6, hidden: vec![4], ..Default::default() };
        let dqn = models::dqn::Dqn::new(cfg.clone(), tch::Device::Cpu).expect("a small DQN");
        let hash = models::weights::arch_hash(dqn.online_vs(), &cfg.arch());
        Target { dqn, arch: cfg.arch(), hash }
    }

    /// The model's variables, by name, as f64 values (a file's bytes would not do: its metadata is a
    /// hash map, serialised in no fixed order).
    pub fn snapshot(&self) -> Vec<(String, Vec<f64>)> {
        snapshot(self.dqn.online_vs())
    }

    /// The model's weights as a file (metadata version 0).
    pub fn export(&self) -> Vec<u8> {
        let vs = self.dqn.online_vs();
        models::weights::to_bytes(vs, &models::weights::WeightsMeta::new("dqn", vs, &self.arch))
            .expect("exporting the model")
    }
}

impl Default for Target {
    fn default() -> Self {
        Self::new()
    }
}

thread_local! {
    static TARGET: std::cell::RefCell<Target> = std::cell::RefCell::new(Target::new());
}

/// The weights reader on any bytes: `peek_meta` and `from_bytes` return `Ok` or `Err` and never panic;
/// a load that fails leaves the model unchanged; what loads peeks the same and exports and loads again.
/// Because a random edit almost always breaks the checksum, the input is also tried re-signed (its
/// checksum recomputed), so that the checks after it (architecture, names, shapes, dtypes, NaN) see
/// the edits too.
pub fn check_weights_file(data: &[u8]) {
    use models::weights;
    let peeked = weights::peek_meta(data).ok();
    let mut inputs = vec![data.to_vec()];
    if let Some(signed) = resign(data) {
        inputs.push(signed);
    }
    TARGET.with(|t| {
        let t = &mut *t.borrow_mut();
        for (i, bytes) in inputs.iter().enumerate() {
            let before = t.snapshot();
            match weights::from_bytes(t.dqn.online_vs_mut(), bytes, &t.hash) {
                Ok(meta) => {
                    assert_eq!(Some(&meta), weights::peek_meta(bytes).ok().as_ref(), "peek and load disagree");
                    if i == 0 {
                        assert_eq!(peeked.as_ref(), Some(&meta), "peek and load disagree");
                    }
                    if let Ok(again) = weights::to_bytes(t.dqn.online_vs(), &meta) {
                        let reloaded = weights::from_bytes(t.dqn.online_vs_mut(), &again, &t.hash);
                        assert_eq!(reloaded.ok().as_ref(), Some(&meta), "exported weights do not load back");
                    }
                }
                Err(_) => assert!(before == t.snapshot(), "a refused load changed the model"),
            }
        }
    });
}

/// Every variable of `vs`, sorted by name, as f64 values.
pub fn snapshot(vs: &tch::nn::VarStore) -> Vec<(String, Vec<f64>)> {
    let mut vars: Vec<(String, tch::Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars.into_iter()
        .map(|(name, t)| {
            let flat = t.to_kind(tch::Kind::Double).flatten(0, -1);
            (name, Vec::<f64>::try_from(&flat).expect("reading a variable"))
        })
        .collect()
}

/// `data` with its `checksum` metadata recomputed, if it is a safetensors file with metadata.
fn resign(data: &[u8]) -> Option<Vec<u8>> {
    let st = safetensors::SafeTensors::deserialize(data).ok()?;
    let (_, header) = safetensors::SafeTensors::read_metadata(data).ok()?;
    let mut meta: std::collections::BTreeMap<String, String> = header.metadata().clone()?.into_iter().collect();
    let tensors = st.tensors();
    let views: Vec<(&str, safetensors::Dtype, &[usize], &[u8])> =
        tensors.iter().map(|(n, v)| (n.as_str(), v.dtype(), v.shape(), v.data())).collect();
    meta.insert("checksum".into(), models::weights::checksum(&meta, &views));
    safetensors::serialize(tensors.iter().map(|(n, v)| (n.as_str(), v)), Some(meta.into_iter().collect())).ok()
}
