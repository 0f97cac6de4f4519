//! Which candle device runs the RTN (`--device cpu|cuda[:N]|metal[:N]`). CUDA and Metal
//! need candle's backends compiled in (the crate's `cuda` / `metal` cargo features); a
//! build without them reports that clearly instead of failing deep inside candle.

use std::fmt;
use std::str::FromStr;

use candle_core::Device;

use super::RtnError;

/// A device named on the command line.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DeviceSpec {
    /// The CPU (candle's own thread pool; the default).
    #[default]
    Cpu,
    /// CUDA GPU number N (`cuda` = `cuda:0`).
    Cuda(usize),
    /// Apple Metal GPU number N (`metal` = `metal:0`).
    Metal(usize),
}

impl FromStr for DeviceSpec {
    type Err = RtnError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim().to_ascii_lowercase();
        let (kind, ordinal) = match s.split_once(':') {
            Some((k, n)) => {
                let n = n.parse::<usize>().map_err(|_| {
                    RtnError::InvalidConfig(format!("device `{s}`: `{n}` is not a GPU number"))
                })?;
                (k, n)
            }
            None => (s.as_str(), 0),
        };
        match kind {
            "cpu" if ordinal == 0 => Ok(Self::Cpu),
            "cuda" | "gpu" => Ok(Self::Cuda(ordinal)),
            "metal" => Ok(Self::Metal(ordinal)),
            _ => Err(RtnError::InvalidConfig(format!(
                "unknown device `{s}` (expected cpu, cuda, cuda:N, metal or metal:N)"
            ))),
        }
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cpu => f.write_str("cpu"),
            Self::Cuda(n) => write!(f, "cuda:{n}"),
            Self::Metal(n) => write!(f, "metal:{n}"),
        }
    }
}

impl DeviceSpec {
    /// Opens the device; a GPU this build has no backend for, or that is not present,
    /// is a [`RtnError::DeviceUnavailable`] saying what to do.
    pub fn open(&self) -> Result<Device, RtnError> {
        match *self {
            Self::Cpu => Ok(Device::Cpu),
            Self::Cuda(n) => {
                if !candle_core::utils::cuda_is_available() {
                    return Err(RtnError::DeviceUnavailable(format!(
                        "`{self}` asked for, but this rigidflow was built without CUDA \
                         support: rebuild with `cargo build --release --features cuda`"
                    )));
                }
                Device::new_cuda(n)
                    .map_err(|e| RtnError::DeviceUnavailable(format!("cannot open `{self}`: {e}")))
            }
            Self::Metal(n) => {
                if !candle_core::utils::metal_is_available() {
                    return Err(RtnError::DeviceUnavailable(format!(
                        "`{self}` asked for, but this rigidflow was built without Metal \
                         support: rebuild with `cargo build --release --features metal` (macOS)"
                    )));
                }
                Device::new_metal(n)
                    .map_err(|e| RtnError::DeviceUnavailable(format!("cannot open `{self}`: {e}")))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names_parse_and_print_back() {
        // Proves the accepted spellings and their canonical names, and that junk is an
        // error rather than a silent CPU fallback.
        for (text, spec) in [
            ("cpu", DeviceSpec::Cpu),
            ("CUDA", DeviceSpec::Cuda(0)),
            ("cuda:1", DeviceSpec::Cuda(1)),
            ("metal", DeviceSpec::Metal(0)),
        ] {
            assert_eq!(text.parse::<DeviceSpec>().unwrap(), spec, "{text}");
            assert_eq!(spec.to_string().parse::<DeviceSpec>().unwrap(), spec);
        }
        for bad in ["tpu", "cuda:x", "cpu:1", ""] {
            assert!(bad.parse::<DeviceSpec>().is_err(), "{bad}");
        }
    }

    #[test]
    fn gpu_without_its_backend_says_how_to_rebuild() {
        // Proves that in a build without the `cuda` feature `--device cuda` fails with a
        // message naming the feature (with the feature, it opens or reports the driver).
        assert!(matches!(DeviceSpec::Cpu.open(), Ok(Device::Cpu)));
        if !candle_core::utils::cuda_is_available() {
            let e = DeviceSpec::Cuda(0).open().unwrap_err().to_string();
            assert!(e.contains("--features cuda"), "{e}");
        }
    }
}
