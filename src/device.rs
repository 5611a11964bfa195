//! Where the networks run: `--device cpu|cuda|cuda:N` and `model.device`.
//!
//! CPU is the default and the only device of a build without the `cuda`
//! feature; there `cuda` is refused at start, naming the build script. A CUDA
//! build opens the device at start too, so a machine without a GPU or driver
//! fails before serving anything. On a CUDA device the networks take candle's
//! stock ops: the project's kernels ([`crate::kernels::serves`]) are CPU-only.

use std::fmt;
use std::str::FromStr;

use candle_core::Device;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A device as named on the command line or in the config.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum DeviceSpec {
    #[default]
    Cpu,
    /// The CUDA device with this ordinal (`cuda` = `cuda:0`).
    Cuda(usize),
}

/// Whether this binary was built with the `cuda` feature.
pub const CUDA_BUILT: bool = cfg!(feature = "cuda");

impl FromStr for DeviceSpec {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let t = s.trim().to_ascii_lowercase();
        match t.as_str() {
            "cpu" => return Ok(DeviceSpec::Cpu),
            "cuda" | "gpu" => return Ok(DeviceSpec::Cuda(0)),
            _ => {}
        }
        if let Some(n) = t.strip_prefix("cuda:") {
            if let Ok(n) = n.parse::<usize>() {
                return Ok(DeviceSpec::Cuda(n));
            }
        }
        Err(Error::Config(format!(
            "unknown device '{s}' (known: cpu, cuda, cuda:N with N the GPU's ordinal)"
        )))
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSpec::Cpu => f.write_str("cpu"),
            DeviceSpec::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

impl Serialize for DeviceSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for DeviceSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        crate::model::spec::deserialize_from_str(d)
    }
}

impl DeviceSpec {
    pub fn is_cuda(&self) -> bool {
        matches!(self, DeviceSpec::Cuda(_))
    }

    /// The candle device, opened now: errors (never panics) where this build
    /// has no CUDA support or the GPU cannot be opened.
    pub fn open(&self) -> Result<Device> {
        match *self {
            DeviceSpec::Cpu => Ok(Device::Cpu),
            DeviceSpec::Cuda(n) => open_cuda(n),
        }
    }
}

#[cfg(feature = "cuda")]
fn open_cuda(n: usize) -> Result<Device> {
    // cudarc reports a missing driver or GPU as an error; a panic inside
    // candle or cudarc is caught too, so `--device cuda` never aborts.
    let opened = std::panic::catch_unwind(|| Device::new_cuda(n));
    let reason = match opened {
        Ok(Ok(d)) => return Ok(d),
        // The error without the backtrace candle attaches to it.
        Ok(Err(candle_core::Error::WithBacktrace { inner, .. })) => inner.to_string(),
        Ok(Err(e)) => e.to_string(),
        Err(p) => p
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "panic".into()),
    };
    Err(Error::Config(format!(
        "device cuda:{n}: cannot open the CUDA device ({reason}); this needs an NVIDIA GPU \
         and its driver (libcuda.so.1, see nvidia-smi); --device cpu runs without one"
    )))
}

#[cfg(not(feature = "cuda"))]
fn open_cuda(n: usize) -> Result<Device> {
    Err(Error::Config(format!(
        "device cuda:{n}: this graspd was built without CUDA support; build one with \
         tools/cuda_build.sh (cargo build --release --features cuda, see docs/gpu.md) \
         or use --device cpu"
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_device_names() {
        assert_eq!("cpu".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cpu);
        assert_eq!(" CPU ".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cpu);
        assert_eq!("cuda".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(0));
        assert_eq!("cuda:0".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(0));
        assert_eq!("CUDA:3".parse::<DeviceSpec>().unwrap(), DeviceSpec::Cuda(3));
        assert_eq!(DeviceSpec::default(), DeviceSpec::Cpu);
    }

    #[test]
    fn refuses_bad_device_names() {
        for bad in [
            "", "cuda:", "cuda:x", "cuda:-1", "cuda0", "metal", "cuda:1:2",
        ] {
            let e = bad.parse::<DeviceSpec>().unwrap_err().to_string();
            assert!(e.contains("unknown device"), "{bad}: {e}");
            assert!(e.contains("cpu, cuda, cuda:N"), "{bad}: {e}");
        }
    }

    #[test]
    fn displays_round_trip() {
        for d in [DeviceSpec::Cpu, DeviceSpec::Cuda(0), DeviceSpec::Cuda(7)] {
            assert_eq!(d.to_string().parse::<DeviceSpec>().unwrap(), d);
        }
        assert_eq!(DeviceSpec::Cuda(0).to_string(), "cuda:0");
    }

    #[test]
    fn cpu_opens_everywhere() {
        assert!(DeviceSpec::Cpu.open().unwrap().is_cpu());
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn a_cpu_build_refuses_cuda_naming_the_build_script() {
        let e = DeviceSpec::Cuda(0).open().unwrap_err().to_string();
        assert!(e.contains("built without CUDA support"), "{e}");
        assert!(e.contains("tools/cuda_build.sh"), "{e}");
    }
}
