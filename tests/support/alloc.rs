//! A counting global allocator for the no-allocation tests: forwards to the system
//! allocator and counts, per thread, every `alloc` and `realloc` (not `dealloc`).
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: imupose_e2e::alloc::Counting = imupose_e2e::alloc::Counting;
//! let before = imupose_e2e::alloc::allocations_on_this_thread();
//! ```

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

/// The counting allocator (install it with `#[global_allocator]`).
pub struct Counting;

// SAFETY: forwards to the system allocator; only adds a thread-local counter (const
// initialised, no destructor, so touching it cannot allocate or re-enter).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations (alloc, alloc_zeroed, realloc) made so far by the calling thread while
/// [`Counting`] is the global allocator (0 otherwise).
pub fn allocations_on_this_thread() -> u64 {
    ALLOCS.with(Cell::get)
}
