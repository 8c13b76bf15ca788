//! The per-frame calls allocate nothing after warm-up (DESIGN §2: plan once, reuse buffers).

mod util;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use util::{Texture, render};
use vservo_vision::{Calibration, Config, ImageView, Registrar, Undistorter};

/// Counts every allocation made through the global allocator.
struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

#[allow(
    unsafe_code,
    reason = "a global allocator must implement the unsafe GlobalAlloc trait"
)]
// SAFETY: every method forwards to `System` with the caller's arguments unchanged, so the
// GlobalAlloc contract holds exactly as for `System`; the counter has no effect on memory.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: forwarded unchanged; the caller upholds `alloc`'s contract.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: as above; `ptr` was allocated by `System` through this allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn register_register_near_translate_and_undistort_allocate_nothing_after_warm_up() {
    let n = 128;
    let tex = Texture::new(5);
    let key = render(&tex, n, n, (0.0, 0.0), 1.0, 0.0, 1.0, 1);
    let frames: Vec<Vec<u8>> = (0..4)
        .map(|i| {
            render(
                &tex,
                n,
                n,
                (i as f64 * 3.0, -2.0),
                1.0 + 0.05 * i as f64,
                0.7 * i as f64,
                1.0,
                9 + i,
            )
        })
        .chain(std::iter::once(
            // Another texture: a low confidence, so the log-polar candidates are tried too.
            render(&Texture::new(77), n, n, (0.0, 0.0), 1.0, 0.0, 1.0, 3),
        ))
        .collect();
    let mut reg = Registrar::new(Config::new(n, n)).expect("plan");
    let mut cal = Calibration::pinhole(150.0, 150.0, 63.5, 63.5);
    cal.distortion = [-0.2, 0.05, 0.001, -0.001, 0.0];
    let und = Undistorter::new(&cal, n, n).expect("remap table");
    let mut undistorted = vec![0u8; n * n];
    // A mask set before the loop: the masked path must not allocate either.
    let mask: Vec<u8> = (0..n * n)
        .map(|i| u8::from(i % n < 20 && i / n > 90) * 255)
        .collect();
    let mut masked = Registrar::new(Config::new(n, n)).expect("plan");
    masked
        .set_key(&ImageView::new(n, n, &key).expect("view"))
        .expect("key");
    masked
        .set_mask(Some(&ImageView::new(n, n, &mask).expect("view")))
        .expect("mask");
    let _ = masked
        .register(&ImageView::new(n, n, &frames[0]).expect("view"))
        .expect("register");
    reg.set_key(&ImageView::new(n, n, &key).expect("view"))
        .expect("key");
    // Warm-up: the first calls may touch lazily initialised runtime state.
    let _ = reg
        .register(&ImageView::new(n, n, &frames[0]).expect("view"))
        .expect("register");
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    let mut peaks = 0.0;
    for _ in 0..3 {
        for f in &frames {
            let view = ImageView::new(n, n, f).expect("view");
            let r = reg.register(&view).expect("register");
            peaks += r.peak;
            // From the frame's own registration, and from a wrong prior (the fallback).
            peaks += reg.register_near(&view, &r.feature).expect("near").peak;
            let wrong = vservo_vision::Feature::new(0.0, 0.0, 1.0, r.feature.theta() + 1.6);
            peaks += reg.register_near(&view, &wrong).expect("near").peak;
            peaks += reg.translate(&view).expect("poc").peak;
            peaks += masked.register(&view).expect("register").peak;
            und.undistort(&view, &mut undistorted).expect("undistort");
            peaks += f64::from(undistorted[n * n / 2]) * 1e-6;
        }
    }
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    assert_eq!(
        after - before,
        0,
        "per-frame calls allocated {} times",
        after - before
    );
    assert!(peaks > 1.0, "the calls did real work");
}
