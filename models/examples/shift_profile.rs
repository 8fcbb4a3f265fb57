//! Profiling aid: the `sb` perspective shift in a loop at batch B (for `perf`).
use models::belief::{BeliefProvider, Models, Sb};
use models::bridge::{BridgeConfig, BridgeTrainer};
use models::rollouts::Rollouts;
use models::world_model::{WorldModelConfig, WorldModelTrainer};
use tch::{Device, Kind};

fn main() {
    models::device::keep_freed_memory();
    tch::set_num_threads(1);
    let mut args = std::env::args().skip(1);
    let b: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(1);
    let n: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(200);
    let data = Rollouts::collect(gridworld::task::PersonFollowingConfig::default(), 256, 7, 0.5);
    let wm = WorldModelTrainer::new(&WorldModelConfig::default(), Device::Cpu).unwrap();
    let bridge = BridgeTrainer::new(&BridgeConfig::default(), Device::Cpu).unwrap();
    let models = Models { world_model: &wm.model, bridge: Some(&bridge.bridge) };
    let x = data.tensors(&(0..b).collect::<Vec<_>>(), Device::Cpu);
    let t = std::time::Instant::now();
    for _ in 0..n {
        let _ = Sb.estimate(&models, &x).unwrap().sum(Kind::Float).double_value(&[]);
    }
    let s = t.elapsed().as_secs_f64();
    println!("B={b}: {:.3} ms per shift", s / n as f64 * 1e3);
    let time = |what: &str, f: &dyn Fn()| {
        let t = std::time::Instant::now();
        for _ in 0..n {
            f();
        }
        println!("  {what}: {:.3} ms", t.elapsed().as_secs_f64() / n as f64 * 1e3);
    };
    tch::no_grad(|| {
        let b0 = wm.model.belief(&x.ego);
        let r = models::bridge::reference_rollout(&wm.model, &b0, &x.plan);
        let p = bridge.bridge.forward(&r, &x.plan, &x.pose);
        time("belief", &|| drop(wm.model.belief(&x.ego)));
        time("reference rollout", &|| drop(models::bridge::reference_rollout(&wm.model, &b0, &x.plan)));
        time("one kernels call", &|| drop(wm.model.transition.kernels(&b0, &x.plan.select(1, 0))));
        time("bridge forward", &|| drop(bridge.bridge.forward(&r, &x.plan, &x.pose)));
        time("tilt", &|| drop(models::bridge::tilt(&r, &p)));
        let sc = tch::Tensor::randn([b as i64, 8, 8, 9], (Kind::Float, Device::Cpu));
        time("entmax15 [B,8,8,9]", &|| drop(models::entmax::entmax15(&sc, -1)));
        let lg = tch::Tensor::randn([b as i64, 8, 8, 8], (Kind::Float, Device::Cpu));
        time("softmax [B,8,8,8]", &|| drop(lg.softmax(-1, Kind::Float)));
        let c = wm.model.transition.kernel_consts();
        time("kernel consts", &|| drop(wm.model.transition.kernel_consts()));
        time("kernels_with", &|| drop(wm.model.transition.kernels_with(&c, &b0, &x.plan.select(1, 0))));
    });
}
