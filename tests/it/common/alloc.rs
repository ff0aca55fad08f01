//! The one counting allocator of the allocation tests: `System`, counting every allocation (alloc,
//! alloc_zeroed, realloc) a thread makes while it tracks. Each thread has its own count, so tests
//! running beside each other in this binary never add to each other's figures.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The test binary's global allocator (installed in `main.rs`).
pub struct Counting;

thread_local! {
    // Const-initialised and without a destructor: reading or writing them never allocates.
    static TRACKING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: a thread being torn down still allocates and frees; it is simply not counted.
    let _ = TRACKING.try_with(|tracking| {
        if tracking.get() {
            let _ = COUNT.try_with(|n| n.set(n.get() + 1));
        }
    });
}

// SAFETY: every call is forwarded unchanged to `System`; counting touches only thread-locals that
// never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Turns this thread's tracking on or off; returns whether it was on.
fn set_tracking(on: bool) -> bool {
    TRACKING.with(|t| t.replace(on))
}

/// Number of allocations this thread makes while running `f` (the allocations of threads `f`
/// starts are not counted). Nests: an inner call's allocations count in the outer one too.
pub fn allocations_during(f: impl FnOnce()) -> u64 {
    let was = set_tracking(true);
    let before = COUNT.with(Cell::get);
    f();
    let n = COUNT.with(Cell::get) - before;
    set_tracking(was);
    n
}

/// Runs `f` with this thread's allocations not counted (inside [`allocations_during`]).
pub fn untracked<R>(f: impl FnOnce() -> R) -> R {
    let was = set_tracking(false);
    let r = f();
    set_tracking(was);
    r
}

#[test]
fn the_counter_counts_this_thread_only() {
    let one = allocations_during(|| {
        std::hint::black_box(Box::new(std::hint::black_box(1.0f64)));
    });
    assert_eq!(one, 1, "a Box is one allocation");
    let none = allocations_during(|| {
        untracked(|| std::hint::black_box(vec![0u8; 64]));
    });
    assert_eq!(none, 0, "untracked allocations are not counted");
    let other_thread = allocations_during(|| {
        // The spawn itself allocates on this thread; the worker's 100 boxes must not count.
        std::thread::spawn(|| {
            for i in 0..100u32 {
                std::hint::black_box(Box::new(i));
            }
        })
        .join()
        .unwrap();
    });
    assert!(
        other_thread < 100,
        "{other_thread} allocations: another thread's were counted"
    );
}
