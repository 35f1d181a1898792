//! A heap gauge: the system allocator, with the bytes it currently holds for the process
//! counted. The `imupose` binary installs it (`#[global_allocator]`); the daemon reports it
//! in `status.memory` so that a growing RSS can be told apart from a growing heap (a leak
//! grows both; allocator fragmentation and arenas grow only the RSS).
//!
//! Cost: one relaxed atomic add per allocation and per free.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering::Relaxed};

static LIVE: AtomicU64 = AtomicU64::new(0);
static PEAK: AtomicU64 = AtomicU64::new(0);
static ALLOCS: AtomicU64 = AtomicU64::new(0);
static INSTALLED: AtomicBool = AtomicBool::new(false);

/// The counting allocator (install it with `#[global_allocator]`).
pub struct Gauge;

fn grew(bytes: usize) {
    let live = LIVE.fetch_add(bytes as u64, Relaxed) + bytes as u64;
    PEAK.fetch_max(live, Relaxed);
}

/// Counts a fresh allocation of `bytes` when `p` is one; returns `p`.
fn counted(p: *mut u8, bytes: usize) -> *mut u8 {
    if !p.is_null() {
        INSTALLED.store(true, Relaxed);
        ALLOCS.fetch_add(1, Relaxed);
        grew(bytes);
    }
    p
}

fn shrank(bytes: usize) {
    LIVE.fetch_sub(bytes as u64, Relaxed);
}

// SAFETY: forwards every call to the system allocator unchanged; only adds relaxed atomic
// counters (statics, no allocation, no re-entry).
unsafe impl GlobalAlloc for Gauge {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        counted(unsafe { System.alloc(layout) }, layout.size())
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) };
        shrank(layout.size());
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        counted(unsafe { System.alloc_zeroed(layout) }, layout.size())
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            ALLOCS.fetch_add(1, Relaxed);
            shrank(layout.size());
            grew(new_size);
        }
        p
    }
}

/// What the gauge has counted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeapStats {
    /// Bytes currently allocated (requested sizes, without the allocator's overhead).
    pub live_bytes: u64,
    /// Largest `live_bytes` so far.
    pub peak_bytes: u64,
    /// Allocations and reallocations so far.
    pub allocations: u64,
}

/// The gauge's counts, or `None` when [`Gauge`] is not the global allocator.
pub fn stats() -> Option<HeapStats> {
    INSTALLED.load(Relaxed).then(|| HeapStats {
        live_bytes: LIVE.load(Relaxed),
        peak_bytes: PEAK.load(Relaxed),
        allocations: ALLOCS.load(Relaxed),
    })
}

/// Resident set size of this process, kB (`VmRSS` of `/proc/self/status`), if readable.
pub fn rss_kb() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

#[cfg(test)]
mod tests {
    #[test]
    fn rss_is_read_and_plausible() {
        let kb = super::rss_kb().expect("statm readable on Linux");
        assert!((100..100_000_000).contains(&kb), "{kb} kB");
    }
}
