//! The daemon evaluates the reference on its control tick: no allocation there.

use vservo_control::Feature;
use vservo_reference::{Metadata, Reference, Sample};
use vservo_testkit::alloc::allocations;

#[global_allocator]
static ALLOC: vservo_testkit::alloc::CountingAlloc = vservo_testkit::alloc::CountingAlloc;

#[test]
fn evaluation_on_the_control_tick_allocates_nothing() {
    let samples = (0..200)
        .map(|i| Sample {
            t: i as f64 * 0.125,
            xi: Feature::new(i as f64, 0.0, 1.0, 0.01 * i as f64),
            dxi: Feature::new(8.0, 0.0, 0.0, 0.08),
            peak: 0.9,
            relay: 0,
            confidence: Some(1.0),
            interpolated: false,
        })
        .collect();
    let r = Reference::new(Metadata::new(256, 256, 0.125), samples).unwrap();
    assert!(allocations(|| drop(std::hint::black_box(vec![1u8; 16]))) > 0);
    let mut acc = 0.0;
    let during = allocations(|| {
        for k in 0..10_000 {
            let t = k as f64 * 0.003 - 1.0;
            let (xi, dxi) = r.sample_at(t);
            acc += xi.xi_x() + dxi.xi_x() + r.nearest_index(t) as f64;
            acc += f64::from(u8::from(r.is_past_end(t))) + r.evaluate(t).xi.theta();
        }
    });
    assert!(acc.is_finite());
    assert_eq!(during, 0, "sample_at/evaluate/nearest_index allocated");
}
