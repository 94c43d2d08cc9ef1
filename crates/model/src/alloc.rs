//! A global allocator that keeps large freed blocks for reuse instead of returning them to the
//! kernel.
//!
//! Why: glibc serves blocks above its mmap threshold (at most 32 MiB) with fresh `mmap`s and
//! unmaps them on free, so every activation, gradient and im2col buffer of a training step is
//! faulted in and zeroed by the kernel page by page, again each step: a profile of the
//! `train/ac-yolo-n` bench row spent about a quarter of its CPU time in the kernel's page
//! clearing. The tensors of a step have the same sizes every step, so a per-size-class cache
//! of freed blocks serves nearly all of them from memory that is already mapped.
//!
//! A binary opts in with
//! `#[global_allocator] static A: CachingAlloc = CachingAlloc::new(MAX_CACHED_BYTES);`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Smallest block size cached (2^20 = 1 MiB): below it glibc reuses its heap anyway.
const MIN_LOG2: u32 = 20;
/// Largest block size cached (2^40).
const MAX_LOG2: u32 = 40;
/// Size classes per power of two: sizes round up by at most 1/8.
const SUB: usize = 8;
const CLASSES: usize = (MAX_LOG2 - MIN_LOG2 + 1) as usize * SUB;
/// Freed blocks kept per class.
const SLOTS: usize = 8;
/// Alignment of every cached block, so one serves any request of its class.
const PAGE: usize = 4096;

struct Free {
    blocks: [[usize; SLOTS]; CLASSES],
    len: [usize; CLASSES],
    bytes: usize,
}

/// The caching allocator; `max_cached` bounds the bytes held in the cache (not the heap).
pub struct CachingAlloc {
    max_cached: AtomicUsize,
    free: Mutex<Free>,
}

impl CachingAlloc {
    /// An empty cache holding at most `max_cached` bytes; `const` so it can be a static.
    pub const fn new(max_cached: usize) -> Self {
        Self {
            max_cached: AtomicUsize::new(max_cached),
            free: Mutex::new(Free {
                blocks: [[0; SLOTS]; CLASSES],
                len: [0; CLASSES],
                bytes: 0,
            }),
        }
    }

    /// Changes the bound (0 turns caching off for blocks freed from now on).
    pub fn set_max_cached(&self, bytes: usize) {
        self.max_cached.store(bytes, Ordering::Relaxed);
    }

    /// Bytes now held in the cache.
    pub fn cached_bytes(&self) -> usize {
        self.lock().bytes
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Free> {
        // A panic while holding the lock leaves the lists consistent (no partial updates).
        self.free.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn pop(&self, class: usize, size: usize) -> Option<*mut u8> {
        let mut f = self.lock();
        let n = f.len[class];
        if n == 0 {
            return None;
        }
        f.len[class] = n - 1;
        f.bytes -= size;
        Some(f.blocks[class][n - 1] as *mut u8)
    }

    /// Keeps the block when there is room; false when the caller must free it.
    fn push(&self, class: usize, size: usize, ptr: *mut u8) -> bool {
        let mut f = self.lock();
        let n = f.len[class];
        if n == SLOTS || f.bytes + size > self.max_cached.load(Ordering::Relaxed) {
            return false;
        }
        f.blocks[class][n] = ptr as usize;
        f.len[class] = n + 1;
        f.bytes += size;
        true
    }
}

/// The class of a request, and the size every block of that class has.
fn class(layout: Layout) -> Option<(usize, usize)> {
    let size = layout.size();
    if size < 1 << MIN_LOG2 || layout.align() > PAGE {
        return None;
    }
    let p = usize::BITS - 1 - size.leading_zeros();
    let step = 1usize << (p - SUB.trailing_zeros());
    let rounded = size.div_ceil(step) * step;
    let p = usize::BITS - 1 - rounded.leading_zeros();
    if p > MAX_LOG2 {
        return None;
    }
    let sub = (rounded >> (p - SUB.trailing_zeros())) - SUB;
    Some(((p - MIN_LOG2) as usize * SUB + sub, rounded))
}

fn block_layout(size: usize) -> Layout {
    // `size` is a multiple of a power of two >= 2^17, so this cannot fail.
    Layout::from_size_align(size, PAGE).expect("page-aligned class size")
}

unsafe impl GlobalAlloc for CachingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        match class(layout) {
            Some((c, size)) => self
                .pop(c, size)
                .unwrap_or_else(|| unsafe { System.alloc(block_layout(size)) }),
            None => unsafe { System.alloc(layout) },
        }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        match class(layout) {
            Some((c, size)) => match self.pop(c, size) {
                // Zeroing mapped memory is a fraction of faulting in fresh zero pages.
                Some(p) => unsafe {
                    p.write_bytes(0, layout.size());
                    p
                },
                None => unsafe { System.alloc_zeroed(block_layout(size)) },
            },
            None => unsafe { System.alloc_zeroed(layout) },
        }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        match class(layout) {
            Some((c, size)) => {
                if !self.push(c, size, ptr) {
                    unsafe { System.dealloc(ptr, block_layout(size)) }
                }
            }
            None => unsafe { System.dealloc(ptr, layout) },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_round_up_by_at_most_an_eighth() {
        let l = |s| Layout::from_size_align(s, 64).unwrap();
        assert_eq!(class(l((1 << 20) - 1)), None);
        assert_eq!(class(l(1 << 20)), Some((0, 1 << 20)));
        assert_eq!(class(l((1 << 20) + 1)), Some((1, (1 << 20) + (1 << 17))));
        // Just below the next power of two rounds up into its first class.
        assert_eq!(class(l((1 << 21) - 1)), Some((SUB, 1 << 21)));
        for s in [3 << 20, 5_000_000, 123_456_789] {
            let (_, r) = class(l(s)).unwrap();
            assert!(r >= s && r - s <= s / 8, "{s} -> {r}");
        }
        assert_eq!(class(Layout::from_size_align(1 << 22, 8192).unwrap()), None);
    }

    #[test]
    fn freed_blocks_are_reused_zeroed_and_bounded() {
        let a = CachingAlloc::new(8 << 20);
        let l = Layout::from_size_align(3 << 20, 64).unwrap();
        unsafe {
            let p = a.alloc(l);
            p.write_bytes(7, l.size());
            a.dealloc(p, l);
            assert_eq!(a.cached_bytes(), class(l).unwrap().1);
            let q = a.alloc_zeroed(l);
            assert_eq!(p, q, "the cached block is reused");
            assert!(
                std::slice::from_raw_parts(q, l.size())
                    .iter()
                    .all(|&b| b == 0)
            );
            assert_eq!(a.cached_bytes(), 0);
            // Over the bound: the third block goes back to the system.
            let ps: Vec<_> = (0..3).map(|_| a.alloc(l)).collect();
            for p in ps {
                a.dealloc(p, l);
            }
            assert_eq!(a.cached_bytes(), 2 * class(l).unwrap().1);
            // Small blocks are not cached.
            let s = Layout::from_size_align(100, 8).unwrap();
            let p = a.alloc(s);
            a.dealloc(p, s);
            assert_eq!(a.cached_bytes(), 2 * class(l).unwrap().1);
            a.set_max_cached(0);
            let p = a.alloc(s);
            a.dealloc(p, s);
            // Both cached blocks are still served; freed ones are no longer kept.
            let p = a.alloc(l);
            let q = a.alloc(l);
            assert_eq!(a.cached_bytes(), 0);
            a.dealloc(q, l);
            a.dealloc(p, l);
            assert_eq!(a.cached_bytes(), 0, "off: nothing more is kept");
        }
    }
}
