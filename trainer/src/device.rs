//! The compute device of a run (`device` in `config.toml`, `--device` on the command line).
//!
//! - `cpu`: burn-flex on the CPU cores (the default; every build has it).
//! - `wgpu`: burn's cubecl wgpu backend (Vulkan, Metal or DX12, whichever the machine offers),
//!   in builds with the `wgpu` cargo feature. Without a GPU it runs on Mesa's software Vulkan
//!   driver (lavapipe, Debian's `mesa-vulkan-drivers`), slowly, but through the same kernels.
//!
//! The device is always chosen here, never by burn's `Device::flex()`: once `wgpu` is
//! compiled in, that picks wgpu even where the only Vulkan driver is lavapipe on the CPU (and
//! `BURN_DEVICE` in the environment would change it again), so a run's device would follow the
//! build and the environment instead of its config.
//!
//! Not offered: `cuda`. burn 0.22.1's `cuda` feature does not build on these machines:
//! `cubecl-cuda` 0.11.3 pulls `cubecl-llvm`, whose build script (`tracel-llvm-bundler`)
//! downloads a prebuilt LLVM, and neither the build machines nor the GPU machines reach the
//! network. On an NVIDIA GPU, `wgpu` runs through the Vulkan driver.
//!
//! The same seed gives the same numbers on one device kind; `cpu` and `wgpu` runs of one seed
//! differ (another RNG stream draws the initial weights, and float sums run in another order).

use burn::tensor::Device;

use crate::config::ConfigError;

/// A compute device a run can be configured for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ComputeDevice {
    /// burn-flex on the CPU.
    Cpu,
    /// burn's wgpu backend (cubecl), on the default adapter (`CUBECL_WGPU_DEFAULT_DEVICE`
    /// picks another).
    Wgpu,
}

impl ComputeDevice {
    /// Every device name, for messages.
    pub const NAMES: &'static str = "cpu or wgpu";

    /// The device of a name (`cpu`, `wgpu`).
    pub fn from_name(name: &str) -> Option<ComputeDevice> {
        match name {
            "cpu" => Some(ComputeDevice::Cpu),
            "wgpu" => Some(ComputeDevice::Wgpu),
            _ => None,
        }
    }

    /// The device's name, as `config.toml` writes it.
    pub fn name(self) -> &'static str {
        match self {
            ComputeDevice::Cpu => "cpu",
            ComputeDevice::Wgpu => "wgpu",
        }
    }

    /// Whether this build has the device's backend.
    pub fn compiled(self) -> bool {
        match self {
            ComputeDevice::Cpu => true,
            ComputeDevice::Wgpu => cfg!(feature = "wgpu"),
        }
    }

    /// The device named by the config field `device`, checked to be in this build.
    pub fn from_config(name: &str) -> Result<ComputeDevice, ConfigError> {
        let d = ComputeDevice::from_name(name).ok_or_else(|| ConfigError {
            field: "device",
            value: name.into(),
            reason: format!("expected {}", ComputeDevice::NAMES),
        })?;
        if !d.compiled() {
            return Err(ConfigError {
                field: "device",
                value: name.into(),
                reason: format!(
                    "this cawm-train was built without the `{0}` feature (cargo build --release --features {0})",
                    d.name()
                ),
            });
        }
        Ok(d)
    }

    /// burn's device (without autodiff).
    ///
    /// # Panics
    ///
    /// For a device this build does not have ([`ComputeDevice::compiled`] is false): the
    /// config check ([`ComputeDevice::from_config`]) refuses those first.
    pub fn device(self) -> Device {
        match self {
            ComputeDevice::Cpu => Device::flex(),
            #[cfg(feature = "wgpu")]
            ComputeDevice::Wgpu => Device::wgpu(burn::tensor::DeviceKind::DefaultDevice),
            #[cfg(not(feature = "wgpu"))]
            ComputeDevice::Wgpu => panic!("the wgpu backend is not in this build"),
        }
    }
}

/// Bytes the device's allocator holds (reserved, in use), where the backend reports it (wgpu;
/// burn-flex does not): the GPU memory of a run.
pub fn memory_bytes(device: &Device) -> Option<(u64, u64)> {
    device
        .memory_pool_usage()
        .map(|u| (u.bytes_reserved, u.bytes_in_use))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_or_missing_devices_are_refused() {
        for d in [ComputeDevice::Cpu, ComputeDevice::Wgpu] {
            assert_eq!(ComputeDevice::from_name(d.name()), Some(d));
        }
        let err = ComputeDevice::from_config("cuda").unwrap_err().to_string();
        assert!(
            err.contains("device = cuda") && err.contains("cpu or wgpu"),
            "{err}"
        );
        assert_eq!(ComputeDevice::from_config("cpu"), Ok(ComputeDevice::Cpu));
        let wgpu = ComputeDevice::from_config("wgpu");
        if cfg!(feature = "wgpu") {
            assert_eq!(wgpu, Ok(ComputeDevice::Wgpu));
        } else {
            assert!(wgpu.unwrap_err().reason.contains("--features wgpu"));
        }
    }

    #[test]
    fn cpu_is_burn_flex_whatever_the_build() {
        assert_eq!(ComputeDevice::Cpu.device(), Device::flex());
    }
}
