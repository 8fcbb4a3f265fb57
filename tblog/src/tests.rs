use std::collections::BTreeMap;

use super::*;

/// Each directory's scalars as TensorBoard's own reader loads them (`python/tb_read.py`):
/// tag → [(step, value, wall_time)].
type Scalars = BTreeMap<String, Vec<(i64, f64, f64)>>;

fn tensorboard_reads(dirs: &[&Path]) -> Vec<Scalars> {
    let args: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = gridworld::reference::run_script("tb_read.py", &args, vec![]).unwrap_or_else(|e| {
        panic!("TensorBoard's reader (the tensorboard package in the reference venv): {e}")
    });
    let mut all: BTreeMap<String, Scalars> = serde_json::from_slice(&out).unwrap();
    args.iter().map(|d| all.remove(*d).unwrap()).collect()
}

#[test]
fn masked_crc_is_tfrecords() {
    // the CRC-32C check value, then TFRecord's mask ((crc >> 15) | (crc << 17)) + 0xa282ead8
    assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
    assert_eq!(masked_crc(b"123456789"), 0xc78a_b0e5);
    let mut out = Vec::new();
    frame(b"abc", &mut out);
    assert_eq!(out.len(), 8 + 4 + 3 + 4);
    assert_eq!(&out[..8], &3u64.to_le_bytes());
    assert_eq!(&out[8..12], &masked_crc(&3u64.to_le_bytes()).to_le_bytes());
    assert_eq!(&out[12..15], b"abc");
    assert_eq!(&out[15..], &masked_crc(b"abc").to_le_bytes());
}

/// Several tags and steps, values that are not round in binary, a second file as a resumed run
/// writes it, and a run whose last record a crash cut short: TensorBoard's reader loads every
/// scalar with its step and its exact f32 value.
#[test]
fn tensorboards_reader_loads_every_scalar_with_its_step_and_value() {
    let (run, cut) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let mut want: BTreeMap<String, Vec<(i64, f64)>> = BTreeMap::new();
    let mut write = |w: &mut EventWriter, step: i64, batch: &[(&str, f32)]| {
        w.scalars(step, batch).unwrap();
        for &(tag, v) in batch {
            want.entry(tag.into()).or_default().push((step, v as f64));
        }
    };
    let mut first = EventWriter::create(run.path()).unwrap();
    for k in 0..50i64 {
        let x = k as f32;
        write(&mut first, 100 * k, &[("train/return", 0.1 * x - 2.5), ("loss/td", 1.0 / (x + 3.0))]);
        if k % 10 == 9 {
            write(&mut first, 100 * k, &[("eval/mean_return", x.sqrt()), ("eval/escort_rate", 1.0 / 3.0)]);
        }
    }
    write(&mut first, 5_000, &[("rate/env_steps_per_s", 12_345.678), ("weights/version", 16_777_217.0)]);
    drop(first);
    // the resumed learner: a new file in the same directory, steps going on
    let mut second = EventWriter::create(run.path()).unwrap();
    for k in 50..60i64 {
        write(
            &mut second,
            100 * k,
            &[("train/return", -(k as f32) * 1e-3), ("actors/policy_lag", f32::MIN_POSITIVE)],
        );
    }
    write(&mut second, 6_000, &[]);
    let files = std::fs::read_dir(run.path()).unwrap().count();
    assert_eq!(files, 2, "one file per writer");

    // a learner killed while a record was being written: that record is lost, the rest are read
    let mut killed = EventWriter::create(cut.path()).unwrap();
    for k in 0..5 {
        killed.scalars(k, &[("train/return", k as f32)]).unwrap();
    }
    let len = std::fs::metadata(killed.path()).unwrap().len();
    std::fs::OpenOptions::new().write(true).open(killed.path()).unwrap().set_len(len - 7).unwrap();

    let [got, got_cut]: [Scalars; 2] = tensorboard_reads(&[run.path(), cut.path()]).try_into().unwrap();
    assert_eq!(got.keys().collect::<Vec<_>>(), want.keys().collect::<Vec<_>>(), "tags");
    let read_at = now();
    for (tag, want) in &want {
        let got = &got[tag];
        let steps_values: Vec<(i64, f64)> = got.iter().map(|&(step, v, _)| (step, v)).collect();
        assert_eq!(&steps_values, want, "{tag}: steps and values");
        assert!(got.iter().all(|&(_, _, t)| t > 1.6e9 && t <= read_at), "{tag}: wall times {got:?}");
    }
    let cut_steps: Vec<i64> = got_cut["train/return"].iter().map(|s| s.0).collect();
    assert_eq!(cut_steps, [0, 1, 2, 3], "the record cut short is the only one lost");
}

#[test]
fn vendored_descriptors_are_the_pinned_tensorboards() {
    let fresh = gridworld::reference::run_script("tb_descriptors.py", &[], vec![])
        .unwrap_or_else(|e| panic!("dumping the tensorboard package's descriptors: {e}"));
    let vendored = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/proto/tensorboard.binpb")).unwrap();
    assert!(
        fresh == vendored,
        "tblog/proto/tensorboard.binpb is not the pinned tensorboard's: regenerate it with \
         `$MINDBRIDGE_PYTHON python/tb_descriptors.py > tblog/proto/tensorboard.binpb`"
    );
}

#[test]
fn a_directory_that_cannot_be_made_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"").unwrap();
    let err = EventWriter::create(&file.join("tb")).unwrap_err().to_string();
    assert!(err.contains("a-file") && err.contains("writable"), "{err}");
}
