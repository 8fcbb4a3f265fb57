//! Weights I/O: a model's [`nn::VarStore`] as safetensors bytes, in memory and on disk (SPEC §6).
//!
//! The same bytes travel on `weights/<model>` and sit in checkpoints, and Python's `safetensors` reads
//! them. Tensors keep their variable names and dtypes (little-endian, C order, copied to the CPU first);
//! the safetensors string metadata carries:
//!
//! | key        | value                                                                       |
//! |------------|-----------------------------------------------------------------------------|
//! | `format`   | `mindbridge-weights`                                                        |
//! | `schema`   | `1` ([`SCHEMA`])                                                            |
//! | `model`    | the model's name, e.g. `world_model`, `dqn`                                 |
//! | `version`  | weights version (u64, decimal)                                              |
//! | `step`     | training step the weights come from (u64, decimal)                          |
//! | `arch`     | [`arch_hash`] of the model: a weights file only loads into the same network |
//! | `config`   | optional: the model config as JSON, for humans and tools                    |
//! | `checksum` | `sha256:<hex>` over everything else, see [`checksum`]                       |
//!
//! Why a checksum when safetensors has none: weights arrive from the network and from disks, and a flipped
//! bit in a float is still a valid file. With the checksum every damaged file is an error, never silently
//! different weights. Why loading validates everything before copying anything: a rejected file leaves the
//! model exactly as it was, so an actor keeps acting on its last good weights.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, Metadata, SafeTensors, View};
use sha2::{Digest, Sha256};
use tch::{Device, Kind, Tensor, nn};

#[cfg(target_endian = "big")]
compile_error!(
    "weights I/O copies tensor memory as little-endian safetensors data: big-endian hosts are unsupported"
);

/// Value of the `format` metadata key.
pub const FORMAT: &str = "mindbridge-weights";
/// Metadata schema version this build writes and reads.
pub const SCHEMA: u32 = 1;

/// What travels beside the tensors.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WeightsMeta {
    /// Model name, e.g. `world_model`.
    pub model: String,
    /// Weights version (the learner counts broadcasts).
    pub version: u64,
    /// Training step of the weights.
    pub step: u64,
    /// Architecture hash, as [`arch_hash`] returns it (64 lowercase hex digits).
    pub arch: String,
    /// Optional model config as JSON.
    pub config: Option<String>,
}

impl WeightsMeta {
    /// Metadata for `vs` of model `model` at version and step 0, with `arch` hashed by [`arch_hash`].
    pub fn new(model: &str, vs: &nn::VarStore, arch: &str) -> Self {
        Self { model: model.into(), version: 0, step: 0, arch: arch_hash(vs, arch), config: None }
    }
}

