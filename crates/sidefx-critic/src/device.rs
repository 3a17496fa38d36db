//! Where models run, as a user names it: `cpu`, `cuda[:N]` or `vulkan[:N]`.
//! The CPU is burn's Flex backend and always built; the GPU backends are
//! features (`cuda`, `vulkan`), so a name the binary was built without, or an
//! index this machine has no device for, is an error that says which.

use burn::tensor::Device;
use std::fmt;
use std::str::FromStr;

/// A device named on the command line (or in `SIDEFX_DEVICE`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceSpec {
    Cpu,
    /// The N-th CUDA device, in the driver's order (`CUDA_VISIBLE_DEVICES`
    /// applies).
    Cuda(usize),
    /// The N-th Vulkan adapter, in the order the Vulkan loader lists them
    /// (lavapipe, the software one, included).
    Vulkan(usize),
}

#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    #[error("unknown device {0:?}: expected cpu, cuda, cuda:N, vulkan or vulkan:N")]
    Parse(String),
    #[error(
        "this sidefx was built without the {backend} backend, so --device {spec} cannot run; \
         rebuild with `cargo build --release --features {backend}`{hint}"
    )]
    NotBuilt {
        spec: DeviceSpec,
        backend: &'static str,
        hint: &'static str,
    },
    #[error("no device {spec} on this machine: {found}")]
    NoSuchDevice { spec: DeviceSpec, found: String },
}

impl FromStr for DeviceSpec {
    type Err = DeviceError;

    fn from_str(s: &str) -> Result<DeviceSpec, DeviceError> {
        let bad = || DeviceError::Parse(s.to_string());
        let lower = s.trim().to_ascii_lowercase();
        let (name, index) = match lower.split_once(':') {
            Some((name, index)) => (name, Some(index.parse::<usize>().map_err(|_| bad())?)),
            None => (lower.as_str(), None),
        };
        match (name, index) {
            ("cpu", None) => Ok(DeviceSpec::Cpu),
            ("cuda", i) => Ok(DeviceSpec::Cuda(i.unwrap_or(0))),
            ("vulkan", i) => Ok(DeviceSpec::Vulkan(i.unwrap_or(0))),
            _ => Err(bad()),
        }
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSpec::Cpu => f.write_str("cpu"),
            DeviceSpec::Cuda(i) => write!(f, "cuda:{i}"),
            DeviceSpec::Vulkan(i) => write!(f, "vulkan:{i}"),
        }
    }
}

impl DeviceSpec {
    /// The burn device, after checking the backend is built and the device
    /// exists (listing what does when it does not).
    pub fn open(self) -> Result<Device, DeviceError> {
        match self {
            DeviceSpec::Cpu => Ok(Device::flex()),
            DeviceSpec::Cuda(index) => open_cuda(self, index),
            DeviceSpec::Vulkan(index) => open_vulkan(self, index),
        }
    }
}

#[cfg(feature = "cuda")]
fn open_cuda(spec: DeviceSpec, index: usize) -> Result<Device, DeviceError> {
    let devices = Device::enumerate(burn::tensor::DeviceType::Cuda).into_vec();
    let none = "no CUDA device (the NVIDIA driver's libcuda could not be loaded, or it \
                reports no GPU; check nvidia-smi and CUDA_VISIBLE_DEVICES)";
    pick(spec, index, devices, "CUDA", none)
}

#[cfg(not(feature = "cuda"))]
fn open_cuda(spec: DeviceSpec, _index: usize) -> Result<Device, DeviceError> {
    Err(DeviceError::NotBuilt {
        spec,
        backend: "cuda",
        hint: " after scripts/setup-cuda (docs/gpu.md)",
    })
}

#[cfg(feature = "vulkan")]
fn open_vulkan(spec: DeviceSpec, index: usize) -> Result<Device, DeviceError> {
    // burn's wgpu runtime, whose automatic choice of graphics API is Vulkan
    // wherever a Vulkan driver is.
    let devices = Device::enumerate(burn::tensor::DeviceType::Wgpu).into_vec();
    let none = "the Vulkan loader lists no adapter (install a driver; on a machine \
                without a GPU, Debian's mesa-vulkan-drivers has lavapipe)";
    pick(spec, index, devices, "Vulkan", none)
}

#[cfg(not(feature = "vulkan"))]
fn open_vulkan(spec: DeviceSpec, _index: usize) -> Result<Device, DeviceError> {
    Err(DeviceError::NotBuilt {
        spec,
        backend: "vulkan",
        hint: "",
    })
}

