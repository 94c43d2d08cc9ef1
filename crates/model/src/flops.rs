//! FLOP counting from the layers themselves: while [`count`] runs a forward pass, every
//! convolution (and transposed convolution) adds `2 * out_elements * (in_ch / groups) * kh * kw`
//! (one multiply-add = 2 FLOPs), the convention of thop / ultralytics' `get_flops`.
//! Element-wise work (BN, activations, pooling) is not counted, as in those tools.

use std::cell::Cell;

thread_local! {
    static COUNTER: Cell<Option<f64>> = const { Cell::new(None) };
}

/// Runs `f` and returns its result with the FLOPs of the convolutions it executed.
pub fn count<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let outer = COUNTER.with(|c| c.replace(Some(0.0)));
    let out = f();
    let total = COUNTER.with(|c| c.replace(outer)).unwrap_or(0.0);
    (out, total)
}

/// Whether a [`count`] is running on this thread (its counter is the thread's own, so work
/// moved to another thread would go uncounted).
pub fn counting() -> bool {
    COUNTER.with(|c| c.get().is_some())
}

fn add(n: f64) {
    COUNTER.with(|c| {
        if let Some(v) = c.get() {
            c.set(Some(v + n));
        }
    });
}

/// A conv with weight `[out, in/groups, kh, kw]` that produced `[B, out, H, W]`.
pub fn record_conv(weight: &[usize; 4], output: &[usize; 4]) {
    let [_, in_per_group, kh, kw] = *weight;
    let out_elems: usize = output.iter().product();
    add(2.0 * (out_elems * in_per_group * kh * kw) as f64);
}

/// A transposed conv with weight `[in, out/groups, kh, kw]` applied to `[B, in, H, W]`:
/// every input element is scattered through `out/groups * kh * kw` multiply-adds.
pub fn record_conv_transpose(weight: &[usize; 4], input: &[usize; 4]) {
    let [_, out_per_group, kh, kw] = *weight;
    let in_elems: usize = input.iter().product();
    add(2.0 * (in_elems * out_per_group * kh * kw) as f64);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_only_inside() {
        record_conv(&[8, 3, 3, 3], &[1, 8, 10, 10]);
        let ((), n) = count(|| record_conv(&[8, 3, 3, 3], &[1, 8, 10, 10]));
        assert_eq!(n, 2.0 * 800.0 * 27.0);
        let ((), n) = count(|| ());
        assert_eq!(n, 0.0);
    }
}
