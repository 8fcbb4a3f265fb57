//! Profiling aid: `Dqn::train_step` in a loop on random tensors of the default shape (for `perf`).
use models::dqn::{Dqn, DqnBatch, DqnConfig};
use tch::{Device, Kind, Tensor};

fn main() {
    models::device::keep_freed_memory();
    tch::set_num_threads(1);
    let n: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(3000);
    let cfg = DqnConfig::default();
    let d = cfg.input_dim as i64;
    let mut dqn = Dqn::new(cfg, Device::Cpu).unwrap();
    let b = DqnBatch {
        obs: Tensor::rand([64, d], (Kind::Float, Device::Cpu)),
        action: Tensor::randint(4, [64], (Kind::Int64, Device::Cpu)),
        reward: Tensor::rand([64], (Kind::Float, Device::Cpu)),
        next_obs: Tensor::rand([64, d], (Kind::Float, Device::Cpu)),
        terminated: Tensor::zeros([64], (Kind::Float, Device::Cpu)),
        discount: None,
        weights: None,
    };
    let t = std::time::Instant::now();
    for _ in 0..n {
        dqn.train_step(&b);
    }
    let s = t.elapsed().as_secs_f64();
    println!("{n} updates in {s:.2} s: {:.1}/s, {:.3} ms each", n as f64 / s, s / n as f64 * 1e3);
}
