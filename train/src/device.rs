//! The Burn devices of `--device`: every backend this build has, and what to build for the
//! others.
use crate::error::{Error, Result};
use burn::prelude::*;

/// The Burn device for a `--device` name, with autodiff (for training): [`plain_device`].
pub fn device(name: &str) -> Result<Device> {
    Ok(plain_device(name)?.autodiff())
}

/// The Burn device for a `--device` name, without autodiff (for inference and benchmarks):
/// `cpu`/`flex`, and with their cargo features `ndarray`, `wgpu`, `cuda`, `tch` (LibTorch CPU)
/// and `tch-cuda` (LibTorch CUDA 0). `cuda:K`, `wgpu:K` and `tch-cuda:K` name the backend's
/// device K (`wgpu:K`: the K-th discrete GPU). An unknown or not compiled-in name is an error.
pub fn plain_device(name: &str) -> Result<Device> {
    if let Some((kind, index)) = name.split_once(':') {
        let k: usize = index.parse().map_err(|_| {
            Error::Input(format!("device `{name}`: `{index}` is not a device index"))
        })?;
        return match kind {
            #[cfg(feature = "wgpu")]
            "wgpu" => Ok(Device::wgpu(burn::tensor::DeviceKind::DiscreteGpu(k))),
            #[cfg(feature = "cuda")]
            "cuda" => Ok(Device::cuda(k)),
            #[cfg(feature = "tch")]
            #[allow(deprecated)]
            "tch-cuda" => {
                if !tch::Cuda::is_available() || k >= tch::Cuda::device_count().max(0) as usize {
                    return Err(Error::Input(format!(
                        "--device {name}: LibTorch sees no CUDA device {k}"
                    )));
                }
                Ok(Device::libtorch_cuda(k))
            }
            _ if k == 0 => plain_device(kind),
            _ => Err(Error::Input(format!(
                "device `{name}`: `{kind}` has no device {k} (indices: cuda, wgpu, tch-cuda)"
            ))),
        };
    }
    let d = match name {
        "cpu" | "flex" => Device::flex(),
        // Deprecated in Burn 0.22; kept for the CPU-backend comparison of the benchmark.
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        "ndarray" => Device::ndarray(),
        #[cfg(feature = "wgpu")]
        "wgpu" => Device::wgpu(Default::default()),
        #[cfg(feature = "cuda")]
        "cuda" => Device::cuda(0),
        // Deprecated in Burn 0.22; kept for the CPU-backend comparison (and a GPU backend
        // that builds offline against PyPI's CUDA-enabled torch).
        #[cfg(feature = "tch")]
        #[allow(deprecated)]
        "tch" => Device::libtorch(),
        #[cfg(feature = "tch")]
        #[allow(deprecated)]
        "tch-cuda" => {
            if !tch::Cuda::is_available() {
                return Err(Error::Input(
                    "--device tch-cuda: LibTorch sees no CUDA device (no GPU or driver, or a CPU-only libtorch)".into(),
                ));
            }
            Device::libtorch_cuda(0)
        }
        other => return Err(Error::Input(unknown_device(other))),
    };
    Ok(d)
}

/// The devices a build can have, each with the cargo feature that compiles it in (`None`:
/// always there) and whether this build has it.
const DEVICES: [(&str, Option<&str>, bool); 7] = [
    ("cpu", None, true),
    ("flex", None, true),
    ("wgpu", Some("wgpu"), cfg!(feature = "wgpu")),
    ("cuda", Some("cuda"), cfg!(feature = "cuda")),
    ("tch", Some("tch"), cfg!(feature = "tch")),
    ("tch-cuda", Some("tch"), cfg!(feature = "tch")),
    ("ndarray", Some("ndarray"), cfg!(feature = "ndarray")),
];

/// The message for a `--device` name this build does not have: the cargo feature that
/// compiles it in where it is a known backend, else the devices there are.
fn unknown_device(name: &str) -> String {
    let compiled: Vec<&str> = DEVICES.iter().filter(|d| d.2).map(|d| d.0).collect();
    match DEVICES.iter().find(|d| d.0 == name) {
        Some((_, Some(feature), false)) => format!(
            "--device {name}: not compiled in; build with `cargo build --release --features {feature}` (this build has: {})",
            compiled.join(", ")
        ),
        _ => {
            let others: Vec<String> = DEVICES
                .iter()
                .filter(|d| !d.2)
                .filter_map(|d| d.1.map(|f| format!("{} (--features {f})", d.0)))
                .collect();
            let others = if others.is_empty() {
                String::new()
            } else {
                format!("; with cargo features: {}", others.join(", "))
            };
            format!(
                "--device {name}: unknown device (this build has: {}{others})",
                compiled.join(", ")
            )
        }
    }
}
