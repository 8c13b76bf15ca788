#![allow(
    unsafe_code,
    reason = "a counting global allocator needs unsafe impl GlobalAlloc"
)]
//! The daemon evaluates the reference on its control tick: no allocation there.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use vservo_control::Feature;
use vservo_reference::{Metadata, Reference, Sample};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// Delegates to the system allocator and counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn evaluation_on_the_control_tick_allocates_nothing() {
    let samples = (0..200)
        .map(|i| Sample {
            t: i as f64 * 0.125,
            xi: Feature::new(i as f64, 0.0, 1.0, 0.01 * i as f64),
            dxi: Feature::new(8.0, 0.0, 0.0, 0.08),
            peak: 0.9,
            relay: 0,
            interpolated: false,
        })
        .collect();
    let r = Reference::new(Metadata::new(256, 256, 0.125), samples).unwrap();
    let before = ALLOCS.load(Ordering::Relaxed);
    let mut acc = 0.0;
    for k in 0..10_000 {
        let t = k as f64 * 0.003 - 1.0;
        let (xi, dxi) = r.sample_at(t);
        acc += xi.xi_x() + dxi.xi_x() + r.nearest_index(t) as f64;
        acc += f64::from(u8::from(r.is_past_end(t))) + r.evaluate(t).xi.theta();
    }
    let after = ALLOCS.load(Ordering::Relaxed);
    assert!(acc.is_finite());
    assert_eq!(
        after - before,
        0,
        "sample_at/evaluate/nearest_index allocated"
    );
}
