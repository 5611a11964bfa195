//! Buffers the kernels share: raw output pointers that cross rayon tasks,
//! per-thread scratch, and output buffers that are not zero-filled.

use std::cell::RefCell;
use std::mem::MaybeUninit;

/// Raw pointer that may cross rayon tasks; every user writes disjoint ranges.
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr(pub *mut f32);
unsafe impl Send for SyncPtr {}
unsafe impl Sync for SyncPtr {}

impl SyncPtr {
    /// The pointer, through the (Sync) wrapper: a closure that calls this
    /// captures the wrapper, not its raw field.
    pub fn ptr(self) -> *mut f32 {
        self.0
    }
}

thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Run `f` with a per-thread scratch slice of `len` floats (contents undefined).
pub(crate) fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    SCRATCH.with(|cell| {
        let mut v = cell.take();
        if v.len() < len {
            v.resize(len, 0.0);
        }
        let r = f(&mut v[..len]);
        cell.replace(v);
        r
    })
}

/// An output buffer that a kernel writes completely before anything reads
/// it. Not zero-filling it first saves a write pass over every activation
/// (a few percent of a forward). Debug builds, the tests among them, fill it
/// with NaN instead, so an element a kernel forgot shows up in the
/// comparisons against candle's ops.
pub(crate) struct Unfilled(Vec<MaybeUninit<f32>>);

impl Unfilled {
    pub fn new(len: usize) -> Unfilled {
        let mut v = Vec::with_capacity(len);
        // SAFETY: `MaybeUninit` elements need no initialisation.
        unsafe { v.set_len(len) };
        if cfg!(debug_assertions) {
            v.fill(MaybeUninit::new(f32::NAN));
        }
        Unfilled(v)
    }

    pub fn slots(&mut self) -> &mut [MaybeUninit<f32>] {
        &mut self.0
    }

    /// The elements as floats, for a buffer that is reused after this read.
    ///
    /// # Safety
    /// Every element must have been written.
    pub unsafe fn assume_init_ref(&self) -> &[f32] {
        // SAFETY: `MaybeUninit<f32>` has the layout of `f32`; the caller
        // vouches that all are written.
        std::slice::from_raw_parts(self.0.as_ptr() as *const f32, self.0.len())
    }

    /// # Safety
    /// Every element must have been written.
    pub unsafe fn assume_init(self) -> Vec<f32> {
        let mut v = std::mem::ManuallyDrop::new(self.0);
        // SAFETY: same allocation, length and capacity; `MaybeUninit<f32>` has
        // the layout of `f32`, and the caller vouches that all are written.
        Vec::from_raw_parts(v.as_mut_ptr() as *mut f32, v.len(), v.capacity())
    }
}
