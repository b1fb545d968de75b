//! A counting global allocator (per thread, so parallel tests do not disturb each other) and the
//! check that a step allocates nothing.

use sim::config::SimConfig;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|c| c.get())
}

#[test]
fn a_step_allocates_nothing() {
    let config = SimConfig::default();
    let mut env = super::env_on(&config, super::builtin("obstacles"), 5);
    let mut steps = 0;
    let mut step_allocations = 0;
    for tick in 0..2_000u32 {
        let action = [0.4, if (tick / 7) % 2 == 0 { 0.3 } else { -0.2 }];
        let before = allocations();
        let outcome = env.step(action).unwrap();
        step_allocations += allocations() - before;
        steps += 1;
        if outcome.terminal || outcome.truncated {
            env.reset(1000 + tick as u64, &sim::env::Start::Random).unwrap();
        }
    }
    // The counter itself works: a Vec allocates.
    let before = allocations();
    let v: Vec<u8> = Vec::with_capacity(16);
    assert!(allocations() > before && v.capacity() == 16);
    assert_eq!(step_allocations, 0, "{steps} steps allocated {step_allocations} times");
}
