"""homnet from Python: deep image homography estimation on homnet's own CPU engine.

Everything here calls the same Rust code as the ``homnet`` command, so results are the
command's, bit for bit:

- :class:`Estimator` -- the homography between two grey images (the bundled default estimator,
  or a list of stage files, f32 or int8), as ``homnet estimate --json`` gives it.
- :func:`generate` / :class:`Generator` -- the paper's pair generator (the same pairs
  ``homnet generate`` writes for the same images, preset and seed).
- :class:`Model` -- a weights file on homnet's f32 or int8 engine, on numpy batches.
- :func:`load_gray`, :func:`read_safetensors`, :func:`network_input`, :func:`quantize`.
- :mod:`homnet.torch` -- PyTorch HomographyNets with homnet's layer names, their export to a
  homnet weights file, and a ``torch.utils.data.IterableDataset`` over the generator (imports
  torch only when used).

Errors homnet reports arrive as :class:`HomnetError` carrying homnet's message; arrays of the
wrong type or shape raise ``TypeError`` / ``ValueError``. The GIL is released while homnet
computes, so threads run in parallel.

Conventions (the label's direction is the one most reimplementations get wrong): the
homography ``h`` maps A's pixels to B's. The offsets ``d`` are given at the corners ``c`` (top-left,
top-right, bottom-right, bottom-left, as (x, y)): the scene at A's pixel ``c + d`` appears at B's
pixel ``c``, so ``h`` maps ``c + d`` to ``c`` (the generator's label; docs/data.md).
"""

import json
import os
import pathlib

import numpy as np

from . import _homnet
from ._homnet import HomnetError, __version__

__all__ = [
    "Estimator",
    "Generator",
    "HomnetError",
    "Model",
    "generate",
    "load_gray",
    "network_input",
    "preset_config",
    "quantize",
    "read_safetensors",
    "__version__",
]

#: Where the package's copy of the bundled default estimator's models lives (``models/`` below
#: it, as in a homnet checkout).
PACKAGE_HOME = pathlib.Path(__file__).resolve().parent


def bundled_home(home=None):
    """The directory the default estimator's models are read from: ``home`` if given, else
    ``$HOMNET_HOME`` if set (as for the ``homnet`` command), else the package's own copy."""
    if home is not None:
        return pathlib.Path(home)
    env = os.environ.get("HOMNET_HOME")
    return pathlib.Path(env) if env else PACKAGE_HOME


def _paths(xs, what):
    if isinstance(xs, (str, os.PathLike)):
        return [os.fspath(xs)]
    try:
        out = [os.fspath(x) for x in xs]
    except TypeError:
        raise TypeError(f"{what}: expected a path or a list of paths, got {type(xs).__name__}") from None
    return out


def _gray(x, which):
    if not isinstance(x, np.ndarray):
        raise TypeError(f"image {which}: expected a numpy array of dtype uint8 and shape (H, W), got {type(x).__name__}")
    if x.dtype != np.uint8:
        raise TypeError(
            f"image {which}: expected dtype uint8 (grey levels 0-255), got {x.dtype}; "
            "convert explicitly, e.g. np.clip(x * 255, 0, 255).round().astype(np.uint8)"
        )
    if x.ndim != 2:
        raise ValueError(f"image {which}: expected shape (H, W), got {x.shape} (convert colour to grey first)")
    return x


def _estimate(text):
    d = json.loads(text)
    d["h"] = np.asarray(d["h"], dtype=np.float64).reshape(3, 3)
    d["offsets"] = np.asarray(d["offsets"], dtype=np.float64).reshape(4, 2)
    if d.get("confidence") is not None:
        d["confidence"] = np.asarray(d["confidence"], dtype=np.float64)
    return d


