"""PyTorch HomographyNets with homnet's layer names and layouts, their export to homnet weights
files, and an ``IterableDataset`` over homnet's exact pair generator.

The path to a board: train :class:`HomographyNet` in PyTorch (on a GPU if you have one), write it
with :func:`export`, then ``homnet quantize`` (or :func:`homnet.quantize`) and the firmware, as
for a model homnet trained. :func:`load` goes the other way (a homnet weights file into a module).

Layer by layer the module computes what homnet's training graph computes
(``core/src/model/homographynet.rs``):

- ``plain`` presets (``paper``, ``compact``, ``wide``): per layer ``i`` a 3x3 convolution
  ``conv{i}`` (stride 1, padding 1, no bias), BatchNorm ``bn{i}`` (eps 1e-5, momentum 0.1), ReLU,
  and a 2x2 max pool after the layers in ``pool_after``;
- ``mobile``: a 3x3 stem ``conv1``/``bn1``, then per layer a 3x3 depthwise convolution ``dw{i}``
  with ``dwbn{i}`` and ReLU, a 1x1 pointwise ``conv{i}`` with ``bn{i}`` and ReLU, stride 2 at the
  layers in ``pool_after`` (padding 1), and the layer's input added after the ReLU where the
  shape is unchanged;
- then dropout, flatten (NCHW order), ``fc1``, ReLU, dropout, ``fc2``.

The input is :func:`homnet.network_input` of the u8 patches (``2 (p / 255 - 0.5)``); the
regression head regresses offsets / ``target_scale`` (1: pixels).
"""

import json
import os

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from . import _homnet, Generator, read_safetensors

__all__ = ["HomographyNet", "PairDataset", "export", "load"]


class HomographyNet(nn.Module):
    """A HomographyNet of a homnet preset (``"paper"``, ``"compact"``, ``"wide"``,
    ``"mobile"``), or of a ``config`` dict as weights files carry it (metadata ``config``).

    ``head``: ``"regression"`` (8 outputs) or ``"classification"`` (8 x ``bins`` logits,
    coordinate-major). ``dropout`` overrides the preset's drop probability.
    """

    def __init__(self, preset="compact", head="regression", bins=21, config=None, dropout=None):
        super().__init__()
        cfg = dict(config) if config is not None else json.loads(_homnet.preset_config(preset))
        if head == "regression":
            cfg["outputs"] = 8
            self.bins = None
        elif head == "classification":
            if int(bins) < 2:
                raise ValueError(f"a classification head needs at least 2 bins, got {bins}")
            cfg["outputs"] = 8 * int(bins)
            self.bins = int(bins)
        else:
            raise ValueError(f"head must be 'regression' or 'classification', got {head!r}")
        if dropout is not None:
            cfg["dropout"] = float(dropout)
        cfg.setdefault("arch", "plain")
        if cfg["arch"] not in ("plain", "mobile"):
            raise ValueError(f"unknown arch {cfg['arch']!r} (plain, mobile)")
        self.config = cfg
        self.head = head
        convs, pools, side = list(cfg["convs"]), set(cfg["pool_after"]), int(cfg["input"])
        if side % (2 ** len(pools)) != 0:
            raise ValueError(f"input side {side} is not divisible by 2 per pool ({len(pools)} pools)")
        self._layers = []
        cin = 2
        for i, cout in enumerate(convs, start=1):
            halve = i in pools
            if cfg["arch"] == "plain":
                self.add_module(f"conv{i}", nn.Conv2d(cin, cout, 3, padding=1, bias=False))
                self.add_module(f"bn{i}", nn.BatchNorm2d(cout))
                self._layers.append(("plain", i, halve, False))
            elif i == 1:
                self.add_module(f"conv{i}", nn.Conv2d(cin, cout, 3, stride=2 if halve else 1, padding=1, bias=False))
                self.add_module(f"bn{i}", nn.BatchNorm2d(cout))
                self._layers.append(("stem", i, halve, False))
            else:
                stride = 2 if halve else 1
                self.add_module(f"dw{i}", nn.Conv2d(cin, cin, 3, stride=stride, padding=1, groups=cin, bias=False))
                self.add_module(f"dwbn{i}", nn.BatchNorm2d(cin))
                self.add_module(f"conv{i}", nn.Conv2d(cin, cout, 1, bias=False))
                self.add_module(f"bn{i}", nn.BatchNorm2d(cout))
                self._layers.append(("separable", i, halve, stride == 1 and cin == cout))
            side //= 2 if halve else 1
            cin = cout
        self.drop = nn.Dropout(float(cfg.get("dropout", 0.0)))
        self.fc1 = nn.Linear(cin * side * side, int(cfg["fc"]))
        self.fc2 = nn.Linear(int(cfg["fc"]), cfg["outputs"])
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
            elif isinstance(m, nn.Linear):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)

    def forward(self, x):
        s = int(self.config["input"])
        if x.dim() != 4 or x.shape[1] != 2 or x.shape[2] != s or x.shape[3] != s:
            raise ValueError(f"input of shape {tuple(x.shape)}, the network takes [N, 2, {s}, {s}]")
        for kind, i, halve, residual in self._layers:
            block_in = x
            if kind == "separable":
                x = F.relu(getattr(self, f"dwbn{i}")(getattr(self, f"dw{i}")(x)))
            x = F.relu(getattr(self, f"bn{i}")(getattr(self, f"conv{i}")(x)))
            if kind == "plain" and halve:
                x = F.max_pool2d(x, 2)
            if residual:
                x = block_in + x
        x = self.drop(x)
        x = torch.flatten(x, 1)
        x = self.drop(F.relu(self.fc1(x)))
        return self.fc2(x)


