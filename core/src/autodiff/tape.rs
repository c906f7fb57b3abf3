//! The tape: a list of nodes, each holding its forward value and the op that made it.
//!
//! `backward(loss)` walks the nodes from the loss down to the first, once each, in a plain loop:
//! every node's gradient is complete when it is reached, because all of its consumers were
//! recorded after it. It consumes the tape, freeing each node's value once it has been used,
//! so peak memory during backward does not exceed that of the forward pass by much.

use super::grads::Gradients;
pub use super::var::Var;
use super::{ParamId, ParamStore};
use crate::error::{Error, Result};
use crate::kernels::nchw::{ElemGrad, GradOut};
use crate::ops::{
    self,
    batchnorm::{BatchShares, Stats},
};
use crate::rng::Rng;
use crate::tensor::Tensor;
use std::prelude::v1::*;

/// The closed list of differentiable ops, with whatever each backward needs.
#[derive(Debug)]
pub enum Op {
    /// A leaf: network input or target-free constant; `requires_grad` for gradient checks.
    Input {
        /// Whether gradients flow into this input (gradient checks).
        requires_grad: bool,
    },
    /// A parameter leaf from the borrowed `ParamStore`.
    Param(ParamId),
    /// y = conv(x, w) + b, NCHW, square stride and zero padding.
    Conv2d {
        /// The input [N, C, H, W].
        x: Var,
        /// The weight [M, C, KH, KW].
        w: Var,
        /// The bias \[M\], if any.
        b: Option<Var>,
        /// Stride in both directions.
        stride: usize,
        /// Zero padding on every side.
        pad: usize,
    },
    /// y = depthwise(x, w) + b: one filter per channel, square stride and zero padding.
    Depthwise {
        /// The input [N, C, H, W].
        x: Var,
        /// The weight [C, 1, KH, KW].
        w: Var,
        /// The bias \[C\], if any.
        b: Option<Var>,
        /// Stride in both directions.
        stride: usize,
        /// Zero padding on every side.
        pad: usize,
    },
    /// y = a + b, same shapes (a residual connection).
    Add {
        /// One addend.
        a: Var,
        /// The other.
        b: Var,
    },
    /// [N, C, H, W] -> [N, C, 1, 1], each plane's mean.
    GlobalAvgPool {
        /// The input.
        x: Var,
    },
    /// BatchNorm over the channels of x [N, C, H, W].
    BatchNorm {
        /// The input.
        x: Var,
        /// The scale \[C\].
        gamma: Var,
        /// The shift \[C\].
        beta: Var,
        /// The statistics the forward pass normalised with (the batch's in training, the running ones in eval).
        stats: Stats,
        /// Added to the variance.
        eps: f32,
        /// True: batch statistics (their gradient flows); false: fixed running statistics.
        training: bool,
        /// Values per channel the training statistics came from (the whole batch's, with shares).
        count: usize,
    },
    /// y = max(x, 0).
    Relu {
        /// The input.
        x: Var,
    },
    /// 2x2 max pool, stride 2.
    MaxPool2 {
        /// The input.
        x: Var,
        /// Per output, which of its 4 inputs was the maximum (0..4).
        argmax: Vec<u8>,
    },
    /// y = x w^T + b.
    Linear {
        /// The input [N, I].
        x: Var,
        /// The weight [O, I].
        w: Var,
        /// The bias \[O\], if any.
        b: Option<Var>,
    },
    /// y = x * mask (inverted dropout).
    Dropout {
        /// The input.
        x: Var,
        /// 0 or 1 / (1 - p) per element.
        mask: Vec<f32>,
    },
    /// [N, ...] -> [N, prod(...)], no copy of meaning.
    Flatten {
        /// The input.
        x: Var,
    },
    /// Mean squared error over every element.
    Mse {
        /// The prediction.
        pred: Var,
        /// The target, same shape.
        target: Tensor,
    },
    /// Softmax cross-entropy over `groups` groups of `classes` logits per row, averaged.
    SoftmaxCe {
        /// The logits [N, groups * classes].
        logits: Var,
        /// The class of each group [N * groups].
        labels: Vec<u32>,
        /// Groups per row (8 coordinates for the classification head).
        groups: usize,
        /// Classes per group (bins).
        classes: usize,
        /// The softmax the forward pass computed (the backward needs it).
        probs: Tensor,
    },
}

