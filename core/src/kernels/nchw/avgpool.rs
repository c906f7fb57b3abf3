//! Global average pooling over planes: each plane's mean, and its gradient spread back evenly.
//! Same contract as `reference::global_avg_pool_forward` / `global_avg_pool_backward`.

use super::GradOut;

/// Global average pooling over `planes` planes of `hw` values.
pub fn global_avg_pool_forward(planes: usize, hw: usize, x: &[f32], y: &mut [f32]) {
    assert!(x.len() == planes * hw && y.len() == planes && hw > 0);
    let scale = 1.0 / hw as f32;
    for (p, o) in y.iter_mut().enumerate() {
        *o = x[p * hw..(p + 1) * hw].iter().sum::<f32>() * scale;
    }
}

/// dx (+)= dy / hw spread over each plane.
pub fn global_avg_pool_backward(planes: usize, hw: usize, dy: &[f32], dx: GradOut<&mut [f32]>) {
    let overwrite = dx.is_overwrite();
    let dx = dx.into_inner();
    assert!(dx.len() == planes * hw && dy.len() == planes && hw > 0);
    let scale = 1.0 / hw as f32;
    for (p, plane) in dx.chunks_exact_mut(hw).enumerate() {
        let g = dy[p] * scale;
        if overwrite {
            plane.fill(g);
        } else {
            plane.iter_mut().for_each(|d| *d += g);
        }
    }
}
