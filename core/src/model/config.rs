//! The architecture's description, shared by the training graph (`homographynet`, with the
//! autodiff feature) and the forward-only engine (`infer`, without it).

use crate::error::{Error, Result};
use crate::format::scan::{Cursor, Fault};
use crate::list::List;
use std::prelude::v1::*;

/// Most conv layers a network may have.
pub const MAX_CONVS: usize = 16;

/// A list of at most [`MAX_CONVS`] numbers (held inline: a config is built without allocating).
pub type Widths = List<usize, MAX_CONVS>;

/// The family of layers a network is built of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Arch {
    /// The paper's: 3x3 convolutions with BatchNorm and ReLU, 2x2 max pools.
    #[default]
    Plain,
    /// Depthwise-separable: a 3x3 convolution first (the stem), then per layer a 3x3 depthwise
    /// convolution and a 1x1 pointwise one, each with BatchNorm and ReLU, the layer's input added
    /// to its output where the shape allows (a residual connection); the resolution halves by
    /// a stride of 2 (the stem's, or the depthwise convolution's), not by pooling.
    Mobile,
}

impl Arch {
    /// The name in the weights' config (`"arch"`; absent means `plain`).
    pub fn name(self) -> &'static str {
        match self {
            Arch::Plain => "plain",
            Arch::Mobile => "mobile",
        }
    }
}

/// One layer of a [`Arch::Mobile`] network ([`NetConfig::mobile_layers`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MobileLayer {
    /// The first layer: a full 3x3 convolution (`cin` = 2) instead of depthwise + pointwise.
    pub stem: bool,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// 1, or 2 where the resolution halves.
    pub stride: usize,
    /// Output side.
    pub side_out: usize,
    /// Whether the layer's input is added to its output.
    pub residual: bool,
}

/// The architecture's free parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetConfig {
    /// The layer family.
    pub arch: Arch,
    /// Input side (square), 128 in the paper.
    pub input: usize,
    /// Filters of each conv layer (for `Mobile`: the stem's, then each layer's pointwise
    /// output).
    pub convs: Widths,
    /// Conv layers (1-based) after which the resolution halves: followed by a 2x2 max pool
    /// (`Plain`), or run at stride 2 (`Mobile`).
    pub pool_after: Widths,
    /// Width of the hidden fully connected layer.
    pub fc: usize,
    /// Outputs of the head: 8 (regression) or 8 * 21 (classification).
    pub outputs: usize,
    /// Drop probability of the dropout layers (training only).
    pub dropout: f32,
}

impl NetConfig {
    /// The paper's network with a regression head.
    pub fn paper() -> NetConfig {
        NetConfig {
            arch: Arch::Plain,
            input: 128,
            convs: Widths::of(&[64, 64, 64, 64, 128, 128, 128, 128]),
            pool_after: Widths::of(&[2, 4, 6]),
            fc: 1024,
            outputs: 8,
            dropout: 0.5,
        }
    }

    /// Preset `compact`, for small boards and fast CPU training: the same input, block structure
    /// (3x3 conv, BatchNorm, ReLU), heads and dropout, at about a ninth of the paper's compute.
    ///
    /// Design: nearly all of the paper's 2.5 GFLOP go to the 64-channel convs at 128x128 and
    /// 64x64, and nearly all of its 34 M parameters to FC1 (32768 x 1024). Here the first pool
    /// comes right after conv1 (the later layers see the same 4x-downsampled fields as the
    /// paper's conv3 onwards), a fourth pool shrinks the last block to 8x8x128 = 8192 features,
    /// and FC1 is 8192 -> 128. Widths 32, 32, 64, 64, 64, 64, 128, 128.
    ///
    /// | | paper | compact |
    /// |---|---:|---:|
    /// | parameters (regression head) | 34.2 M | 1.41 M |
    /// | forward GFLOP per pair | 2.52 | 0.276 |
    pub fn compact() -> NetConfig {
        NetConfig {
            arch: Arch::Plain,
            input: 128,
            convs: Widths::of(&[32, 32, 64, 64, 64, 64, 128, 128]),
            pool_after: Widths::of(&[1, 2, 4, 6]),
            fc: 128,
            outputs: 8,
            dropout: 0.5,
        }
    }

    /// Preset `wide`: the compact network's layout with wider late layers (32, 32, 64, 64, 96,
    /// 96, 192, 192 filters) and FC1 of 512, the network of the bundled `wide-regression` model
    /// (grown from the compact one by `homnet train --convs ... --fc 512 --init-from`).
    pub fn wide() -> NetConfig {
        NetConfig { convs: Widths::of(&[32, 32, 64, 64, 96, 96, 192, 192]), fc: 512, ..NetConfig::compact() }
    }

