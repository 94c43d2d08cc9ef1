//! Building blocks named after the papers' parts, one per file.

pub mod ac_fusion;
pub mod act;
pub mod act_kind;
pub mod cbam;
pub mod conv;
pub mod conv_train;
pub mod coord_attention;
pub mod csp;
pub mod depthwise;
pub mod elan;
pub mod fused;
pub mod fused_train;
pub mod gemm;
pub mod head;
pub mod inverted_residual;
pub mod max_pool;
pub mod mp;
pub mod repconv;
pub mod spp;

#[cfg(test)]
pub(crate) mod testing;

/// A fast path's switch for A/B benchmarks: on unless the environment sets `var=0`, read
/// once into `cell` (the path's own static).
pub(crate) fn env_switch(cell: &std::sync::OnceLock<bool>, var: &str) -> bool {
    *cell.get_or_init(|| std::env::var(var).as_deref() != Ok("0"))
}