class Estimator:
    """The homography between two grey images.

    ``stages=None`` is the bundled default estimator, the one ``homnet estimate A B`` runs with
    no ``--model`` (read from :func:`bundled_home`); otherwise a path or a list of stage files,
    stage 1 first (f32 or int8; ``homnet estimate --model S1 --stage S2 ...``), and
    ``symmetries`` averages each estimate over that many of the pair's symmetry variants (1, 2,
    4, 8 or 16; stage lists only). ``home`` overrides where the default estimator's models are.
    """

    def __init__(self, stages=None, symmetries=1, home=None):
        stages = None if stages is None else _paths(stages, "stages")
        self._inner = _homnet.Estimator(stages, int(symmetries), os.fspath(bundled_home(home)))

    @property
    def name(self):
        """The stages' names, or ``"homnet (default)"``."""
        return self._inner.name

    def estimate(self, a, b, allow_different_sizes=False):
        """The estimate for grey images ``a`` and ``b`` (``uint8`` arrays of shape ``(H, W)``).

        Returns a dict: ``"h"`` (3x3 float64, A's pixels to B's, ``h[2, 2] == 1``),
        ``"offsets"`` (4x2, at A's corners), ``"confidence"`` (per corner) where the method gives
        one, and for the default estimator its route, verdict and evidence, all as
        ``homnet estimate --json`` prints them.
        """
        return _estimate(self._inner.estimate_json(_gray(a, "a"), _gray(b, "b"), bool(allow_different_sizes)))

    def estimate_files(self, a, b, allow_different_sizes=False):
        """:meth:`estimate` on two image files, loaded exactly as the command loads them."""
        return _estimate(self._inner.estimate_files_json(os.fspath(a), os.fspath(b), bool(allow_different_sizes)))

    def __repr__(self):
        return f"homnet.Estimator({self.name!r})"


class Generator:
    """The paper's pair generator over fixed images (files or directories, scanned recursively
    and resized to the preset's size once, as ``homnet generate`` does).

    ``preset``: ``"paper-train"`` (320x240 images, 128 px patches, rho 32) or ``"paper-test"``
    (640x480, 256 px, rho 64). Pair ``i`` is a pure function of (images, preset, seed,
    augmentations, i). ``real_photo=True`` and keyword augmentations (``motion_blur``, ``noise``,
    ``brightness``, ``contrast``, ``occlusions``, ``gamma``, ``shading``, ``defocus``,
    ``jpeg``) are ``homnet generate``'s flags of the same names.
    """

    def __init__(self, images, preset="paper-test", seed=0, real_photo=False, **augment):
        self._inner = _homnet.Generator(
            _paths(images, "images"), str(preset), int(seed), {k: float(v) for k, v in augment.items()}, bool(real_photo)
        )

    def batch(self, start, count):
        """Pairs ``start .. start + count``: ``(patches, offsets)``, ``uint8 [count, 2, P, P]``
        (channel 0 is A, 1 is B) and ``float32 [count, 4, 2]``."""
        return self._inner.batch(int(start), int(count))

    @property
    def patch(self):
        return self._inner.patch

    @property
    def rho(self):
        return self._inner.rho

    @property
    def preset(self):
        return self._inner.preset

    @property
    def skipped(self):
        """Image files that could not be read, as ``(path, reason)``."""
        return self._inner.skipped


def generate(images, preset="paper-test", pairs=None, seed=0, real_photo=False, **augment):
    """Pairs ``0 .. pairs`` of :class:`Generator`: ``(patches, offsets)``, bit for bit what
    ``homnet generate --images ... --preset P --pairs N --seed S`` writes (its ``patches`` and
    ``offsets`` tensors). ``pairs`` defaults to the preset's size (5000 for paper-test)."""
    g = Generator(images, preset=preset, seed=seed, real_photo=real_photo, **augment)
    if pairs is None:
        pairs = g._inner.default_pairs
        if pairs == 0:
            raise ValueError(f"preset {preset!r} has no default size: give pairs=")
    return g.batch(0, pairs)