impl Op {
    /// A short name for profiles and error messages.
    pub fn name(&self) -> &'static str {
        match self {
            Op::Input { .. } => "input",
            Op::Param(_) => "param",
            Op::Conv2d { .. } => "conv2d",
            Op::Depthwise { .. } => "depthwise_conv2d",
            Op::Add { .. } => "add",
            Op::GlobalAvgPool { .. } => "global_avg_pool",
            Op::BatchNorm { .. } => "batchnorm2d",
            Op::Relu { .. } => "relu",
            Op::MaxPool2 { .. } => "maxpool2",
            Op::Linear { .. } => "linear",
            Op::Dropout { .. } => "dropout",
            Op::Flatten { .. } => "flatten",
            Op::Mse { .. } => "mse_loss",
            Op::SoftmaxCe { .. } => "softmax_cross_entropy",
        }
    }
}

/// [`NodeTime::op`] of a ReLU whose backward ran inside its batch norm's (the time is the pair's).
pub const FUSED_BATCHNORM_RELU: &str = "batchnorm2d+relu";

/// Wall time of one node's backward, from `Tape::backward_profiled`.
#[derive(Debug, Clone, Copy)]
pub struct NodeTime {
    /// The node.
    pub var: Var,
    /// Its op's name.
    pub op: &'static str,
    /// Seconds its backward took.
    pub seconds: f64,
}

enum Value {
    Param(ParamId),
    Owned(Tensor),
    Freed,
}

struct Node {
    op: Op,
    value: Value,
    shape: Vec<usize>,
    requires_grad: bool,
    /// How many later nodes read this one's value (an input listed twice counts twice).
    uses: usize,
}

/// The record of a forward pass: every node's op and value, in order, over a borrowed parameter store; [`Tape::backward`] sweeps it in reverse (no recursion).
pub struct Tape<'p> {
    params: &'p ParamStore,
    nodes: Vec<Node>,
    param_vars: Vec<Option<Var>>,
    shares: Option<&'p dyn BatchShares>,
    fuse: bool,
}

impl<'p> Tape<'p> {
    /// An empty tape over `params`.
    pub fn new(params: &'p ParamStore) -> Tape<'p> {
        Tape { params, nodes: Vec::new(), param_vars: vec![None; params.len()], shares: None, fuse: fusion_default() }
    }

    /// Whether [`Tape::backward`] runs a ReLU that is a batch norm's only reader together with
    /// that batch norm's backward, in its two passes (`ops::batchnorm::backward` with `relu_beta`; the
    /// same bits as the two backwards one after the other, without ReLU's pass over memory). On
    /// by default; `HOMNET_NO_FUSION=1` in the environment turns it off (std builds), for
    /// comparison.
    pub fn set_fusion(&mut self, on: bool) {
        self.fuse = on;
    }

    /// A tape whose training-mode batch norms normalise over a batch split across processes
    /// (synchronised statistics, `ops::batchnorm::forward_train_shared`).
    pub fn with_batch_shares(params: &'p ParamStore, shares: &'p dyn BatchShares) -> Tape<'p> {
        Tape { shares: Some(shares), ..Tape::new(params) }
    }

    /// The forward value of `v`.
    pub fn value(&self, v: Var) -> Result<&Tensor> {
        let node = self.nodes.get(v.0).ok_or(Error::UnknownVar { op: "Tape::value", index: v.0 })?;
        match &node.value {
            Value::Param(id) => Ok(self.params.get(*id)),
            Value::Owned(t) => Ok(t),
            Value::Freed => Err(Error::UnknownVar { op: "Tape::value", index: v.0 }),
        }
    }

    /// The scalar value of a loss node.
    pub fn scalar(&self, v: Var) -> Result<f32> {
        let t = self.value(v)?;
        if t.numel() != 1 {
            return Err(Error::Shape {
                op: "Tape::scalar",
                expected: "a scalar".into(),
                got: format!("{:?}", t.shape()),
            });
        }
        Ok(t.data()[0])
    }