/// Why weights could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The bytes are not a readable safetensors file (truncated, damaged or something else entirely).
    #[error("weights bytes are corrupt or truncated ({0}): fetch or copy them again")]
    Corrupt(String),
    /// A readable safetensors file, but not mindbridge weights of a known schema.
    #[error("not mindbridge weights: {0}")]
    NotWeights(String),
    /// The checksum does not match the content.
    #[error(
        "weights of model {model:?} fail their checksum (stored {stored}, computed {computed}): the bytes were \
         damaged in transit or on disk; fetch or copy them again"
    )]
    Checksum { model: String, stored: String, computed: String },
    /// The weights were made for another architecture. `found_config` is the `config` the weights
    /// carry (e.g. `dqn v1 D=136 A=4 hidden=[256, 256]`), which names the shapes the hashes hide.
    #[error(
        "weights of model {model:?} have architecture {found}{}, but this model is {expected}: they come from \
         a model with other layers or another config; rebuild the model with the config that made them",
        made_by(.found_config)
    )]
    ArchMismatch { model: String, found: String, expected: String, found_config: Option<String> },
    /// The tensors do not fit the model's variables (names, shapes, dtypes) or hold non-finite values.
    #[error("weights of model {model:?} do not fit: {problem}")]
    Tensors { model: String, problem: String },
    /// A caller error (bad metadata to write, an expected arch that is no hash).
    #[error("invalid weights request: {0}")]
    Invalid(String),
    /// libtorch failed while copying tensors.
    #[error("libtorch failed on weights: {0}")]
    Tch(#[from] tch::TchError),
    /// Reading or writing a weights file failed.
    #[error("cannot {action} weights file {}: {source}", path.display())]
    Io { action: &'static str, path: PathBuf, source: std::io::Error },
    /// The content of a weights file was rejected.
    #[error("weights file {}: {source}", path.display())]
    File { path: PathBuf, source: Box<WeightsError> },
}

/// The file a model's weights are saved in, wherever a folder holds them (a `models pretrain`
/// output, a checkpoint): `world_model.safetensors`, `bridge.safetensors`, `dqn.safetensors`.
pub fn file_name(model: proto::ModelId) -> String {
    format!("{model}.safetensors")
}

/// The two models a pre-trained folder (`models pretrain`'s output, phase 1) holds, and which it
/// is complete without the report.
pub const PRETRAINED: [proto::ModelId; 2] = [proto::ModelId::WorldModel, proto::ModelId::Bridge];

/// Architecture hash: sha256 (lowercase hex) of the text
///
/// ```text
/// mindbridge-arch-v1
/// <name>\t<dtype>\t<d0,d1,…>      one line per variable, sorted by name; dtype as safetensors names it
/// arch\t<arch>
/// ```
///
/// where `arch` is the caller's architecture string (e.g. the model config as JSON), so two models with
/// the same variable shapes but different configs (α, activation, …) still differ.
pub fn arch_hash(vs: &nn::VarStore, arch: &str) -> String {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let mut text = String::from("mindbridge-arch-v1\n");
    for (name, t) in &vars {
        text += &format!("{name}\t{}\t{}\n", dtype_name(t.kind()), join_dims(&t.size()));
    }
    text += "arch\t";
    text += arch;
    hex(&Sha256::digest(text.as_bytes()))
}

/// Serialises every variable of `vs` with `meta` as safetensors bytes.
pub fn to_bytes(vs: &nn::VarStore, meta: &WeightsMeta) -> Result<Vec<u8>, WeightsError> {
    if meta.model.is_empty() {
        return Err(WeightsError::Invalid("the model name is empty".into()));
    }
    check_hash("meta.arch", &meta.arch)?;
    let mut tensors = Vec::new();
    for (name, var) in vs.variables() {
        let kind = var.kind();
        let dtype = dtype_of(kind).ok_or_else(|| WeightsError::Tensors {
            model: meta.model.clone(),
            problem: format!("variable {name} has kind {kind:?}, which safetensors cannot store"),
        })?;
        let cpu = var.detach().to_device(Device::Cpu).contiguous();
        if is_float(kind) && !bool::try_from(cpu.isfinite().all())? {
            return Err(WeightsError::Tensors {
                model: meta.model.clone(),
                problem: format!("variable {name} holds NaN or infinite values; refusing to write them"),
            });
        }
        let mut data = vec![0u8; cpu.numel() * kind.elt_size_in_bytes()];
        cpu.f_copy_data_u8(&mut data, cpu.numel())?;
        let shape = cpu.size().iter().map(|&d| d as usize).collect();
        tensors.push((name, Owned { dtype, shape, data }));
    }
    let mut map = BTreeMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("schema".to_string(), SCHEMA.to_string()),
        ("model".to_string(), meta.model.clone()),
        ("version".to_string(), meta.version.to_string()),
        ("step".to_string(), meta.step.to_string()),
        ("arch".to_string(), meta.arch.clone()),
    ]);
    if let Some(config) = &meta.config {
        map.insert("config".into(), config.clone());
    }
    let views: Vec<(&str, Dtype, &[usize], &[u8])> =
        tensors.iter().map(|(n, t)| (n.as_str(), t.dtype, t.shape.as_slice(), t.data.as_slice())).collect();
    let sum = checksum(&map, &views);
    map.insert("checksum".into(), sum);
    safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(map.into_iter().collect()))
        .map_err(|e| WeightsError::Invalid(format!("safetensors refused to serialise: {e}")))
}

/// Reads only the metadata of weights bytes (the checksum is verified, no tensor is built).
pub fn peek_meta(bytes: &[u8]) -> Result<WeightsMeta, WeightsError> {
    Parsed::new(bytes).map(|p| p.meta)
}

