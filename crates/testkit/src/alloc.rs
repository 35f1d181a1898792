//! A counting global allocator for the no-allocation tests: forwards to the system
//! allocator and counts, per thread, every `alloc` and `realloc` (not `dealloc`).
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: imupose_testkit::alloc::Counting = imupose_testkit::alloc::Counting;
//! let before = imupose_testkit::alloc::allocations_on_this_thread();
//! ```
//!
//! A thread can also [`arm_trace`] itself: its next allocation then records a backtrace
//! ([`traces`]), so a failing no-allocation test says where it allocated.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Mutex;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    /// Armed: the next allocation on this thread records a backtrace.
    static ARMED: Cell<bool> = const { Cell::new(false) };
    /// Inside the backtrace capture (its own allocations are neither counted nor traced).
    static TRACING: Cell<bool> = const { Cell::new(false) };
}

/// Backtraces recorded by armed threads (at most [`MAX_TRACES`]), each with the
/// thread's allocation count when it was taken.
static TRACES: Mutex<Vec<(u64, String)>> = Mutex::new(Vec::new());

/// How many backtraces are kept.
pub const MAX_TRACES: usize = 4;

/// The counting allocator (install it with `#[global_allocator]`).
pub struct Counting;

fn count() {
    if TRACING.with(Cell::get) {
        return;
    }
    let n = ALLOCS.with(|c| {
        c.set(c.get() + 1);
        c.get()
    });
    if ARMED.with(Cell::get) {
        ARMED.with(|a| a.set(false));
        TRACING.with(|t| t.set(true));
        if let Ok(mut traces) = TRACES.lock()
            && traces.len() < MAX_TRACES
        {
            let trace = std::backtrace::Backtrace::force_capture().to_string();
            traces.push((n, trace));
        }
        TRACING.with(|t| t.set(false));
    }
}

// SAFETY: forwards to the system allocator; only adds thread-local counters (const
// initialised, no destructor, so touching them cannot allocate). The backtrace capture
// allocates, re-entering `alloc`, which the TRACING flag turns into a plain forward.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations (alloc, alloc_zeroed, realloc) made so far by the calling thread while
/// [`Counting`] is the global allocator (0 otherwise).
pub fn allocations_on_this_thread() -> u64 {
    ALLOCS.with(Cell::get)
}

/// The calling thread's next allocation records its backtrace (the first
/// [`MAX_TRACES`] records in the process are kept: [`traces`]).
pub fn arm_trace() {
    ARMED.with(|a| a.set(true));
}

/// Stops tracing the calling thread's allocations.
pub fn disarm_trace() {
    ARMED.with(|a| a.set(false));
}

/// The backtraces recorded so far, each with the allocation count (of its thread) of the
/// allocation it shows.
pub fn traces() -> Vec<(u64, String)> {
    TRACES.lock().map(|t| t.clone()).unwrap_or_default()
}
