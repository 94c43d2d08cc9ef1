//! Backend choice. Flex (burn's pure-Rust CPU backend) is the default: measured faster than
//! NdArray on `ac-yolo-n` (see README); NdArray, wgpu and CUDA are cargo features.
//!
//! A GPU device is brought up here, once per process, so that a machine without a usable
//! adapter fails at `--device` with an error naming the device rather than with a panic deep
//! inside the first convolution.

use burn::prelude::*;

/// A device that cannot be had: unknown, not compiled in, or failing its probe.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceError {
    /// A name `device` does not know.
    #[error("unknown device '{name}' (devices: {known}; this build has: {built})")]
    Unknown {
        /// The name given.
        name: String,
        /// Every device name.
        known: String,
        /// The devices of this build.
        built: String,
    },
    /// A backend this binary was built without.
    #[error(
        "device '{name}' is not compiled into this binary (built with: {built}); rebuild with \
         `cargo build --release --features citrus-model/{name}`"
    )]
    NotCompiled {
        /// The device.
        name: &'static str,
        /// The devices of this build.
        built: String,
    },
    /// The backend is compiled in but its device did not come up (the message says why).
    #[error("{0}")]
    Unavailable(String),
}

/// The devices `device` knows, whether or not this build has them.
pub const DEVICES: &[&str] = &["flex", "ndarray", "wgpu", "cuda"];

/// The backends compiled into this build.
pub fn compiled() -> Vec<&'static str> {
    let mut v = vec!["flex"];
    if cfg!(feature = "ndarray") {
        v.push("ndarray");
    }
    if cfg!(feature = "wgpu") {
        v.push("wgpu");
    }
    if cfg!(feature = "cuda") {
        v.push("cuda");
    }
    v
}

/// The device named by `name` (`flex`/`cpu`, `ndarray`, `wgpu`, `cuda`, or `gpu`: CUDA where
/// compiled in, else wgpu), Flex by default.
///
/// A GPU device is initialised and probed with one small tensor operation here; a missing
/// adapter or driver is an error naming the device.
pub fn device(name: Option<&str>) -> Result<Device, DeviceError> {
    let name = name.unwrap_or("flex");
    match name {
        "flex" | "cpu" => Ok(Device::flex()),
        "ndarray" => ndarray(),
        "wgpu" => wgpu(),
        "cuda" => cuda(),
        "gpu" if cfg!(feature = "cuda") => cuda(),
        "gpu" => wgpu(),
        other => Err(DeviceError::Unknown {
            name: other.to_string(),
            known: DEVICES.join(", "),
            built: compiled().join(", "),
        }),
    }
}

/// Whether `device` runs on a GPU (its work is queued, so timing it needs a `sync`).
pub fn is_gpu(device: &Device) -> bool {
    // Device equality is hardware identity: it ignores the autodiff wrapper.
    let cpu = *device == Device::flex() || ndarray().is_ok_and(|nd| *device == nd);
    !cpu
}

/// The error for a backend this binary was built without.
#[allow(dead_code)] // unused when every backend is compiled in
fn not_compiled(name: &'static str) -> DeviceError {
    DeviceError::NotCompiled {
        name,
        built: compiled().join(", "),
    }
}

#[cfg(feature = "ndarray")]
fn ndarray() -> Result<Device, DeviceError> {
    #[allow(deprecated)] // kept only to compare against Flex
    Ok(Device::ndarray())
}

#[cfg(not(feature = "ndarray"))]
fn ndarray() -> Result<Device, DeviceError> {
    Err(not_compiled("ndarray"))
}

#[cfg(feature = "wgpu")]
fn wgpu() -> Result<Device, DeviceError> {
    use std::sync::OnceLock;
    // burn registers one runtime per adapter selector and refuses a second `init`, while the
    // binaries ask for the device more than once (training and validation, say).
    static WGPU: OnceLock<Result<Device, String>> = OnceLock::new();
    WGPU.get_or_init(|| {
        let dev = Device::wgpu_options().init().map_err(|e| {
            format!(
                "device 'wgpu': no usable adapter ({e}); on a machine without a GPU, Mesa's \
                 software Vulkan works (Debian: `apt-get install mesa-vulkan-drivers`)"
            )
        })?;
        probe("wgpu", &dev)?;
        Ok(dev)
    })
    .clone()
    .map_err(DeviceError::Unavailable)
}

#[cfg(not(feature = "wgpu"))]
fn wgpu() -> Result<Device, DeviceError> {
    Err(not_compiled("wgpu"))
}

#[cfg(feature = "cuda")]
fn cuda() -> Result<Device, DeviceError> {
    use std::sync::OnceLock;
    static CUDA: OnceLock<Result<Device, String>> = OnceLock::new();
    CUDA.get_or_init(|| {
        // CUDA comes up lazily, on the first operation, and panics there when the driver or
        // the GPU is missing: `probe` turns that into the error.
        let dev = Device::cuda(0);
        probe("cuda", &dev)?;
        Ok(dev)
    })
    .clone()
    .map_err(DeviceError::Unavailable)
}

#[cfg(not(feature = "cuda"))]
fn cuda() -> Result<Device, DeviceError> {
    Err(not_compiled("cuda"))
}

/// Runs one tiny operation on `dev` and reads it back, catching the panic a backend raises
/// when its runtime cannot start.
#[cfg(any(feature = "wgpu", feature = "cuda"))]
fn probe(name: &str, dev: &Device) -> Result<(), String> {
    use std::panic::{AssertUnwindSafe, catch_unwind};
    // The default hook would print the backend's panic as if the program had crashed; the
    // message goes into the error instead. The hook is process-wide: for the one small
    // operation below (once per process), a panic on another thread would unwind unprinted.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let result = catch_unwind(AssertUnwindSafe(|| {
        let x = Tensor::<1>::from_floats([1.0, 2.0], dev);
        (x.clone() + x).sum().into_scalar::<f32>()
    }));
    std::panic::set_hook(hook);
    match result {
        Ok(v) if v == 6.0 => Ok(()),
        Ok(v) => Err(format!(
            "device '{name}' came up but computed 1+2+1+2 = {v}; refusing it"
        )),
        Err(panic) => {
            let msg = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("no message");
            Err(format!("device '{name}' failed to start: {msg}"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_and_missing_devices_are_errors() {
        let e = device(Some("tpu")).unwrap_err().to_string();
        assert!(e.contains("unknown device 'tpu'"), "{e}");
        #[cfg(not(feature = "cuda"))]
        {
            let e = device(Some("cuda")).unwrap_err().to_string();
            assert!(e.contains("--features citrus-model/cuda"), "{e}");
            assert!(e.contains("built with: flex"), "{e}");
        }
        #[cfg(not(feature = "wgpu"))]
        {
            let e = device(Some("wgpu")).unwrap_err().to_string();
            assert!(e.contains("--features citrus-model/wgpu"), "{e}");
        }
    }

    #[test]
    fn flex_is_the_cpu_default() {
        let d = device(None).unwrap();
        assert!(!is_gpu(&d));
        assert!(!is_gpu(&d.autodiff()));
    }
}