    /// Number of nodes recorded.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// True if nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    fn push(&mut self, op: Op, value: Tensor, inputs: &[Var]) -> Var {
        let requires_grad = inputs.iter().any(|v| self.nodes[v.0].requires_grad);
        let shape = value.shape().to_vec();
        for v in inputs {
            self.nodes[v.0].uses += 1;
        }
        self.nodes.push(Node { op, value: Value::Owned(value), shape, requires_grad, uses: 0 });
        Var(self.nodes.len() - 1)
    }

    fn check(&self, op: &'static str, vars: &[Var]) -> Result<()> {
        for v in vars {
            if v.0 >= self.nodes.len() {
                return Err(Error::UnknownVar { op, index: v.0 });
            }
        }
        Ok(())
    }

    /// A leaf input without gradient (the network's input). Rejects NaN/Inf.
    pub fn input(&mut self, t: Tensor) -> Result<Var> {
        t.check_finite("Tape::input", "input")?;
        let shape = t.shape().to_vec();
        self.nodes.push(Node {
            op: Op::Input { requires_grad: false },
            value: Value::Owned(t),
            shape,
            requires_grad: false,
            uses: 0,
        });
        Ok(Var(self.nodes.len() - 1))
    }

    /// A leaf input whose gradient `backward` returns (for gradient checks).
    pub fn input_requires_grad(&mut self, t: Tensor) -> Result<Var> {
        let v = self.input(t)?;
        self.nodes[v.0].requires_grad = true;
        self.nodes[v.0].op = Op::Input { requires_grad: true };
        Ok(v)
    }

    /// The leaf for parameter `id` (the same `Var` if asked twice). Rejects NaN/Inf values.
    pub fn param(&mut self, id: ParamId) -> Result<Var> {
        if id.0 >= self.params.len() {
            return Err(Error::UnknownVar { op: "Tape::param", index: id.0 });
        }
        if let Some(v) = self.param_vars[id.0] {
            return Ok(v);
        }
        self.params.check_finite(id)?;
        let t = self.params.get(id);
        self.nodes.push(Node {
            op: Op::Param(id),
            value: Value::Param(id),
            shape: t.shape().to_vec(),
            requires_grad: true,
            uses: 0,
        });
        let v = Var(self.nodes.len() - 1);
        self.param_vars[id.0] = Some(v);
        Ok(v)
    }

    /// Records a convolution of x [N, C, H, W] with w [M, C, KH, KW] and an optional bias \[M\].
    pub fn conv2d(&mut self, x: Var, w: Var, b: Option<Var>, stride: usize, pad: usize) -> Result<Var> {
        self.check("conv2d", &[x, w])?;
        self.check("conv2d", b.as_slice())?;
        let bt = match b {
            Some(b) => Some(self.value(b)?),
            None => None,
        };
        let y = ops::conv2d::forward(self.value(x)?, self.value(w)?, bt, stride, pad)?;
        let mut inputs = vec![x, w];
        inputs.extend(b);
        Ok(self.push(Op::Conv2d { x, w, b, stride, pad }, y, &inputs))
    }

    /// Records a depthwise convolution of x [N, C, H, W] with w [C, 1, KH, KW] and an optional
    /// bias \[C\].
    pub fn depthwise(&mut self, x: Var, w: Var, b: Option<Var>, stride: usize, pad: usize) -> Result<Var> {
        self.check("depthwise_conv2d", &[x, w])?;
        self.check("depthwise_conv2d", b.as_slice())?;
        let bt = match b {
            Some(b) => Some(self.value(b)?),
            None => None,
        };
        let y = ops::depthwise::forward(self.value(x)?, self.value(w)?, bt, stride, pad)?;
        let mut inputs = vec![x, w];
        inputs.extend(b);
        Ok(self.push(Op::Depthwise { x, w, b, stride, pad }, y, &inputs))
    }

    /// Records y = a + b (same shapes).
    pub fn add(&mut self, a: Var, b: Var) -> Result<Var> {
        self.check("add", &[a, b])?;
        let mut y = self.value(a)?.clone();
        y.add_assign(self.value(b)?)?;
        Ok(self.push(Op::Add { a, b }, y, &[a, b]))
    }

    /// Records the global average pool [N, C, H, W] -> [N, C, 1, 1].
    pub fn global_avg_pool(&mut self, x: Var) -> Result<Var> {
        self.check("global_avg_pool", &[x])?;
        let y = ops::avgpool::forward(self.value(x)?)?;
        Ok(self.push(Op::GlobalAvgPool { x }, y, &[x]))
    }

    /// Training-mode batch norm; returns the output, the batch statistics and the values per
    /// channel they came from (for the layer's running averages). On a tape with batch shares
    /// the statistics and the count are the whole batch's.
    pub fn batchnorm_train(&mut self, x: Var, gamma: Var, beta: Var, eps: f32) -> Result<(Var, Stats, usize)> {
        self.check("batchnorm2d", &[x, gamma, beta])?;
        let (xv, gv, bv) = (self.value(x)?, self.value(gamma)?, self.value(beta)?);
        let (y, stats, count) = match self.shares {
            Some(shares) => ops::batchnorm::forward_train_shared(xv, gv, bv, eps, shares)?,
            None => {
                let (y, stats) = ops::batchnorm::forward_train(xv, gv, bv, eps)?;
                let count = xv.shape().iter().enumerate().filter(|(i, _)| *i != 1).map(|(_, d)| *d).product();
                (y, stats, count)
            }
        };
        let op = Op::BatchNorm { x, gamma, beta, stats: stats.clone(), eps, training: true, count };
        Ok((self.push(op, y, &[x, gamma, beta]), stats, count))
    }

    /// Eval-mode batch norm with fixed statistics.
    pub fn batchnorm_eval(&mut self, x: Var, gamma: Var, beta: Var, stats: &Stats, eps: f32) -> Result<Var> {
        self.check("batchnorm2d", &[x, gamma, beta])?;
        let y = ops::batchnorm::forward_eval(self.value(x)?, self.value(gamma)?, self.value(beta)?, stats, eps)?;
        let op = Op::BatchNorm { x, gamma, beta, stats: stats.clone(), eps, training: false, count: 0 };
        Ok(self.push(op, y, &[x, gamma, beta]))
    }

    /// Records y = max(x, 0).
    pub fn relu(&mut self, x: Var) -> Result<Var> {
        self.check("relu", &[x])?;
        let y = ops::relu::forward(self.value(x)?)?;
        Ok(self.push(Op::Relu { x }, y, &[x]))
    }

    /// Records a 2x2 max pool (stride 2; H and W must be even).
    pub fn maxpool2(&mut self, x: Var) -> Result<Var> {
        self.check("maxpool2", &[x])?;
        let (y, argmax) = ops::maxpool::forward(self.value(x)?)?;
        Ok(self.push(Op::MaxPool2 { x, argmax }, y, &[x]))
    }

    /// Records y = x w^T + b for x [N, I], w [O, I], b \[O\].
    pub fn linear(&mut self, x: Var, w: Var, b: Option<Var>) -> Result<Var> {
        self.check("linear", &[x, w])?;
        self.check("linear", b.as_slice())?;
        let bt = match b {
            Some(b) => Some(self.value(b)?),
            None => None,
        };
        let y = ops::linear::forward(self.value(x)?, self.value(w)?, bt)?;
        let mut inputs = vec![x, w];
        inputs.extend(b);
        Ok(self.push(Op::Linear { x, w, b }, y, &inputs))
    }

    /// Inverted dropout with drop probability p, mask drawn from `rng` (not advanced: pass a
    /// split per use).
    pub fn dropout(&mut self, x: Var, p: f32, rng: &Rng) -> Result<Var> {
        self.check("dropout", &[x])?;
        let (y, mask) = ops::dropout::forward(self.value(x)?, p, rng)?;
        Ok(self.push(Op::Dropout { x, mask }, y, &[x]))
    }

    /// [N, ...] -> [N, prod(...)].
    pub fn flatten(&mut self, x: Var) -> Result<Var> {
        self.check("flatten", &[x])?;
        let t = self.value(x)?;
        if t.rank() < 1 {
            return Err(Error::Shape {
                op: "flatten",
                expected: "a tensor with a batch dimension".into(),
                got: format!("{:?}", t.shape()),
            });
        }
        let n = t.shape()[0];
        let rest = t.numel().checked_div(n).unwrap_or(0);
        let y = t.clone().reshape(&[n, rest])?;
        Ok(self.push(Op::Flatten { x }, y, &[x]))
    }

    /// Mean squared error against a constant target (see `ops::loss`).
    pub fn mse(&mut self, pred: Var, target: Tensor) -> Result<Var> {
        self.check("mse_loss", &[pred])?;
        let l = ops::loss::mse(self.value(pred)?, &target)?;
        let y = Tensor::new(&[], vec![l])?;
        Ok(self.push(Op::Mse { pred, target }, y, &[pred]))
    }

    /// Softmax cross-entropy over `groups` groups of `classes` logits (see `ops::loss`).
    pub fn softmax_cross_entropy(
        &mut self,
        logits: Var,
        labels: Vec<u32>,
        groups: usize,
        classes: usize,
    ) -> Result<Var> {
        self.check("softmax_cross_entropy", &[logits])?;
        let (l, probs) = ops::loss::softmax_cross_entropy(self.value(logits)?, &labels, groups, classes)?;
        let y = Tensor::new(&[], vec![l])?;
        let op = Op::SoftmaxCe { logits, labels, groups, classes, probs };
        Ok(self.push(op, y, &[logits]))
    }

    /// The reverse sweep from the scalar `loss`. Fails if the loss is not a finite scalar, or
    /// naming the parameter whose gradient turned non-finite.
    pub fn backward(self, loss: Var) -> Result<Gradients> {
        self.backward_inner(loss, None)
    }

    /// `backward`, also returning the wall time of every node's backward step.
    #[cfg(feature = "std")]
    pub fn backward_profiled(self, loss: Var) -> Result<(Gradients, Vec<NodeTime>)> {
        let mut times = Vec::new();
        let g = self.backward_inner(loss, Some(&mut times))?;
        Ok((g, times))
    }

    #[allow(unused_variables, unused_mut)]
    fn backward_inner(mut self, loss: Var, mut times: Option<&mut Vec<NodeTime>>) -> Result<Gradients> {
        let l = self.scalar(loss)?;
        if !l.is_finite() {
            return Err(Error::NonFinite { op: "backward", what: "loss", index: 0, value: l });
        }
        let count = loss.0 + 1;
        let mut grads: Vec<Option<Tensor>> = (0..count).map(|_| None).collect();
        grads[loss.0] = Some(Tensor::new(&[], vec![1.0])?);
        let mut out = Gradients { params: (0..self.params.len()).map(|_| None).collect(), inputs: Vec::new() };
        for i in (0..count).rev() {
            let Some(g) = grads[i].take() else { continue };
            if !self.nodes[i].requires_grad {
                continue;
            }
            #[cfg(feature = "std")]
            let start = std::time::Instant::now();
            // Leaves have no inputs: their gradient is the result.
            let leaf = matches!(self.nodes[i].op, Op::Param(_) | Op::Input { .. });
            let (g, fused) = if leaf { (Some(g), None) } else { (None, self.backward_node(i, g, &mut grads)?) };
            #[cfg(feature = "std")]
            if let Some(t) = times.as_deref_mut() {
                let op = if fused.is_some() { FUSED_BATCHNORM_RELU } else { self.nodes[i].op.name() };
                t.push(NodeTime { var: Var(i), op, seconds: start.elapsed().as_secs_f64() });
            }
            // A batch norm whose backward ran with its ReLU's is done too.
            if let Some(j) = fused {
                self.nodes[j].value = Value::Freed;
            }
            match (&self.nodes[i].op, g) {
                (Op::Param(id), Some(g)) => out.params[id.0] = Some(g),
                (Op::Input { requires_grad: true }, Some(g)) => out.inputs.push((Var(i), g)),
                _ => {}
            }
            self.nodes[i].value = Value::Freed;
        }
        out.check_finite(self.params)?;
        Ok(out)
    }

    /// Takes the gradient slot of `v` (zeros of its shape if empty) if it requires a gradient.
    fn slot(&self, grads: &mut [Option<Tensor>], v: Var) -> Result<Option<Tensor>> {
        if !self.nodes[v.0].requires_grad {
            return Ok(None);
        }
        match grads[v.0].take() {
            Some(t) => Ok(Some(t)),
            None => Ok(Some(Tensor::zeros(&self.nodes[v.0].shape)?)),
        }
    }

    /// Like `slot`, for ops that can overwrite: a fresh gradient comes back as an unzeroed
    /// buffer flagged `true` (the op must write every element).
    fn slot_out(&self, grads: &mut [Option<Tensor>], v: Var) -> Result<Option<(Tensor, bool)>> {
        if !self.nodes[v.0].requires_grad {
            return Ok(None);
        }
        match grads[v.0].take() {
            Some(t) => Ok(Some((t, false))),
            None => Ok(Some((Tensor::for_overwrite(&self.nodes[v.0].shape)?, true))),
        }
    }

    fn grad_out(slot: &mut Option<(Tensor, bool)>) -> Option<GradOut<&mut Tensor>> {
        slot.as_mut().map(|(t, fresh)| if *fresh { GradOut::Overwrite(t) } else { GradOut::Accumulate(t) })
    }

    fn put(grads: &mut [Option<Tensor>], v: Var, t: Option<Tensor>) {
        if t.is_some() {
            grads[v.0] = t;
        }
    }

    /// True if `v` needs a gradient and none has been started: its consumer may hand over its
    /// own output gradient's buffer, transformed in place.
    fn fresh(&self, grads: &[Option<Tensor>], v: Var) -> bool {
        self.nodes[v.0].requires_grad && grads[v.0].is_none()
    }

    /// Runs node `i`'s backward with its output gradient `g`; returns the batch norm whose backward
    /// ran with it (a ReLU that was its only reader, with fusion on), which then needs no step of
    /// its own (its gradient slot stays empty).
    fn backward_node(&self, i: usize, mut g: Tensor, grads: &mut [Option<Tensor>]) -> Result<Option<usize>> {
        if let Op::Relu { x } = &self.nodes[i].op {
            let bn = &self.nodes[x.0];
            if self.fuse && bn.uses == 1 && matches!(bn.op, Op::BatchNorm { .. }) && self.fresh(grads, *x) {
                self.batchnorm_backward(x.0, g, true, grads)?;
                return Ok(Some(x.0));
            }
        }
        let g_ref = &g;
        match &self.nodes[i].op {
            Op::Input { .. } | Op::Param(_) => {}
            Op::Conv2d { x, w, b, stride, pad } => {
                let mut dx = self.slot_out(grads, *x)?;
                let mut dw = self.slot(grads, *w)?;
                let mut db = match b {
                    Some(b) => self.slot(grads, *b)?,
                    None => None,
                };
                let mut scratch;
                let dw_ref = match dw.as_mut() {
                    Some(t) => t,
                    None => {
                        scratch = Tensor::zeros(&self.nodes[w.0].shape)?;
                        &mut scratch
                    }
                };
                ops::conv2d::backward(
                    self.value(*x)?,
                    self.value(*w)?,
                    *stride,
                    *pad,
                    g_ref,
                    Self::grad_out(&mut dx),
                    dw_ref,
                    db.as_mut(),
                )?;
                Self::put(grads, *x, dx.map(|(t, _)| t));
                Self::put(grads, *w, dw);
                if let Some(b) = b {
                    Self::put(grads, *b, db);
                }
            }
            Op::Depthwise { x, w, b, stride, pad } => {
                let mut dx = self.slot_out(grads, *x)?;
                let mut dw = match self.slot(grads, *w)? {
                    Some(t) => t,
                    None => Tensor::zeros(&self.nodes[w.0].shape)?,
                };
                let mut db = match b {
                    Some(b) => self.slot(grads, *b)?,
                    None => None,
                };
                ops::depthwise::backward(
                    self.value(*x)?,
                    self.value(*w)?,
                    *stride,
                    *pad,
                    g_ref,
                    Self::grad_out(&mut dx),
                    &mut dw,
                    db.as_mut(),
                )?;
                Self::put(grads, *x, dx.map(|(t, _)| t));
                if self.nodes[w.0].requires_grad {
                    grads[w.0] = Some(dw);
                }
                if let Some(b) = b {
                    Self::put(grads, *b, db);
                }
            }
            Op::Add { a, b } => {
                // Both addends get the output gradient: added where one is started, else a copy,
                // except that the last fresh addend takes the buffer itself (no copy).
                let needs = |v: Var| self.nodes[v.0].requires_grad;
                let (a, b) = (*a, *b);
                for (v, last) in [(a, !needs(b)), (b, true)] {
                    if !needs(v) {
                        continue;
                    }
                    match grads[v.0].as_mut() {
                        Some(d) => d.add_assign(&g)?,
                        None if last => {
                            grads[v.0] = Some(core::mem::replace(&mut g, Tensor::zeros(&[])?));
                            break;
                        }
                        None => grads[v.0] = Some(g.clone()),
                    }
                }
            }
            Op::GlobalAvgPool { x } => {
                let mut dx = self.slot_out(grads, *x)?;
                if let Some(out) = Self::grad_out(&mut dx) {
                    ops::avgpool::backward(&self.nodes[x.0].shape, g_ref, out)?;
                }
                Self::put(grads, *x, dx.map(|(t, _)| t));
            }
            Op::BatchNorm { .. } => self.batchnorm_backward(i, g, false, grads)?,
            Op::Relu { x } => {
                let y = match &self.nodes[i].value {
                    Value::Owned(t) => t,
                    _ => return Err(Error::UnknownVar { op: "relu backward", index: i }),
                };
                if self.fresh(grads, *x) {
                    ops::relu::backward(y, ElemGrad::InPlace(&mut g))?;
                    grads[x.0] = Some(g);
                } else if let Some(mut dx) = self.slot(grads, *x)? {
                    ops::relu::backward(y, ElemGrad::Apart { dy: g_ref, dx: GradOut::Accumulate(&mut dx) })?;
                    grads[x.0] = Some(dx);
                }
            }
            Op::MaxPool2 { x, argmax } => {
                let mut dx = self.slot_out(grads, *x)?;
                if let Some(out) = Self::grad_out(&mut dx) {
                    ops::maxpool::backward(&self.nodes[x.0].shape, argmax, g_ref, out)?;
                }
                Self::put(grads, *x, dx.map(|(t, _)| t));
            }
            Op::Linear { x, w, b } => {
                let mut dx = self.slot(grads, *x)?;
                let mut dw = match self.slot(grads, *w)? {
                    Some(t) => t,
                    None => Tensor::zeros(&self.nodes[w.0].shape)?,
                };
                let mut db = match b {
                    Some(b) => self.slot(grads, *b)?,
                    None => None,
                };
                ops::linear::backward(self.value(*x)?, self.value(*w)?, g_ref, dx.as_mut(), &mut dw, db.as_mut())?;
                Self::put(grads, *x, dx);
                if self.nodes[w.0].requires_grad {
                    grads[w.0] = Some(dw);
                }
                if let Some(b) = b {
                    Self::put(grads, *b, db);
                }
            }
            Op::Dropout { x, mask } => {
                if self.fresh(grads, *x) {
                    ops::dropout::backward(mask, ElemGrad::InPlace(&mut g))?;
                    grads[x.0] = Some(g);
                } else if let Some(mut dx) = self.slot(grads, *x)? {
                    ops::dropout::backward(mask, ElemGrad::Apart { dy: g_ref, dx: GradOut::Accumulate(&mut dx) })?;
                    grads[x.0] = Some(dx);
                }
            }
            Op::Flatten { x } => {
                let shape = self.nodes[x.0].shape.clone();
                if self.fresh(grads, *x) {
                    grads[x.0] = Some(g.reshape(&shape)?);
                } else if let Some(mut dx) = self.slot(grads, *x)? {
                    dx.add_assign(&g.reshape(&shape)?)?;
                    grads[x.0] = Some(dx);
                }
            }
            Op::Mse { pred, target } => {
                if let Some(mut dp) = self.slot(grads, *pred)? {
                    ops::loss::mse_backward(self.value(*pred)?, target, g_ref.data()[0], &mut dp)?;
                    grads[pred.0] = Some(dp);
                }
            }
            Op::SoftmaxCe { logits, labels, groups, classes, probs } => {
                if let Some(mut dz) = self.slot(grads, *logits)? {
                    ops::loss::softmax_cross_entropy_backward(
                        probs,
                        labels,
                        *groups,
                        *classes,
                        g_ref.data()[0],
                        &mut dz,
                    )?;
                    grads[logits.0] = Some(dz);
                }
            }
        }
        Ok(None)
    }

    /// The backward of batch-norm node `i` from its output gradient `g`, or with `through_relu`
    /// from the gradient at the output of the ReLU that was its only reader.
    fn batchnorm_backward(
        &self,
        i: usize,
        mut g: Tensor,
        through_relu: bool,
        grads: &mut [Option<Tensor>],
    ) -> Result<()> {
        let Op::BatchNorm { x, gamma, beta, stats, eps, training, count } = &self.nodes[i].op else {
            return Err(Error::UnknownVar { op: "batchnorm backward", index: i });
        };
        let shares = self.shares.filter(|_| *training).map(|s| (s, *count));
        let shape_of = |v: &Var| self.nodes[v.0].shape.clone();
        let mut dg = self.slot(grads, *gamma)?.map_or_else(|| Tensor::zeros(&shape_of(gamma)), Ok)?;
        let mut dbt = self.slot(grads, *beta)?.map_or_else(|| Tensor::zeros(&shape_of(beta)), Ok)?;
        let (xv, gm, bt) = (self.value(*x)?, self.value(*gamma)?, self.value(*beta)?);
        let relu_beta = through_relu.then_some(bt);
        let run = |grad: ElemGrad<'_, Tensor>, dg: &mut Tensor, db: &mut Tensor| {
            ops::batchnorm::backward(xv, gm, relu_beta, stats, *eps, *training, shares, grad, dg, db)
        };
        if self.fresh(grads, *x) {
            run(ElemGrad::InPlace(&mut g), &mut dg, &mut dbt)?;
            grads[x.0] = Some(g);
        } else {
            // x needs no gradient (the input image) or has one started: accumulate, into a
            // scratch buffer in the first case (d_gamma and d_beta are still needed).
            let mut dx = self.slot(grads, *x)?.map_or_else(|| Tensor::zeros(&shape_of(x)), Ok)?;
            run(ElemGrad::Apart { dy: &g, dx: GradOut::Accumulate(&mut dx) }, &mut dg, &mut dbt)?;
            if self.nodes[x.0].requires_grad {
                grads[x.0] = Some(dx);
            }
        }
        for (v, t) in [(*gamma, dg), (*beta, dbt)] {
            if self.nodes[v.0].requires_grad {
                grads[v.0] = Some(t);
            }
        }
        Ok(())
    }
}

