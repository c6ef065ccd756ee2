//! A counting global allocator for the zero-allocation tests: it wraps the
//! system allocator and counts the calls made on the test's own thread (the
//! test harness's threads may allocate at any time). A test binary that
//! declares `mod alloc_counter;` gets it as its global allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    /// Whether allocations on this thread count (const-initialised, so
    /// reading it does not allocate).
    pub static COUNTED: Cell<bool> = const { Cell::new(false) };
    /// This thread's count: the tests run in parallel threads.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    if COUNTED.with(Cell::get) {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: forwards to the system allocator unchanged; only counts calls.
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
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations counted on this thread so far.
pub fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

/// Runs `f` and returns its value with the allocations on this thread while it ran.
#[allow(dead_code)] // not every test binary uses every helper
pub fn counting<T>(f: impl FnOnce() -> T) -> (T, usize) {
    COUNTED.with(|c| c.set(true));
    let before = allocations();
    let value = f();
    let during = allocations() - before;
    COUNTED.with(|c| c.set(false));
    (value, during)
}
