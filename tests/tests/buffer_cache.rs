//! The process-wide buffer cache (homnet_core::buffers) under a training step's pattern, alone
//! in its test binary so that no other test shares the cache: every step drops a large tensor
//! built from a plain Vec (as a batch's input is), which no request takes again, beside tensors
//! whose buffers are reused. Before idle eviction such buffers piled up to the cache's 8 GB
//! limit: a long training run held gigabytes of idle memory (8.4 GB resident, measured).

use homnet_core::buffers::{cache_ops, cached_bytes, MAX_IDLE_OPS, MIN_POOLED};
use homnet_core::Tensor;

#[test]
fn buffers_no_request_takes_again_do_not_pile_up() {
    let n = MIN_POOLED; // 1 MB: the smallest pooled buffer
    let mut at_500 = 0;
    for step in 0..2_000 {
        let input = Tensor::new(&[n], vec![0.5; n]).unwrap(); // a plain Vec: never taken again
        let act = Tensor::zeros(&[n + 16]).unwrap(); // taken from the cache from step 1 on
        let grad = Tensor::zeros(&[2 * n]).unwrap();
        drop((input, act, grad));
        if step == 500 {
            at_500 = cached_bytes();
        }
    }
    let end = cached_bytes();
    let per_step = cache_ops() / 2_000;
    // 5 operations per step: a stale input buffer lives MAX_IDLE_OPS / 5 steps at most.
    let bound = (MAX_IDLE_OPS / per_step + 2) as usize * n * 4 + 3 * (2 * n + 16) * 4;
    println!(
        "cached after 500 steps {at_500} bytes, after 2,000 {end} ({per_step} operations per step, bound {bound})"
    );
    assert!(end <= bound, "{end} bytes cached after 2,000 steps (bound {bound}): idle buffers pile up");
    assert!(end <= at_500 + 2 * n * 4, "{at_500} bytes at step 500, {end} at 2,000: the cache grows with the steps");
}
