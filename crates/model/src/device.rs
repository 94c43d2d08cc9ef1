//! Backend choice. Flex (burn's pure-Rust CPU backend) is the default: measured faster than
//! NdArray on `ac-yolo-n` (see README); NdArray and wgpu are cargo features.

use burn::prelude::*;

/// The inference device named by `name` (`flex`, `ndarray`, `wgpu`), Flex by default.
pub fn device(name: Option<&str>) -> anyhow::Result<Device> {
    match name.unwrap_or("flex") {
        "flex" | "cpu" => Ok(Device::flex()),
        #[cfg(feature = "ndarray")]
        "ndarray" => Ok(Device::ndarray()),
        #[cfg(feature = "wgpu")]
        "wgpu" | "gpu" => Ok(Device::wgpu(Default::default())),
        other => anyhow::bail!(
            "unknown or not compiled-in backend '{other}' (built with: flex{}{})",
            if cfg!(feature = "ndarray") {
                ", ndarray"
            } else {
                ""
            },
            if cfg!(feature = "wgpu") { ", wgpu" } else { "" }
        ),
    }
}