/// Fusion is on unless `HOMNET_NO_FUSION` is set (std builds read the environment once).
fn fusion_default() -> bool {
    #[cfg(feature = "std")]
    {
        use core::sync::atomic::{AtomicU8, Ordering};
        static OFF: AtomicU8 = AtomicU8::new(0); // 0 unknown, 1 on, 2 off
        match OFF.load(Ordering::Relaxed) {
            0 => {
                let off = crate::kernels::simd::env_set(c"HOMNET_NO_FUSION");
                OFF.store(if off { 2 } else { 1 }, Ordering::Relaxed);
                !off
            }
            v => v == 1,
        }
    }
    #[cfg(not(feature = "std"))]
    {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The gradient bits of x, gamma and beta through x -> BN -> ReLU -> flatten -> MSE, with
    /// fusion on or off. `two_readers`: BN's output is also read by a flatten, and the loss is
    /// of flatten(BN) flatten(ReLU)^T (a linear node with the ReLU branch as its weight), so the
    /// ReLU is not its only reader.
    fn grad_bits(fuse: bool, two_readers: bool, training: bool) -> Vec<Vec<u32>> {
        let mut rng = Rng::new(5);
        let (n, c, hw) = (3, 4, 11);
        let mut store = ParamStore::new();
        let gamma = store.add("g", Tensor::from_fn(&[c], |_| rng.range(0.5, 1.5)).unwrap()).unwrap();
        let beta = store.add("b", Tensor::from_fn(&[c], |_| rng.range(-0.5, 0.5)).unwrap()).unwrap();
        let x = Tensor::from_fn(&[n, c, hw, 1], |_| rng.range(-2.0, 2.0)).unwrap();
        let stats = Stats { mean: vec![0.1; c], var: vec![0.9; c] };
        let mut tape = Tape::new(&store);
        tape.set_fusion(fuse);
        let xv = tape.input_requires_grad(x).unwrap();
        let (g, b) = (tape.param(gamma).unwrap(), tape.param(beta).unwrap());
        let h = if training {
            tape.batchnorm_train(xv, g, b, 1e-5).unwrap().0
        } else {
            tape.batchnorm_eval(xv, g, b, &stats, 1e-5).unwrap()
        };
        let other = if two_readers { Some(tape.flatten(h).unwrap()) } else { None };
        let a = tape.relu(h).unwrap();
        let f = tape.flatten(a).unwrap();
        let (out, cols) = match other {
            Some(o) => (tape.linear(o, f, None).unwrap(), n),
            None => (f, c * hw),
        };
        let target = Tensor::from_fn(&[n, cols], |_| rng.range(-1.0, 1.0)).unwrap();
        let loss = tape.mse(out, target).unwrap();
        let grads = tape.backward(loss).unwrap();
        let bits = |t: &Tensor| t.data().iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
        let mut v: Vec<Vec<u32>> = grads.params.iter().map(|p| p.as_ref().map_or(Vec::new(), bits)).collect();
        v.extend(grads.inputs.iter().map(|(_, t)| bits(t)));
        assert_eq!(v.len(), 3);
        v
    }

    #[test]
    fn fused_backward_is_the_two_backwards() {
        for training in [true, false] {
            assert_eq!(grad_bits(true, false, training), grad_bits(false, false, training), "training {training}");
        }
    }

    #[test]
    fn a_batch_norm_with_two_readers_is_not_fused() {
        for training in [true, false] {
            assert_eq!(grad_bits(true, true, training), grad_bits(false, true, training), "training {training}");
        }
    }
}