#[cfg(any(feature = "cuda", feature = "vulkan"))]
fn pick(
    spec: DeviceSpec,
    index: usize,
    mut devices: Vec<Device>,
    api: &str,
    none: &str,
) -> Result<Device, DeviceError> {
    if devices.is_empty() {
        return Err(DeviceError::NoSuchDevice {
            spec,
            found: none.into(),
        });
    }
    if index < devices.len() {
        return Ok(devices.swap_remove(index));
    }
    let names: Vec<String> = devices
        .iter()
        .enumerate()
        .map(|(i, d)| format!("{i}: {}", name(d)))
        .collect();
    Err(DeviceError::NoSuchDevice {
        spec,
        found: format!("{} {api} device(s): {}", devices.len(), names.join(", ")),
    })
}

/// How the device names itself (`NVIDIA H100 PCIe`, `llvmpipe (LLVM 15.0.6,
/// 256 bits)`), for reports; `cpu (Flex)` for the CPU.
pub fn name(device: &Device) -> String {
    #[cfg(any(feature = "cuda", feature = "vulkan"))]
    if let Some(identity) = device.identity() {
        return identity.name;
    }
    let _ = device;
    "cpu (Flex)".to_string()
}

/// Bytes the device's allocator has reserved, where the backend reports it
/// (GPU backends); `None` on the CPU.
pub fn reserved_bytes(device: &Device) -> Option<u64> {
    device.memory_pool_usage().map(|u| u.bytes_reserved)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_print_back() {
        for (text, spec) in [
            ("cpu", DeviceSpec::Cpu),
            ("cuda", DeviceSpec::Cuda(0)),
            ("CUDA:1", DeviceSpec::Cuda(1)),
            ("vulkan", DeviceSpec::Vulkan(0)),
            ("vulkan:2", DeviceSpec::Vulkan(2)),
        ] {
            let parsed: DeviceSpec = text.parse().unwrap();
            assert_eq!(parsed, spec, "{text}");
            assert_eq!(parsed.to_string().parse::<DeviceSpec>().unwrap(), spec);
        }
        for bad in ["gpu", "cpu:0", "cuda:", "cuda:x", "vulkan:-1", ""] {
            let err = bad.parse::<DeviceSpec>().unwrap_err().to_string();
            assert!(err.contains("expected cpu, cuda"), "{bad}: {err}");
        }
    }

    #[test]
    fn the_cpu_always_opens() {
        let device = DeviceSpec::Cpu.open().unwrap();
        assert_eq!(name(&device), "cpu (Flex)");
        assert!(reserved_bytes(&device).is_none());
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn a_backend_not_built_says_how_to_build_it() {
        let err = DeviceSpec::Cuda(0).open().unwrap_err().to_string();
        assert!(err.contains("built without the cuda backend"), "{err}");
        assert!(err.contains("--features cuda"), "{err}");
        assert!(err.contains("scripts/setup-cuda"), "{err}");
    }

    /// CI's machine has lavapipe and no second adapter: asking for one that
    /// is not there names the device and lists those that are.
    #[cfg(feature = "vulkan")]
    #[test]
    fn a_vulkan_adapter_not_there_is_refused_listing_those_that_are() {
        let there = Device::enumerate(burn::tensor::DeviceType::Wgpu).into_vec();
        let err = DeviceSpec::Vulkan(there.len())
            .open()
            .unwrap_err()
            .to_string();
        let spec = format!("no device vulkan:{} on this machine", there.len());
        assert!(err.contains(&spec), "{err}");
        if let Some(first) = there.first() {
            let listed = format!("{} Vulkan device(s): 0: {}", there.len(), name(first));
            assert!(err.contains(&listed), "{err}");
        }
    }

    /// With the backend built, CUDA opens where the driver finds a GPU and
    /// otherwise says what to check, naming the device asked for.
    #[cfg(feature = "cuda")]
    #[test]
    fn cuda_opens_or_says_why() {
        match DeviceSpec::Cuda(0).open() {
            Ok(device) => assert!(!name(&device).is_empty()),
            Err(e) => {
                let err = e.to_string();
                assert!(err.contains("no device cuda:0 on this machine"), "{err}");
                assert!(err.contains("nvidia-smi"), "{err}");
            }
        }
    }

    #[cfg(not(feature = "vulkan"))]
    #[test]
    fn vulkan_not_built_is_refused() {
        let err = DeviceSpec::Vulkan(1).open().unwrap_err().to_string();
        assert!(err.contains("vulkan:1"), "{err}");
        assert!(err.contains("--features vulkan"), "{err}");
    }
}