def _head_name(module):
    return "regression" if module.bins is None else f"classification/{module.bins}"


def export(module, path, rho=32.0, target_scale=1.0, provenance=None):
    """Writes ``module`` (a :class:`HomographyNet`) as a homnet weights file (``homnet-weights/2``)
    that homnet's engines, ``homnet quantize`` and the firmware read. homnet checks every tensor
    against the network the module's config describes (names, shapes, finite values) and refuses
    the file otherwise. ``rho``: the perturbation bound of the training pairs (32 for
    paper-train); ``target_scale``: pixels per regression output unit. Returns the number of
    tensors written."""
    if not isinstance(module, HomographyNet):
        raise TypeError(f"export takes a homnet.torch.HomographyNet, got {type(module).__name__}")
    tensors = {}
    for name, t in module.state_dict().items():
        if name.endswith("num_batches_tracked"):
            continue
        tensors[name] = np.ascontiguousarray(t.detach().to("cpu", torch.float32).numpy())
    meta = {"exported_from": f"torch {torch.__version__}"}
    meta.update({str(k): str(v) for k, v in (provenance or {}).items()})
    return _homnet.write_weights(
        os.fspath(path),
        json.dumps(module.config),
        _head_name(module),
        float(rho),
        float(target_scale),
        tensors,
        meta,
    )


def load(path):
    """A homnet f32 weights file as a :class:`HomographyNet` (in eval mode)."""
    tensors, meta = read_safetensors(path, metadata=True)
    if "config" not in meta:
        raise ValueError(f"{os.fspath(path)}: no metadata 'config': not a homnet weights file")
    head = meta.get("head", "regression")
    cfg = json.loads(meta["config"])
    if head.startswith("classification/"):
        module = HomographyNet(config=cfg, head="classification", bins=int(head.split("/")[1]))
    else:
        module = HomographyNet(config=cfg, head="regression")
    state = {k: torch.from_numpy(np.array(v)) for k, v in tensors.items()}
    missing, unexpected = module.load_state_dict(state, strict=False)
    missing = [m for m in missing if not m.endswith("num_batches_tracked")]
    if missing or unexpected:
        raise ValueError(f"{os.fspath(path)}: tensors missing {missing}, unexpected {unexpected}")
    return module.eval()


class PairDataset(torch.utils.data.IterableDataset):
    """Training pairs from homnet's generator, as ``homnet train`` draws them: ``(x, y)`` with
    ``x`` float32 ``[2, P, P]`` (the network input) and ``y`` float32 ``[8]`` (the offsets in
    pixels, du1, dv1, ..., du4, dv4).

    Pairs ``start, start + 1, ...`` (``count`` of them, or without end when None); with several
    ``DataLoader`` workers each takes every k-th pair, so no pair repeats. Arguments as for
    :class:`homnet.Generator`.
    """

    def __init__(self, images, preset="paper-train", seed=0, start=0, count=None, chunk=64, real_photo=False, **augment):
        super().__init__()
        self.args = (images, preset, seed, real_photo, augment)
        self.start, self.count, self.chunk = int(start), count, int(chunk)
        if self.chunk < 1:
            raise ValueError("chunk must be at least 1")

    def __iter__(self):
        images, preset, seed, real_photo, augment = self.args
        gen = Generator(images, preset=preset, seed=seed, real_photo=real_photo, **augment)
        info = torch.utils.data.get_worker_info()
        worker, workers = (0, 1) if info is None else (info.id, info.num_workers)
        end = None if self.count is None else self.start + int(self.count)
        # Chunks of `chunk` consecutive pairs, dealt out to the workers in turn.
        k = 0
        while True:
            lo = self.start + k * self.chunk
            if end is not None and lo >= end:
                return
            if k % workers == worker:
                n = self.chunk if end is None else min(self.chunk, end - lo)
                patches, offsets = gen.batch(lo, n)
                x = torch.from_numpy(_homnet.network_input(patches))
                y = torch.from_numpy(offsets.reshape(n, 8))
                for i in range(n):
                    yield x[i], y[i]
            k += 1
