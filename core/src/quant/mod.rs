//! Post-training int8 quantisation (principle 5 of DESIGN.md: int8 stays integer end to end).
//!
//! - BatchNorm (eval mode) folds into the preceding conv: w' = w g / sqrt(v + eps),
//!   b' = beta - mean g / sqrt(v + eps) ([`crate::infer::fold::fold_batchnorm`], done when the f32 engine loads a model).
//! - Weights: symmetric int8 per output channel, s_w\[c\] = max |w'\[c\]| / 127, q = round(w' / s_w)
//!   in [-127, 127].
//! - Activations: symmetric int8 per tensor, zero point 0, s_x = max |x| / 127 over the
//!   calibration pairs (the calibration rule: the maximum, no clipping). After ReLU they use
//!   0..=127.
//! - Bias: int32, q_b = round(b' / (s_x s_w\[c\])).
//! - Requantisation: M\[c\] = s_x s_w\[c\] / s_y as a fixed-point multiplier and shift, computed
//!   once ([`crate::kernels::nhwc::requant::Requant`]); rounding half away from zero; bias, ReLU and the clamp fused
//!   after the integer GEMM.
//! - Output layer: the int32 accumulator is dequantised, y = acc s_x s_w\[c\].
//! - Mobile networks: before calibration, outlier channels of the layer outputs are scaled down by
//!   powers of two and their readers up ([`equalise`]: the f32 outputs keep their bits), so one
//!   per-tensor scale fits every channel; then each tensor's scale comes from a high quantile
//!   rather than the maximum ([`mobile`]).

pub mod equalise;
pub mod mobile;
pub mod quantize;