    /// Preset `mobile`, for boards: a 3x3 stem of 16 filters at stride 2, then eight
    /// depthwise-separable layers (32, 64, 64, 128, 128, 256, 256, 256 pointwise filters; stride
    /// 2 at layers 3, 5, 7 and 9; residual connections at 4, 6 and 8), 4x4x256 features, FC 128:
    /// about 26 M multiply-adds and 0.73 M parameters (the compact preset: 5x and 1.9x that).
    pub fn mobile() -> NetConfig {
        NetConfig {
            arch: Arch::Mobile,
            input: 128,
            convs: Widths::of(&[16, 32, 64, 64, 128, 128, 256, 256, 256]),
            pool_after: Widths::of(&[1, 3, 5, 7, 9]),
            fc: 128,
            outputs: 8,
            dropout: 0.5,
        }
    }

    /// A preset by name: "paper", "compact", "wide" or "mobile".
    pub fn by_name(name: &str) -> Result<NetConfig> {
        match name {
            "paper" => Ok(NetConfig::paper()),
            "compact" => Ok(NetConfig::compact()),
            "wide" => Ok(NetConfig::wide()),
            "mobile" => Ok(NetConfig::mobile()),
            other => Err(Error::InvalidArgument {
                op: "NetConfig::by_name",
                detail: format!("unknown preset '{other}' (paper, compact, wide, mobile)"),
            }),
        }
    }

    /// The same network with the classification head: 8 coordinates x `bins` logits.
    pub fn with_classification_head(mut self, bins: usize) -> NetConfig {
        self.outputs = 8 * bins;
        self
    }

    /// Number of trainable parameters (convs without bias, BatchNorm gamma and beta, FC weights
    /// and biases).
    pub fn parameter_count(&self) -> usize {
        if self.arch == Arch::Mobile {
            let convs: usize = self
                .mobile_layers()
                .map(|l| {
                    if l.stem {
                        l.cout * l.cin * 9 + 2 * l.cout
                    } else {
                        l.cin * 9 + 2 * l.cin + l.cin * l.cout + 2 * l.cout
                    }
                })
                .sum();
            return convs + self.flat_features() * self.fc + self.fc + self.fc * self.outputs + self.outputs;
        }
        let mut total = 0;
        let mut cin = 2;
        for &c in &self.convs {
            total += c * cin * 9 + 2 * c;
            cin = c;
        }
        total + self.flat_features() * self.fc + self.fc + self.fc * self.outputs + self.outputs
    }

    /// Forward FLOPs per pair (multiply-add = 2), convolutions and linear layers.
    pub fn forward_flops(&self) -> f64 {
        if self.arch == Arch::Mobile {
            let convs: f64 = self
                .mobile_layers()
                .map(|l| {
                    let px = (l.side_out * l.side_out) as f64;
                    if l.stem {
                        2.0 * px * (l.cout * l.cin * 9) as f64
                    } else {
                        2.0 * px * (l.cin * 9 + l.cin * l.cout) as f64
                    }
                })
                .sum();
            return convs + 2.0 * (self.flat_features() * self.fc + self.fc * self.outputs) as f64;
        }
        let mut side = self.input;
        let mut cin = 2;
        let mut total = 0.0;
        for (i, &c) in self.convs.iter().enumerate() {
            total += 2.0 * (side * side * c * cin * 9) as f64;
            cin = c;
            if self.pool_after.contains(&(i + 1)) {
                side /= 2;
            }
        }
        total + 2.0 * (self.flat_features() * self.fc + self.fc * self.outputs) as f64
    }

