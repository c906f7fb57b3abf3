//! The forward engine's kernels (`infer/`): batch 1, NHWC activations, 3x3 same convolutions
//! run two output rows at a time into a planned arena, forward only, in f32 and int8.
//!
//! - [`rows`]: the conv driver for this layout: im2col of two output rows, the precision's dot
//!   products (a closure), and the 2x2 max pool as soon as its two rows exist; also the driver
//!   for kernels that read the input themselves and for Winograd's 2x2 output tiles.
//! - [`dots_f32`], [`dots_int8`]: dot products of `k_pad`-long rows (the f32 engine's exact
//!   summation order; int8 in int32, exact in any order), with their plain-loop references.
//! - [`requant`]: the int8 fixed-point requantisation ([`requant::Requant`]) and the rounding
//!   of f32 inputs to int8, the arithmetic that [`dots_int8::requantize`] fuses after the sums.
//! - [`channels_int8`]: the same int8 sums vectorised over output channels (AVX-512 VNNI, no
//!   horizontal sums); [`channels_f32`]: the f32 fast mode's FMA kernel in that layout
//!   (AVX-512F; not the exact mode's bits); [`gemv_f32`]: the fast mode's matrix-vector
//!   product for the fully connected layers; [`winograd_f32`]: the fast mode's Winograd
//!   F(2x2, 3x3) for 3x3 layers of 16+ input channels (on the channel kernel).
//! - [`winograd`]: exact integer Winograd F(2x2, 3x3); [`taps`]: tap-by-tap conv for narrow
//!   inputs. All give the direct convolution's bits.
//!
//! Why the training side (`kernels::nchw`) has a conv of its own: training runs NCHW batches
//! through im2col + GEMM and needs the backward pass and the whole batch's activations; the
//! engine streams one sample through a fixed arena a few rows at a time and needs no gradient.
//! The two are held equal by tests (`tests/tests/infer.rs`: the engine against the training
//! graph in eval mode).

pub mod channels_f32;
pub mod channels_int8;
pub mod depthwise_int8;
pub mod dots_f32;
pub mod dots_int8;
pub mod dsp;
pub mod gemv_f32;
pub mod quads_int8;
pub mod requant;
pub mod rows;
pub mod taps;
pub mod winograd;
pub mod winograd_f32;

use std::prelude::v1::*;

/// Inner dimensions are padded to this many elements.
pub const K_ALIGN: usize = 32;

/// Largest inner dimension whose int32 sums cannot overflow.
pub const MAX_K: usize = 1 << 17;

/// `k` rounded up to [`K_ALIGN`].
pub fn padded(k: usize) -> usize {
    k.div_ceil(K_ALIGN) * K_ALIGN
}

/// One 3x3 same conv layer as the engine runs it: `side` x `side` NHWC input of `cin`
/// channels, `cout` outputs, an optional 2x2 max pool after, `k = 9 cin` im2col columns padded
/// to `k_pad`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ConvGeom {
    /// Input side (square).
    pub side: usize,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Whether a 2x2 max pool follows.
    pub pool: bool,
    /// Inputs per output pixel: 9 * cin.
    pub k: usize,
    /// `k` rounded up to the kernels' multiple.
    pub k_pad: usize,
}

impl ConvGeom {
    /// Output side: the input side, halved when the layer pools.
    pub fn out_side(&self) -> usize {
        if self.pool {
            self.side / 2
        } else {
            self.side
        }
    }
}

/// An int8 conv layer's weights re-laid out as int16 for one of the fast conv kernels
/// ([`winograd`], [`taps`]); `L` names the layout, so one kernel's weights
/// cannot be handed to the other.
#[derive(Clone, PartialEq, Eq)]
pub struct Relaid<L> {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// The re-laid values, in the layout `L` names.
    pub values: Vec<i16>,
    layout: core::marker::PhantomData<L>,
}

impl<L> Relaid<L> {
    pub(crate) fn from_values(cin: usize, cout: usize, values: Vec<i16>) -> Relaid<L> {
        Relaid { cin, cout, values, layout: core::marker::PhantomData }
    }
}

impl<L> core::fmt::Debug for Relaid<L> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let name = core::any::type_name::<L>().rsplit("::").next().unwrap_or("?");
        write!(f, "Relaid<{name}> {{ cin: {}, cout: {}, {} values }}", self.cin, self.cout, self.values.len())
    }
}
