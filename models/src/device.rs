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

#[cfg(test)]
mod tests {
    #[test]
    fn parses_names() {
        assert_eq!(super::parse("cpu"), Ok(tch::Device::Cpu));
        assert!(super::parse("auto").is_ok());
        assert!(super::parse("tpu").unwrap_err().contains("unknown device"));
    }
}