/// Loads weights bytes into the existing variables of `vs` (no gradient recorded) and returns their
/// metadata. `expect_arch` is [`arch_hash`] of the receiving model. Everything is validated before the
/// first copy: on any error `vs` is unchanged.
pub fn from_bytes(
    vs: &mut nn::VarStore,
    bytes: &[u8],
    expect_arch: &str,
) -> Result<WeightsMeta, WeightsError> {
    check_hash("expect_arch", expect_arch)?;
    let parsed = Parsed::new(bytes)?;
    let model = parsed.meta.model.clone();
    if parsed.meta.arch != expect_arch {
        return Err(WeightsError::ArchMismatch {
            model,
            found: parsed.meta.arch,
            expected: expect_arch.into(),
            found_config: parsed.meta.config,
        });
    }
    let mismatch = |problem: String| WeightsError::Tensors { model: model.clone(), problem };
    let vars = vs.variables();
    let mut missing: Vec<&str> =
        vars.keys().filter(|k| !parsed.tensors.contains_key(*k)).map(|k| k.as_str()).collect();
    let mut extra: Vec<&str> =
        parsed.tensors.keys().filter(|k| !vars.contains_key(*k)).map(|k| k.as_str()).collect();
    if !missing.is_empty() || !extra.is_empty() {
        missing.sort_unstable();
        extra.sort_unstable();
        return Err(mismatch(format!("missing variables {missing:?}, unexpected tensors {extra:?}")));
    }
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort_unstable();
    let mut misfits = Vec::new();
    for &name in &names {
        let (var, (dtype, shape, _)) = (&vars[name], &parsed.tensors[name]);
        let want_shape: Vec<usize> = var.size().iter().map(|&d| d as usize).collect();
        let want_dtype = dtype_name(var.kind());
        if *shape != want_shape || format!("{dtype:?}") != want_dtype {
            misfits.push(format!(
                "{name} is {dtype:?} {shape:?} in the weights but {want_dtype} {want_shape:?} in the model"
            ));
        }
    }
    if !misfits.is_empty() {
        return Err(mismatch(misfits.join("; ")));
    }
    let mut loaded = Vec::with_capacity(vars.len());
    for &name in &names {
        let (var, (_, shape, data)) = (&vars[name], &parsed.tensors[name]);
        let kind = var.kind();
        let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
        // safetensors checked that the offsets match dtype and shape; from_data_size trusts the length.
        if data.len() != var.numel() * kind.elt_size_in_bytes() {
            return Err(mismatch(format!("{name} has {} data bytes for its shape {shape:?}", data.len())));
        }
        let t = Tensor::f_from_data_size(data, &dims, kind)?;
        if is_float(kind) && !bool::try_from(t.isfinite().all())? {
            return Err(mismatch(format!("{name} holds NaN or infinite values")));
        }
        loaded.push((var, t));
    }
    tch::no_grad(|| -> Result<(), tch::TchError> {
        for (var, t) in loaded {
            var.shallow_clone().f_copy_(&t.to_device(var.device()))?;
        }
        Ok(())
    })?;
    Ok(parsed.meta)
}

/// Writes [`to_bytes`] to `path` with [`fsio::write_atomic`], so a reader never sees half a file.
pub fn save_file(vs: &nn::VarStore, meta: &WeightsMeta, path: impl AsRef<Path>) -> Result<(), WeightsError> {
    let path = path.as_ref();
    let bytes = to_bytes(vs, meta).map_err(|e| in_file(path, e))?;
    fsio::write_atomic(path, &bytes).map_err(|source| WeightsError::Io {
        action: "write",
        path: path.into(),
        source,
    })
}

/// Reads a weights file written by [`save_file`] into `vs`, as [`from_bytes`] does.
pub fn load_file(
    vs: &mut nn::VarStore,
    path: impl AsRef<Path>,
    expect_arch: &str,
) -> Result<WeightsMeta, WeightsError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| WeightsError::Io {
        action: "read",
        path: path.into(),
        source,
    })?;
    from_bytes(vs, &bytes, expect_arch).map_err(|e| in_file(path, e))
}

