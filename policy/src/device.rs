//! Which libtorch device a process computes on.

use serde::Serialize;

/// A device request as written in configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceRequest {
    /// CUDA when libtorch sees a GPU, otherwise the CPU.
    Auto,
    /// Always the CPU.
    Cpu,
    /// CUDA device `n`; an error when it is absent.
    Cuda(usize),
}

impl std::str::FromStr for DeviceRequest {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda(0)),
            other => match other.strip_prefix("cuda:").map(str::parse::<usize>) {
                Some(Ok(n)) => Ok(Self::Cuda(n)),
                _ => Err(format!(
                    "`{other}` is not a device (auto, cpu, cuda, cuda:N)"
                )),
            },
        }
    }
}

/// Resolves a request against what libtorch can see.
pub fn resolve(request: DeviceRequest) -> Result<tch::Device, String> {
    match request {
        DeviceRequest::Cpu => Ok(tch::Device::Cpu),
        DeviceRequest::Auto => Ok(tch::Device::cuda_if_available()),
        DeviceRequest::Cuda(n) => {
            let count = tch::Cuda::device_count() as usize;
            if n < count {
                Ok(tch::Device::Cuda(n))
            } else {
                Err(format!(
                    "cuda:{n} requested but libtorch sees {count} CUDA device(s)"
                ))
            }
        }
    }
}

/// Resolves a configured device string and applies the configured intra-op thread count
/// (0 leaves libtorch's default); `field` names the config key in errors, e.g. `actor.device`.
pub fn set_up(field: &str, device: &str, threads: usize) -> Result<tch::Device, String> {
    let request: DeviceRequest = device.parse().map_err(|e| format!("{field}: {e}"))?;
    let device = resolve(request).map_err(|e| format!("{field}: {e}"))?;
    if threads > 0 {
        tch::set_num_threads(threads as i32);
    }
    Ok(device)
}

/// What the linked libtorch offers, as `opg-learner info` prints it.
#[derive(Debug, Clone, Serialize)]
pub struct RuntimeReport {
    /// Whether CUDA is usable.
    pub cuda_available: bool,
    /// Number of CUDA devices.
    pub cuda_devices: i64,
    /// Whether cuDNN is usable.
    pub cudnn_available: bool,
    /// The device `auto` resolves to.
    pub auto_device: String,
    /// Threads libtorch uses for CPU ops.
    pub cpu_threads: i32,
    /// Sum of a small matmul computed on the auto device, as a smoke check of the runtime.
    pub check_sum: f64,
}

/// Probes the runtime, including one real computation on the auto device.
pub fn runtime_report() -> RuntimeReport {
    let device = tch::Device::cuda_if_available();
    let a = tch::Tensor::ones([4, 4], (tch::Kind::Float, device));
    let check_sum = a.matmul(&a).sum(tch::Kind::Double).double_value(&[]);
    RuntimeReport {
        cuda_available: tch::Cuda::is_available(),
        cuda_devices: tch::Cuda::device_count(),
        cudnn_available: tch::Cuda::cudnn_is_available(),
        auto_device: format!("{device:?}"),
        cpu_threads: tch::get_num_threads(),
        check_sum,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_requests_parse_and_bad_ones_are_named() {
        assert_eq!("auto".parse::<DeviceRequest>(), Ok(DeviceRequest::Auto));
        assert_eq!(
            "cuda:1".parse::<DeviceRequest>(),
            Ok(DeviceRequest::Cuda(1))
        );
        assert!("gpu".parse::<DeviceRequest>().unwrap_err().contains("gpu"));
    }

    #[test]
    fn libtorch_computes_on_the_auto_device() {
        let report = runtime_report();
        // ones(4,4) @ ones(4,4) is all 4s: 16 entries.
        assert_eq!(report.check_sum, 64.0);
        assert_eq!(resolve(DeviceRequest::Cpu).unwrap(), tch::Device::Cpu);
        assert!(resolve(DeviceRequest::Cuda(99)).is_err());
    }
}
