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
    /// Requests below this go to the system allocator as they are (fixed at construction,
    /// so a block is freed by the rule it was allocated by).
    min_bytes: usize,
    free: Mutex<Free>,
}

impl CachingAlloc {
    /// An empty cache holding at most `max_cached` bytes; `const` so it can be a static.
    pub const fn new(max_cached: usize) -> Self {
        Self::with_min(max_cached, 1 << MIN_LOG2)
    }

    /// The inference binaries' allocator (predict, eval, deploy, forward, bench_predict):
    /// blocks of 4 MiB and more cached, at most 1 GiB held. Without it every activation glibc
    /// maps afresh or trims is faulted in and zeroed page by page on every pass
    /// (bench_predict, 640 px, batch 8: 0.58-0.64x the time with it; peak memory 325 -> 539
    /// MiB for ca-yolov7-n; 320 px, batch 1 unchanged).
    pub const fn for_inference() -> Self {
        Self::with_min(1 << 30, 4 << 20)
    }

    /// [`Self::new`], caching only blocks of at least `min_bytes` (never below 1 MiB). The
    /// inference binaries take 4 MiB: the activations that glibc maps afresh or trims, while
    /// the small blocks stay with its own heap reuse (caching from 1 MiB measured 1.09-1.19x
    /// slower at 320 px, batch 1; from 4 MiB unchanged there, 0.58-0.64x at 640 px, batch 8;
    /// from 32 MiB 0.72-0.76x).
    pub const fn with_min(max_cached: usize, min_bytes: usize) -> Self {
        Self {
            max_cached: AtomicUsize::new(max_cached),
            min_bytes: if min_bytes > 1 << MIN_LOG2 {
                min_bytes
            } else {
                1 << MIN_LOG2
            },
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

    /// [`class`] for requests of at least `min_bytes`, else `None` (the system allocator's).
    /// A pure function of the layout: `min_bytes` never changes.
    fn class_of(&self, layout: Layout) -> Option<(usize, usize, Layout)> {
        (layout.size() >= self.min_bytes)
            .then(|| class(layout))
            .flatten()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Free> {
        // A panic while holding the lock leaves the lists consistent (no partial updates).
        self.free.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A cached block of class `class` (all `size` bytes), if one is kept. Nothing here
    /// panics: this runs inside the global allocator, which must not unwind.
    fn pop(&self, class: usize, size: usize) -> Option<*mut u8> {
        let mut f = self.lock();
        let Free { blocks, len, bytes } = &mut *f;
        let n = len.get_mut(class)?;
        let top = n.checked_sub(1)?;
        let ptr = *blocks.get(class)?.get(top)?;
        *n = top;
        *bytes = bytes.saturating_sub(size);
        Some(ptr as *mut u8)
    }

    /// Keeps the block when there is room; false when the caller must free it. Panic-free as
    /// [`Self::pop`].
    fn push(&self, class: usize, size: usize, ptr: *mut u8) -> bool {
        let mut f = self.lock();
        let Free { blocks, len, bytes } = &mut *f;
        let max = self.max_cached.load(Ordering::Relaxed);
        let Some(total) = bytes.checked_add(size).filter(|&t| t <= max) else {
            return false;
        };
        let (Some(n), Some(slots)) = (len.get_mut(class), blocks.get_mut(class)) else {
            return false;
        };
        let Some(slot) = slots.get_mut(*n) else {
            return false; // the class's slots are full
        };
        *slot = ptr as usize;
        *n += 1;
        *bytes = total;
        true
    }
}

/// The class of a request, the size every block of that class has and the layout its
/// blocks are allocated with; `None` for a request served by the system allocator as it is.
/// A pure function of the layout, so a block is freed with the layout it was allocated with.
/// Checked arithmetic, no panics: it runs inside the global allocator.
fn class(layout: Layout) -> Option<(usize, usize, Layout)> {
    let size = layout.size();
    if size < 1 << MIN_LOG2 || layout.align() > PAGE {
        return None;
    }
    // size >= 2^20, so p >= 20 and the shifts below are in range.
    let p = usize::BITS - 1 - size.leading_zeros();
    let step = 1usize << (p - SUB.trailing_zeros());
    let rounded = size.div_ceil(step).checked_mul(step)?;
    let p = usize::BITS - 1 - rounded.leading_zeros();
    if p > MAX_LOG2 {
        return None;
    }
    let sub = (rounded >> (p - SUB.trailing_zeros())).checked_sub(SUB)?;
    let index = ((p - MIN_LOG2) as usize * SUB).checked_add(sub)?;
    let block = Layout::from_size_align(rounded, PAGE).ok()?;
    (index < CLASSES).then_some((index, rounded, block))
}

// SAFETY: every block handed out is one the system allocator gave for at least the request's
// size at page alignment (a class block, `size >= layout.size()`, `PAGE >= layout.align()`) or
// for the request's layout itself; a block is freed, or cached, under the class its layout
// gives, the same at allocation and at free ([`CachingAlloc::class_of`] is a pure function of
// the layout: `min_bytes` is fixed at construction), so
// the system allocator gets back each block with the layout it was allocated with. A cached
// block is in no one's hands: freed by its owner, it is given to one new owner by `pop`, under
// the lock.
unsafe impl GlobalAlloc for CachingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        match self.class_of(layout) {
            Some((c, size, block)) => self.pop(c, size).unwrap_or_else(|| {
                // SAFETY: `block` has a non-zero size (at least 2^20).
                unsafe { System.alloc(block) }
            }),
            // SAFETY: the caller's layout, with GlobalAlloc::alloc's own contract.
            None => unsafe { System.alloc(layout) },
        }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        match self.class_of(layout) {
            Some((c, size, block)) => match self.pop(c, size) {
                // Zeroing mapped memory is a fraction of faulting in fresh zero pages.
                // SAFETY: a cached block of its class holds `size >= layout.size()` bytes, and
                // is this caller's alone now.
                Some(p) => unsafe {
                    p.write_bytes(0, layout.size());
                    p
                },
                // SAFETY: `block` has a non-zero size (at least 2^20).
                None => unsafe { System.alloc_zeroed(block) },
            },
            // SAFETY: the caller's layout, with GlobalAlloc::alloc_zeroed's own contract.
            None => unsafe { System.alloc_zeroed(layout) },
        }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        match self.class_of(layout) {
            Some((c, size, block)) => {
                if !self.push(c, size, ptr) {
                    // SAFETY: `ptr` came from this allocator with `layout` (the caller's
                    // promise), so from the system allocator with `block` (class is a pure
                    // function of the layout).
                    unsafe { System.dealloc(ptr, block) }
                }
            }
            // SAFETY: `ptr` came from the system allocator with this `layout` (as above).
            None => unsafe { System.dealloc(ptr, layout) },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`class`] without the block layout.
    fn sized(layout: Layout) -> Option<(usize, usize)> {
        class(layout).map(|(c, size, _)| (c, size))
    }

    #[test]
    fn classes_round_up_by_at_most_an_eighth() {
        let l = |s| Layout::from_size_align(s, 64).unwrap();
        assert_eq!(sized(l((1 << 20) - 1)), None);
        assert_eq!(sized(l(1 << 20)), Some((0, 1 << 20)));
        assert_eq!(sized(l((1 << 20) + 1)), Some((1, (1 << 20) + (1 << 17))));
        // Just below the next power of two rounds up into its first class.
        assert_eq!(sized(l((1 << 21) - 1)), Some((SUB, 1 << 21)));
        for s in [3 << 20, 5_000_000, 123_456_789] {
            let (_, r) = sized(l(s)).unwrap();
            assert!(r >= s && r - s <= s / 8, "{s} -> {r}");
        }
        assert_eq!(sized(Layout::from_size_align(1 << 22, 8192).unwrap()), None);
    }

    /// Sizes up to the largest a layout allows: no overflow, no panic (this runs inside the
    /// global allocator), the system allocator for what no class holds.
    #[test]
    fn huge_sizes_fall_through_to_the_system() {
        let max = isize::MAX as usize - (PAGE - 1);
        for size in [1 << 41, (1 << 41) - 1, max, max / 2 + 1, usize::MAX >> 2] {
            let l = Layout::from_size_align(size, 64).unwrap();
            assert_eq!(sized(l), None, "{size}");
        }
        // The largest class: 2^40, its block page-aligned and of the class's size.
        let (c, size, block) = class(Layout::from_size_align(1 << 40, 64).unwrap()).unwrap();
        assert_eq!((c, size), (CLASSES - SUB, 1 << 40));
        assert_eq!((block.size(), block.align()), (1 << 40, PAGE));
        let (c, _, _) = class(Layout::from_size_align((1 << 40) + (7 << 37), 8).unwrap()).unwrap();
        assert_eq!(c, CLASSES - 1, "the last class is the last index");
    }

    #[test]
    fn freed_blocks_are_reused_zeroed_and_bounded() {
        let a = CachingAlloc::new(8 << 20);
        let l = Layout::from_size_align(3 << 20, 64).unwrap();
        // SAFETY: every block is freed once, with the layout it was allocated with, and
        // written or read only within its size while allocated.
        unsafe {
            let p = a.alloc(l);
            p.write_bytes(7, l.size());
            a.dealloc(p, l);
            assert_eq!(a.cached_bytes(), sized(l).unwrap().1);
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
            assert_eq!(a.cached_bytes(), 2 * sized(l).unwrap().1);
            // Small blocks are not cached.
            let s = Layout::from_size_align(100, 8).unwrap();
            let p = a.alloc(s);
            a.dealloc(p, s);
            assert_eq!(a.cached_bytes(), 2 * sized(l).unwrap().1);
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

    #[test]
    fn blocks_below_the_minimum_are_the_systems() {
        let a = CachingAlloc::with_min(1 << 30, 32 << 20);
        let small = Layout::from_size_align(16 << 20, 8).unwrap();
        let large = Layout::from_size_align(40 << 20, 8).unwrap();
        assert!(a.class_of(small).is_none());
        assert_eq!(a.class_of(large), class(large));
        assert!(CachingAlloc::new(1).class_of(small).is_some());
    }
}
