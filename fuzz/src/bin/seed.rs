//! Writes the seed inputs of every fuzz target into `DIR/<target>/`: valid encodings of the sample
//! messages (`proto::sample`), so that a campaign starts from real structure.
//!
//!     cargo run --release --bin seed -- fuzz/corpus

use std::path::PathBuf;

use proto::{BatchShape, ControlCommand, ModelId, encode, sample};

fn main() -> std::io::Result<()> {
    let dir = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "corpus".into()));
    let small = BatchShape { num_envs: 2, steps: 3, view_size: 3, horizon: 2, belief_dim: 0 };
    let seeds: Vec<(&str, Vec<u8>)> = vec![
        ("experience", encode(&sample::experience(sample::TINY, 1))),
        ("experience", encode(&sample::experience(small, 2))),
        ("weights", encode(&sample::weights(ModelId::WorldModel, 64, 3))),
        ("weights", encode(&sample::weights(ModelId::Dqn, 10, 4))),
        ("report", encode(&sample::hello(5))),
        ("report", encode(&sample::stats(3, 6))),
        ("control", encode(&sample::control(ControlCommand::Stop))),
        ("control", encode(&sample::control(ControlCommand::Resume))),
    ];
    // the weights reader's seeds: the small model's file at three initialisations, and one with a
    // version, a step and a config
    let mut seeds = seeds;
    for k in 0..3 {
        tch::manual_seed(k);
        seeds.push(("weights_file", mindbridge_fuzz::Target::new().export()));
    }
    let t = mindbridge_fuzz::Target::new();
    let vs = t.dqn.online_vs();
    let meta = models::weights::WeightsMeta {
        version: 7,
        step: 1234,
        config: Some("{\"hidden\":[4]}".into()),
        ..models::weights::WeightsMeta::new("dqn", vs, &t.arch)
    };
    seeds.push(("weights_file", models::weights::to_bytes(vs, &meta).expect("exporting")));
    seeds.push(("ack", encode(&sample::ack(7))));
    seeds.push(("ack", encode(&sample::ack(8))));
    for (i, (target, bytes)) in seeds.iter().enumerate() {
        let d = dir.join(target);
        std::fs::create_dir_all(&d)?;
        std::fs::write(d.join(format!("seed-{i}")), bytes)?;
    }
    println!("wrote {} seeds into {}", seeds.len(), dir.display());
    Ok(())
}