/// The `checksum` value: `sha256:<hex>` over, with every string and byte run prefixed by its length as a
/// little-endian u64 (`|x|` below),
///
/// * each metadata entry but `checksum`, sorted by key: `|key| key |value| value`, then
/// * each tensor, sorted by name: `|name| name |dtype| dtype ndim d0 d1 … |data| data` (ndim and the
///   dims as little-endian u64; dtype as safetensors names it, e.g. `F32`).
pub fn checksum(meta: &BTreeMap<String, String>, tensors: &[(&str, Dtype, &[usize], &[u8])]) -> String {
    fn put(h: &mut Sha256, bytes: &[u8]) {
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(bytes);
    }
    let mut h = Sha256::new();
    for (k, v) in meta.iter().filter(|(k, _)| *k != "checksum") {
        put(&mut h, k.as_bytes());
        put(&mut h, v.as_bytes());
    }
    let mut tensors = tensors.to_vec();
    tensors.sort_by(|a, b| a.0.cmp(b.0));
    for (name, dtype, shape, data) in tensors {
        put(&mut h, name.as_bytes());
        put(&mut h, format!("{dtype:?}").as_bytes());
        h.update((shape.len() as u64).to_le_bytes());
        for &d in shape {
            h.update((d as u64).to_le_bytes());
        }
        put(&mut h, data);
    }
    format!("sha256:{}", hex(&h.finalize()))
}

type TensorEntry<'a> = (Dtype, Vec<usize>, &'a [u8]);

/// Validated content of weights bytes: metadata checked, checksum verified.
struct Parsed<'a> {
    meta: WeightsMeta,
    tensors: HashMap<String, TensorEntry<'a>>,
}

impl<'a> Parsed<'a> {
    fn new(bytes: &'a [u8]) -> Result<Self, WeightsError> {
        let (n, header): (usize, Metadata) =
            SafeTensors::read_metadata(bytes).map_err(|e| WeightsError::Corrupt(e.to_string()))?;
        // read_metadata checked that the offsets tile bytes[8 + n..] exactly.
        let data = &bytes[8 + n..];
        let map: BTreeMap<String, String> = header
            .metadata()
            .clone()
            .ok_or_else(|| WeightsError::NotWeights("no metadata".into()))?
            .into_iter()
            .collect();
        let get = |key: &str| {
            map.get(key).ok_or_else(|| WeightsError::NotWeights(format!("the metadata has no {key:?} key")))
        };
        if get("format")? != FORMAT {
            return Err(WeightsError::NotWeights(format!("format is {:?}, not {FORMAT:?}", map["format"])));
        }
        if get("schema")? != &SCHEMA.to_string() {
            return Err(WeightsError::NotWeights(format!(
                "schema {:?}, but this build reads schema {SCHEMA}: use a matching mindbridge build",
                map["schema"]
            )));
        }
        let model = get("model")?.clone();
        let tensors: HashMap<String, TensorEntry<'a>> = header
            .tensors()
            .into_iter()
            .map(|(name, info)| {
                let (s, e) = info.data_offsets;
                (name, (info.dtype, info.shape.clone(), &data[s..e]))
            })
            .collect();
        let views: Vec<(&str, Dtype, &[usize], &[u8])> =
            tensors.iter().map(|(n, (d, s, b))| (n.as_str(), *d, s.as_slice(), *b)).collect();
        let computed = checksum(&map, &views);
        let stored = get("checksum")?;
        if *stored != computed {
            return Err(WeightsError::Checksum { model, stored: stored.clone(), computed });
        }
        let number = |key: &str| {
            get(key)?
                .parse::<u64>()
                .map_err(|_| WeightsError::NotWeights(format!("{key} {:?} is no u64", map[key])))
        };
        let meta = WeightsMeta {
            version: number("version")?,
            step: number("step")?,
            arch: get("arch")?.clone(),
            config: map.get("config").cloned(),
            model,
        };
        Ok(Self { meta, tensors })
    }
}

