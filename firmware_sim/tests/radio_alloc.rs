//! `Radio::step` and `Radio::inbox` do not allocate: a counting global allocator watches a
//! steady-state run with every fault on. Only allocations made on the measuring thread count:
//! libtest's own threads (e.g. its slow-test notices on a loaded machine) allocate too.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use firmware_sim::radio::{GilbertElliott, Profile, Radio, RadioConfig};

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// Set on the thread whose allocations are being counted.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTING.with(Cell::get) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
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

#[test]
fn steady_state_step_and_inbox_allocate_nothing() {
    let n = 11;
    let cfg = RadioConfig {
        profile: Profile::Nrf24,
        range: Some(1.0e3),
        loss: 0.05,
        burst: Some(GilbertElliott::default()),
        latency_steps: 3,
        // High duplicate and reorder rates push every inbox towards its worst case.
        duplicate_prob: 0.9,
        reorder_prob: 0.5,
        ber: 1e-3,
        frame_check: false,
    };
    // A clone must keep the reservations too.
    let mut radio = Radio::new(cfg, 32, n, 1).unwrap().clone();
    let pos = vec![(1.0f32, 2.0f32); n];
    let alive = vec![true; n];
    let msgs: Vec<[u8; 32]> = (0..n).map(|i| [i as u8; 32]).collect();
    let out: Vec<Option<&[u8]>> = msgs.iter().map(|m| Some(&m[..])).collect();
    let mut bytes = 0usize;
    let before = ALLOCS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    for t in 0..5_000u32 {
        radio.step(t, &pos, &alive, &out).unwrap();
        for j in 0..n {
            bytes += radio.inbox(j).map(|d| d.payload.len()).sum::<usize>();
        }
    }
    COUNTING.with(|c| c.set(false));
    let after = ALLOCS.load(Ordering::Relaxed);
    assert!(bytes > 0);
    assert_eq!(after - before, 0, "allocations during 5,000 steps");
    assert!(radio.stats().total.duplicates > 0);
}
