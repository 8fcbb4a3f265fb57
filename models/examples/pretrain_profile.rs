//! Profiling aid for phase 1 (issue 20): the cost of each part of a world-model and a bridge
//! update at batch B and T libtorch threads, on trained weights (`models pretrain` output DIR).
//! `cargo run --release -p models --example pretrain_profile -- DIR B T [REPS]`
use models::bridge::{BridgeConfig, BridgeTrainer, reference_rollout};
use models::rollouts::Rollouts;
use models::world_model::{WorldModelConfig, WorldModelTrainer};
use tch::Device;

fn main() {
    let mut args = std::env::args().skip(1);
    let dir = std::path::PathBuf::from(args.next().expect("DIR"));
    let b: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(64);
    let threads: i32 = args.next().and_then(|a| a.parse().ok()).unwrap_or(1);
    let reps: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(50);
    tch::set_num_threads(threads);
    let cpu = Device::Cpu;
    let data = Rollouts::collect(gridworld::task::PersonFollowingConfig::default(), 4096, 7, 0.5);
    let wcfg = WorldModelConfig::default();
    let mut wm = WorldModelTrainer::new(&wcfg, cpu).unwrap();
    let arch = models::weights::arch_hash(&wm.vs, &wcfg.arch());
    models::weights::load_file(
        &mut wm.vs,
        dir.join(models::weights::file_name(proto::ModelId::WorldModel)),
        &arch,
    )
    .unwrap();
    let bcfg = BridgeConfig::default();
    let mut bridge = BridgeTrainer::new(&bcfg, cpu).unwrap();
    let mut k = 0usize;
    let mut idx = || -> Vec<usize> {
        k += 1;
        (0..b).map(|i| (i * 7919 + k * 104_729) % 4096).collect()
    };
    let time = |what: &str, f: &mut dyn FnMut()| {
        f();
        let t = std::time::Instant::now();
        for _ in 0..reps {
            f();
        }
        let ms = t.elapsed().as_secs_f64() / reps as f64 * 1e3;
        println!("B={b} T={threads} {what}: {ms:.2} ms");
    };
    let wb: Vec<_> = (0..8).map(|_| data.batch(&idx(), cpu)).collect();
    let xs: Vec<_> = (0..8).map(|_| data.tensors(&idx(), cpu)).collect();
    let mut i = 0;
    time("batch assembly (wm)", &mut || drop(data.batch(&(0..b).collect::<Vec<_>>(), cpu)));
    let mut wm2 = WorldModelTrainer::new(&wcfg, cpu).unwrap();
    time("world model train_step", &mut || {
        i += 1;
        wm2.train_step(&wb[i % 8]);
    });
    time("bridge train_step", &mut || {
        i += 1;
        bridge.train_step(&wm.model, &xs[i % 8]);
    });
    let rs: Vec<_> = xs
        .iter()
        .map(|x| {
            tch::no_grad(|| {
                (reference_rollout(&wm.model, &wm.model.belief(&x.ego), &x.plan), wm.model.belief(&x.leader))
            })
        })
        .collect();
    time("  reference rollout", &mut || {
        i += 1;
        let x = &xs[i % 8];
        tch::no_grad(|| drop(reference_rollout(&wm.model, &wm.model.belief(&x.ego), &x.plan)));
    });
    let mut iters = 0;
    time("  exact teacher (sinkhorn::solve)", &mut || {
        i += 1;
        let (r, bn) = &rs[i % 8];
        let s = models::sinkhorn::solve(&r.kernels, &r.beliefs[0], bn, bcfg.exact_tol, bcfg.exact_max_iter)
            .unwrap();
        iters = s.iterations;
    });
    println!("  (sinkhorn iterations, last: {iters})");
    for (tol, cap) in [(1e-4, 1), (1e-3, 100), (1e-2, 100)] {
        time(&format!("  exact teacher tol {tol} max_iter {cap}"), &mut || {
            i += 1;
            let (r, bn) = &rs[i % 8];
            let s = models::sinkhorn::solve(&r.kernels, &r.beliefs[0], bn, tol, cap).unwrap();
            iters = s.iterations;
        });
        println!("  (iterations {iters})");
    }
}