/// An owned tensor copy on the CPU, ready for safetensors.
struct Owned {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for &Owned {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        (&self.data[..]).into()
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

fn dtype_of(kind: Kind) -> Option<Dtype> {
    Some(match kind {
        Kind::Bool => Dtype::BOOL,
        Kind::Uint8 => Dtype::U8,
        Kind::Int8 => Dtype::I8,
        Kind::Int16 => Dtype::I16,
        Kind::Int => Dtype::I32,
        Kind::Int64 => Dtype::I64,
        Kind::BFloat16 => Dtype::BF16,
        Kind::Half => Dtype::F16,
        Kind::Float => Dtype::F32,
        Kind::Double => Dtype::F64,
        _ => return None,
    })
}

/// The safetensors name of a kind (`F32`), or its tch name where safetensors has none.
fn dtype_name(kind: Kind) -> String {
    dtype_of(kind).map_or_else(|| format!("{kind:?}"), |d| format!("{d:?}"))
}

fn is_float(kind: Kind) -> bool {
    matches!(kind, Kind::BFloat16 | Kind::Half | Kind::Float | Kind::Double)
}

fn check_hash(what: &str, hash: &str) -> Result<(), WeightsError> {
    if hash.len() == 64 && hash.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')) {
        Ok(())
    } else {
        Err(WeightsError::Invalid(format!(
            "{what} {hash:?} is no architecture hash: pass weights::arch_hash(vs, arch)"
        )))
    }
}

/// ` (made by <config>)` for an [`WeightsError::ArchMismatch`] whose weights carry their config.
fn made_by(config: &Option<String>) -> String {
    config.as_deref().map(|c| format!(" (made by {c})")).unwrap_or_default()
}

fn join_dims(dims: &[i64]) -> String {
    dims.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(",")
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn in_file(path: &Path, e: WeightsError) -> WeightsError {
    WeightsError::File { path: path.into(), source: Box::new(e) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The coverage-guided campaign's kept corpus of the weights reader (`fuzz/corpus/weights_file/`,
    /// `scripts/fuzz`) replayed into the fuzz target's model (fuzz/src/lib.rs: a DQN with input 6 and
    /// one hidden layer of 4): no input panics, a refused one leaves the model as it was, and the
    /// valid seeds still load. Fails on a missing corpus.
    #[test]
    fn the_kept_fuzz_corpus_of_the_weights_reader_replays() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus/weights_file");
        let cfg = crate::dqn::DqnConfig { input_dim: 6, hidden: vec![4], ..Default::default() };
        let mut dqn = crate::dqn::Dqn::new(cfg.clone(), Device::Cpu).unwrap();
        let hash = arch_hash(dqn.online_vs(), &cfg.arch());
        // the variables' values (not exported bytes: the metadata is a hash map in no fixed order)
        let export = |d: &crate::dqn::Dqn| {
            let mut vars: Vec<(String, Tensor)> = d.online_vs().variables().into_iter().collect();
            vars.sort_by(|a, b| a.0.cmp(&b.0));
            vars.into_iter()
                .map(|(n, t)| (n, Vec::<f64>::try_from(&t.to_kind(Kind::Double).flatten(0, -1)).unwrap()))
                .collect::<Vec<_>>()
        };
        let entries = std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        let (mut n, mut loaded) = (0, 0);
        for entry in entries {
            let bytes = std::fs::read(entry.unwrap().path()).unwrap();
            let _ = peek_meta(&bytes);
            let before = export(&dqn);
            match from_bytes(dqn.online_vs_mut(), &bytes, &hash) {
                Ok(_) => loaded += 1,
                Err(_) => assert!(before == export(&dqn), "a refused load changed the model"),
            }
            n += 1;
        }
        assert!(n >= 4, "{}: {n} inputs; run scripts/fuzz weights_file", dir.display());
        assert!(loaded >= 1, "{}: no input of {n} loads: the corpus lost its valid seeds", dir.display());
    }

    /// A small model: two linear layers (f32) and a non-trainable i64 buffer.
    fn model(hidden: i64) -> nn::VarStore {
        let vs = nn::VarStore::new(Device::Cpu);
        let root = vs.root();
        let _ = nn::linear(&root / "enc", 5, hidden, Default::default());
        let _ = nn::linear(&root / "head", hidden, 3, Default::default());
        let _ = root.add("count", Tensor::from_slice(&[7i64, -2]), false);
        vs
    }

    fn meta_for(vs: &nn::VarStore, arch: &str) -> WeightsMeta {
        WeightsMeta {
            model: "world_model".into(),
            version: 42,
            step: u64::MAX,
            arch: arch_hash(vs, arch),
            config: Some(r#"{"hidden":4,"alpha":1.5}"#.into()),
        }
    }

    fn assert_same_values(a: &nn::VarStore, b: &nn::VarStore) {
        let (va, vb) = (a.variables(), b.variables());
        assert_eq!(va.len(), vb.len());
        for (name, t) in &va {
            assert!(t.equal(&vb[name]), "{name} differs");
        }
    }

    #[test]
    fn round_trip_in_memory_and_on_disk() {
        let _rng = crate::pyref::torch_rng();
        let src = model(4);
        let meta = meta_for(&src, "hidden=4");
        let bytes = to_bytes(&src, &meta).unwrap();
        assert_eq!(peek_meta(&bytes).unwrap(), meta);

        let mut dst = model(4);
        assert!(!dst.variables()["enc.weight"].equal(&src.variables()["enc.weight"]));
        assert_eq!(from_bytes(&mut dst, &bytes, &meta.arch).unwrap(), meta);
        assert_same_values(&src, &dst);
        assert!(dst.trainable_variables().iter().all(|v| v.requires_grad() && !v.grad().defined()));

        let dir = std::env::temp_dir().join(format!("mindbridge-weights-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(file_name(proto::ModelId::WorldModel));
        let meta2 = WeightsMeta { version: 43, config: None, ..meta.clone() };
        save_file(&src, &meta2, &path).unwrap();
        save_file(&src, &meta2, &path).unwrap(); // overwriting is fine
        let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(leftovers.len(), 1, "temporary files left behind: {leftovers:?}");
        let mut dst = model(4);
        assert_eq!(load_file(&mut dst, &path, &meta.arch).unwrap(), meta2);
        assert_same_values(&src, &dst);

        let missing = dir.join("nope.safetensors");
        let err = load_file(&mut dst, &missing, &meta.arch).unwrap_err().to_string();
        assert!(err.contains("nope.safetensors") && err.contains("read"), "{err}");
        std::fs::write(&missing, &bytes[..bytes.len() - 1]).unwrap();
        let err = load_file(&mut dst, &missing, &meta.arch).unwrap_err().to_string();
        assert!(err.contains("nope.safetensors") && err.contains("corrupt"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn other_architectures_are_rejected() {
        let _rng = crate::pyref::torch_rng();
        let src = model(4);
        let meta = meta_for(&src, "hidden=4");
        let bytes = to_bytes(&src, &meta).unwrap();

        // Other hidden size: other hash, named with both hashes; the model is left untouched.
        let mut wider = model(6);
        let before: Vec<(String, Tensor)> =
            wider.variables().into_iter().map(|(k, v)| (k, v.copy())).collect();
        let want = arch_hash(&wider, "hidden=6");
        let err = from_bytes(&mut wider, &bytes, &want).unwrap_err();
        assert!(matches!(err, WeightsError::ArchMismatch { .. }), "{err:?}");
        let text = err.to_string();
        assert!(text.contains("world_model") && text.contains(&meta.arch) && text.contains(&want), "{text}");
        assert!(text.contains(meta.config.as_deref().unwrap()), "names the config that made them: {text}");
        for (k, v) in before {
            assert!(v.equal(&wider.variables()[&k]));
        }

        // Same shapes, other architecture string.
        let mut same_shapes = model(4);
        let want = arch_hash(&same_shapes, "hidden=4 activation=gelu");
        assert_ne!(want, meta.arch);
        let err = from_bytes(&mut same_shapes, &bytes, &want).unwrap_err();
        assert!(matches!(err, WeightsError::ArchMismatch { .. }), "{err:?}");

        // A caller who computes the hash of the wrong model still gets a tensor mismatch, not garbage.
        let err = from_bytes(&mut model(6), &bytes, &meta.arch).unwrap_err();
        assert!(err.to_string().contains("enc.weight"), "{err}");
        let mut extra = model(4);
        let _ = extra.root().zeros("more", &[2]);
        let err = from_bytes(&mut extra, &bytes, &meta.arch).unwrap_err().to_string();
        assert!(err.contains("missing variables [\"more\"]"), "{err}");

        // The hash sees names, shapes and dtypes.
        assert_eq!(arch_hash(&model(4), "a"), arch_hash(&model(4), "a"));
        assert_ne!(arch_hash(&model(4), "a"), arch_hash(&model(5), "a"));
        let mut double = model(4);
        double.double();
        assert_ne!(arch_hash(&double, "a"), arch_hash(&model(4), "a"));

        // Raw strings where a hash belongs are caught early.
        let err = to_bytes(&src, &WeightsMeta { arch: "hidden=4".into(), ..meta.clone() }).unwrap_err();
        assert!(err.to_string().contains("arch_hash"), "{err}");
        let err = from_bytes(&mut model(4), &bytes, "hidden=4").unwrap_err();
        assert!(matches!(err, WeightsError::Invalid(_)), "{err:?}");
    }

    #[test]
    fn non_finite_weights_are_refused() {
        let _rng = crate::pyref::torch_rng();
        let vs = model(4);
        let _ = tch::no_grad(|| vs.variables()["head.bias"].shallow_clone().get(1).fill_(f64::NAN));
        let err = to_bytes(&vs, &meta_for(&vs, "x")).unwrap_err().to_string();
        assert!(err.contains("head.bias") && err.contains("NaN"), "{err}");
    }

    #[test]
    fn damaged_bytes_are_errors_never_panics() {
        let _rng = crate::pyref::torch_rng();
        let src = model(2);
        let meta = meta_for(&src, "hidden=2");
        let bytes = to_bytes(&src, &meta).unwrap();
        let mut dst = model(2);
        let original: Vec<(String, Tensor)> =
            dst.variables().into_iter().map(|(k, v)| (k, v.copy())).collect();

        // Every truncation.
        for len in 0..bytes.len() {
            assert!(from_bytes(&mut dst, &bytes[..len], &meta.arch).is_err(), "truncated to {len} loaded");
            assert!(peek_meta(&bytes[..len]).is_err());
        }
        // Every single-bit flip (the checksum catches those inside float data).
        let mut flipped = bytes.clone();
        for bit in 0..bytes.len() * 8 {
            flipped[bit / 8] ^= 1 << (bit % 8);
            assert!(from_bytes(&mut dst, &flipped, &meta.arch).is_err(), "bit {bit} flipped loaded");
            flipped[bit / 8] ^= 1 << (bit % 8);
        }
        // Random damage and random garbage.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for case in 0..3000 {
            let mut b = if case % 3 == 0 {
                (0..rng.random_range(0..600)).map(|_| rng.random::<u8>()).collect()
            } else {
                bytes.clone()
            };
            if case % 3 == 1 {
                for _ in 0..rng.random_range(1..8) {
                    let i = rng.random_range(0..b.len());
                    b[i] = rng.random();
                }
            } else if case % 3 == 2 {
                // Plausible header length with garbage after it.
                let n = rng.random_range(0..b.len() as u64);
                b[..8].copy_from_slice(&n.to_le_bytes());
                let i = rng.random_range(8..b.len());
                b[i] = rng.random();
            }
            if b != bytes {
                assert!(from_bytes(&mut dst, &b, &meta.arch).is_err(), "case {case} loaded");
            }
        }
        for (k, v) in original {
            assert!(v.equal(&dst.variables()[&k]), "{k} changed by a rejected load");
        }
        // Valid safetensors that are not ours.
        let foreign = safetensors::serialize(Vec::<(&str, &Owned)>::new(), None).unwrap();
        assert!(matches!(peek_meta(&foreign), Err(WeightsError::NotWeights(_))));
    }

    /// Python's `safetensors` (and torch) read our bytes: names, shapes, dtypes, values, metadata, checksum.
    #[test]
    fn python_safetensors_reads_our_bytes() {
        let _rng = crate::pyref::torch_rng();
        let src = model(4);
        let meta = meta_for(&src, "hidden=4");
        let bytes = to_bytes(&src, &meta).unwrap();
        let out = crate::pyref::run("safetensors_ref.py", &serde_json::json!({ "hex": hex(&bytes) }));

        let header = SafeTensors::read_metadata(&bytes).unwrap().1;
        let want_meta: serde_json::Value = serde_json::to_value(header.metadata().clone().unwrap()).unwrap();
        assert_eq!(out["metadata"], want_meta);
        assert_eq!(out["metadata"]["format"], FORMAT);
        assert_eq!(out["metadata"]["version"], "42");
        assert_eq!(out["checksum"], want_meta["checksum"], "Python recomputes the documented checksum");

        let tensors = out["tensors"].as_object().unwrap();
        let vars = src.variables();
        let mut names: Vec<&String> = tensors.keys().collect();
        let mut want_names: Vec<&String> = vars.keys().collect();
        names.sort();
        want_names.sort();
        assert_eq!(names, want_names);
        for (name, var) in &vars {
            let t = &tensors[name];
            assert_eq!(t["shape"], serde_json::json!(var.size()), "{name}");
            assert_eq!(t["dtype"], format!("{:?}", dtype_of(var.kind()).unwrap()), "{name}");
            let values: Vec<f64> = Vec::<f64>::try_from(var.to_kind(Kind::Double).reshape([-1])).unwrap();
            let got: Vec<f64> = t["values"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            assert_eq!(got, values, "{name}: numpy values");
            let sum: f64 = values.iter().sum();
            assert!((t["torch_sum"].as_f64().unwrap() - sum).abs() < 1e-9, "{name}: torch sum");
        }
    }
}