    /// The layers of a `Mobile` network in order (for a `Plain` one, the same walk over its
    /// convolutions; only `Mobile` reads it).
    pub fn mobile_layers(&self) -> impl Iterator<Item = MobileLayer> + '_ {
        let mut side = self.input;
        let mut cin = 2;
        self.convs.iter().enumerate().map(move |(i, &cout)| {
            let stride = if self.pool_after.contains(&(i + 1)) { 2 } else { 1 };
            side /= stride;
            let l = MobileLayer {
                stem: i == 0,
                cin,
                cout,
                stride,
                side_out: side,
                residual: i > 0 && stride == 1 && cin == cout,
            };
            cin = cout;
            l
        })
    }

    /// Spatial side of the last conv block's output.
    pub fn final_side(&self) -> usize {
        self.input >> self.pool_after.len()
    }

    /// Inputs of FC1.
    pub fn flat_features(&self) -> usize {
        let side = self.final_side();
        self.convs.last().copied().unwrap_or(2) * side * side
    }

    /// Fails naming the first inconsistent field.
    pub fn validate(&self) -> Result<()> {
        self.check().map_err(|f| Error::InvalidArgument { op: "NetConfig", detail: format!("{} (in {self:?})", f.0) })
    }

    /// [`NetConfig::validate`] allocating nothing: conv widths, FC width and outputs non-empty
    /// and positive, pool positions distinct and naming conv layers, the input side divisible
    /// by 2 per pool, dropout in [0, 1), no size beyond the plausible (a hostile file cannot
    /// ask for unbounded memory).
    pub fn check(&self) -> core::result::Result<(), Fault> {
        if self.convs.is_empty() || self.convs.contains(&0) || self.fc == 0 || self.outputs == 0 {
            return Err(Fault("conv widths, fc width and outputs must be non-empty and positive"));
        }
        if self.pool_after.iter().any(|&p| p == 0 || p > self.convs.len()) {
            return Err(Fault("pool positions must name conv layers 1..=N"));
        }
        if self.pool_after.iter().enumerate().any(|(i, p)| self.pool_after[..i].contains(p)) {
            return Err(Fault("a pool position is listed twice"));
        }
        if self.input == 0 || !self.input.is_multiple_of(1 << self.pool_after.len()) {
            return Err(Fault("the input side must be divisible by 2 per pool"));
        }
        if self.input > 4096 || self.convs.iter().chain([&self.fc, &self.outputs]).any(|&c| c > 1 << 16) {
            return Err(Fault("implausible sizes (input above 4096 or a width above 65536)"));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(Fault("the drop probability must be in [0, 1)"));
        }
        Ok(())
    }
}

/// Parses the `config` metadata written by homnet (`{"input", "convs", "pool_after", "fc",
/// "outputs", "dropout"}`) and validates it.
pub fn parse_net_config(text: &str) -> Result<NetConfig> {
    parse_net_config_bytes(text.as_bytes())
        .map_err(|f| Error::InvalidArgument { op: "parse_net_config", detail: format!("{} in {text:?}", f.0) })
}

/// [`parse_net_config`] allocating nothing (its one parser): every field present once, no
/// other field, then [`NetConfig::check`].
pub fn parse_net_config_bytes(text: &[u8]) -> core::result::Result<NetConfig, Fault> {
    let mut c = Cursor::new(text);
    let (mut input, mut convs, mut pools, mut fc, mut outputs, mut dropout) = (None, None, None, None, None, None);
    let mut arch = None;
    let once = |seen: bool| if seen { Err(Fault("a config field is given twice")) } else { Ok(()) };
    c.members(0, |c, key| {
        let list = |c: &mut Cursor<'_>| {
            let mut l = Widths::new();
            c.items(|c| if l.push(c.uint()?) { Ok(()) } else { Err(Fault("a config lists more than 16 layers")) })?;
            Ok(l)
        };
        match key {
            b"input" => (once(input.is_some())?, input = Some(c.uint()?)).1,
            b"convs" => (once(convs.is_some())?, convs = Some(list(c)?)).1,
            b"pool_after" => (once(pools.is_some())?, pools = Some(list(c)?)).1,
            b"fc" => (once(fc.is_some())?, fc = Some(c.uint()?)).1,
            b"outputs" => (once(outputs.is_some())?, outputs = Some(c.uint()?)).1,
            b"dropout" => (once(dropout.is_some())?, dropout = Some(c.float()? as f32)).1,
            b"arch" => {
                once(arch.is_some())?;
                arch = Some(match c.string()? {
                    b"plain" => Arch::Plain,
                    b"mobile" => Arch::Mobile,
                    _ => return Err(Fault("the config's arch is neither plain nor mobile")),
                });
            }
            _ => return Err(Fault("a config field other than arch, input, convs, pool_after, fc, outputs, dropout")),
        }
        Ok(())
    })?;
    c.end()?;
    let missing = Fault("a config field is missing (input, convs, pool_after, fc, outputs, dropout)");
    let cfg = NetConfig {
        arch: arch.unwrap_or_default(),
        input: input.ok_or(missing)?,
        convs: convs.ok_or(missing)?,
        pool_after: pools.ok_or(missing)?,
        fc: fc.ok_or(missing)?,
        outputs: outputs.ok_or(missing)?,
        dropout: dropout.ok_or(missing)?,
    };
    cfg.check()?;
    Ok(cfg)
}
