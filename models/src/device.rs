//! `--device cuda|cpu|auto`.

use tch::Device;

/// Parses a device name: `cpu`, `cuda` (the first GPU; an error when none is present), `cuda:N`,
/// or `auto` (CUDA when available, else CPU).
pub fn parse(name: &str) -> Result<Device, String> {
    match name {
        "cpu" => Ok(Device::Cpu),
        "auto" => Ok(Device::cuda_if_available()),
        "cuda" | "gpu" => {
            if tch::Cuda::is_available() {
                Ok(Device::Cuda(0))
            } else {
                Err("--device cuda asked for, but no CUDA device is available: use --device cpu or auto"
                    .into())
            }
        }
        other => match other.strip_prefix("cuda:").and_then(|n| n.parse::<usize>().ok()) {
            Some(n) if n < tch::Cuda::device_count() as usize => Ok(Device::Cuda(n)),
            Some(n) => {
                Err(format!("cuda:{n} asked for, but only {} CUDA devices exist", tch::Cuda::device_count()))
            }
            None => Err(format!("unknown device {other:?}: use cpu, cuda, cuda:N or auto")),
        },
    }
}

/// Keeps memory that libtorch frees inside the process instead of handing it back to the kernel
/// (glibc's `mallopt`: mmap threshold 64 MiB, trim threshold 256 MiB). A DQN update allocates and
/// frees tensors of 128 KiB and more, glibc's default mmap threshold: each one was a fresh `mmap`
/// whose pages faulted in and were zeroed again on every update (a third of the update's time,
/// DECISIONS 99). Call once at the start of a process that runs models; a no-op off glibc.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MIB: libc::c_int = 1 << 20;
        // SAFETY: mallopt only sets allocator parameters; called before any worker thread starts.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 64 * MIB);
            libc::mallopt(libc::M_TRIM_THRESHOLD, 256 * MIB);
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn parses_names() {
        assert_eq!(super::parse("cpu"), Ok(tch::Device::Cpu));
        assert!(super::parse("auto").is_ok());
        assert!(super::parse("tpu").unwrap_err().contains("unknown device"));
    }

    /// The GPU path (issue 20 item 5): the DQN's hand-written update, the world model's belief
    /// and the perspective shift give on CUDA what they give on the CPU. Runs only where CUDA is
    /// present; elsewhere it says why it was skipped and passes.
    #[test]
    fn cuda_matches_cpu_where_present() {
        use crate::bridge::{BridgeConfig, BridgeTrainer, perspective_shift};
        use crate::dqn::{Dqn, DqnBatch, DqnConfig};
        use crate::world_model::{WorldModelConfig, WorldModelTrainer};
        use tch::{Device, Kind, Tensor};
        if !tch::Cuda::is_available() {
            eprintln!(
                "cuda_matches_cpu_where_present: skipped, no CUDA device (tch::Cuda::is_available() is false)"
            );
            return;
        }
        let gpu = super::parse("cuda").unwrap();
        let _rng = crate::pyref::torch_rng();
        tch::manual_seed(5);
        let cfg = DqnConfig::default();
        let mut cpu = Dqn::new(cfg.clone(), Device::Cpu).unwrap();
        let mut cuda = Dqn::new(cfg.clone(), gpu).unwrap();
        cuda.online_vs_mut().copy(cpu.online_vs()).unwrap();
        cuda.update_target();
        let d = cfg.input_dim as i64;
        let batch = |dev: Device| DqnBatch {
            obs: Tensor::ones([64, d], (Kind::Float, dev)) * 0.1,
            action: Tensor::arange(64, (Kind::Int64, dev)).remainder(4),
            reward: Tensor::ones([64], (Kind::Float, dev)),
            next_obs: Tensor::ones([64, d], (Kind::Float, dev)) * 0.2,
            terminated: Tensor::zeros([64], (Kind::Float, dev)),
            discount: None,
            weights: None,
        };
        for _ in 0..5 {
            let (a, b) = (cpu.train_step(&batch(Device::Cpu)), cuda.train_step(&batch(gpu)));
            assert!((a.loss - b.loss).abs() < 1e-4 * (1.0 + a.loss.abs()), "loss {} vs {}", a.loss, b.loss);
        }
        let wm_cfg = WorldModelConfig::default();
        let wm_cpu = WorldModelTrainer::new(&wm_cfg, Device::Cpu).unwrap();
        let mut wm_gpu = WorldModelTrainer::new(&wm_cfg, gpu).unwrap();
        wm_gpu.vs.copy(&wm_cpu.vs).unwrap();
        let br_cpu = BridgeTrainer::new(&BridgeConfig::default(), Device::Cpu).unwrap();
        let mut br_gpu = BridgeTrainer::new(&BridgeConfig::default(), gpu).unwrap();
        br_gpu.vs.copy(&br_cpu.vs).unwrap();
        let data =
            crate::rollouts::Rollouts::collect(gridworld::task::PersonFollowingConfig::default(), 64, 3, 0.5);
        let idx: Vec<usize> = (0..16).collect();
        let (x_cpu, x_gpu) = (data.tensors(&idx, Device::Cpu), data.tensors(&idx, gpu));
        let a = perspective_shift(&wm_cpu.model, &br_cpu.bridge, &x_cpu.ego, &x_cpu.plan, &x_cpu.pose);
        let b = perspective_shift(&wm_gpu.model, &br_gpu.bridge, &x_gpu.ego, &x_gpu.plan, &x_gpu.pose);
        let diff = (a - b.to_device(Device::Cpu)).abs().max().double_value(&[]);
        assert!(diff < 1e-4, "the shift differs by {diff} between CPU and CUDA");
    }
}