class Model:
    """A weights file (f32 ``homnet-weights/2``, a checkpoint, or int8 ``homnet-int8/2``) on
    the engine of its precision."""

    def __init__(self, path):
        self.path = os.fspath(path)
        self._inner = _homnet.Model(self.path)

    @staticmethod
    def _input(x):
        if not isinstance(x, np.ndarray):
            raise TypeError(f"expected a numpy array [N, 2, S, S], got {type(x).__name__}")
        if x.dtype == np.uint8:
            raise TypeError("expected the network's float input; for uint8 patches use homnet.network_input(patches)")
        if x.ndim != 4:
            raise ValueError(f"expected an array [N, 2, S, S], got shape {x.shape}")
        return np.ascontiguousarray(x, dtype=np.float32)

    def forward(self, x):
        """The head's raw outputs for ``x`` (float32 ``[N, 2, S, S]``, the network's input as
        :func:`network_input` makes it): ``[N, 8]`` for regression (offsets / target scale),
        ``[N, 8 * bins]`` logits for classification."""
        return self._inner.forward(self._input(x))

    def predict(self, x):
        """Offsets ``[N, 4, 2]`` in pixels of the network's input (regression outputs times the
        target scale, clamped to [-rho, rho]; classification: the most likely bins)."""
        return self._inner.predict(self._input(x))

    @property
    def config(self):
        """The network, as the file's metadata ``config`` describes it."""
        return json.loads(self._inner.config_json)

    head = property(lambda self: self._inner.head, doc='"regression" or "classification".')
    bins = property(lambda self: self._inner.bins, doc="Classification bins per coordinate (None: regression).")
    rho = property(lambda self: self._inner.rho, doc="The rho the model was trained with.")
    target_scale = property(lambda self: self._inner.target_scale, doc="Regression: pixels per output unit.")
    is_int8 = property(lambda self: self._inner.is_int8, doc="True on the int8 engine.")
    name = property(lambda self: self._inner.name, doc="The file's name without .safetensors.")
    input_side = property(lambda self: self._inner.input_side, doc="The input's side in pixels.")

    def __repr__(self):
        return f"homnet.Model({self.path!r}: {self.head}, {'int8' if self.is_int8 else 'f32'})"


def load_gray(path):
    """An image file as ``homnet`` loads it: grey (BT.601 luma for colour), ``uint8 (H, W)``."""
    return _homnet.load_gray(os.fspath(path))


def read_safetensors(path, metadata=False):
    """A safetensors file by homnet's reader (its checksum, offsets and sizes checked): a dict
    of numpy arrays by tensor name, and with ``metadata=True`` also the metadata dict."""
    tensors, meta = _homnet.read_safetensors(os.fspath(path))
    return (tensors, meta) if metadata else tensors


def network_input(patches):
    """The network's float32 input for ``uint8`` patches (any shape, e.g. ``[N, 2, P, P]``):
    ``2 * (p / 255 - 0.5)``, computed by homnet's own functions."""
    if not isinstance(patches, np.ndarray) or patches.dtype != np.uint8:
        raise TypeError("network_input takes a numpy array of dtype uint8")
    return _homnet.network_input(patches)


def preset_config(name):
    """A preset's network (``"paper"``, ``"compact"``, ``"wide"``, ``"mobile"``) as weights
    files describe it."""
    return json.loads(_homnet.preset_config(str(name)))


def quantize(model, out, images, pairs=256, seed=0, stage_of=(), equalise=True):
    """``homnet quantize``: writes ``out``, an int8 file of the f32 ``model``, calibrated on
    ``pairs`` pairs cut from ``images``; ``stage_of`` lists the earlier stages' f32 files for a
    later cascade stage; ``equalise=False`` quantises a mobile network without first scaling its
    outlier channels down (``--no-equalise``). Returns the int8 file's size in bytes."""
    return _homnet.quantize(
        os.fspath(model),
        os.fspath(out),
        _paths(images, "images"),
        int(pairs),
        int(seed),
        _paths(stage_of, "stage_of"),
        bool(equalise),
    )
