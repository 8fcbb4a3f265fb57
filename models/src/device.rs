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
}
