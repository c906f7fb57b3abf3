"""Train a HomographyNet in PyTorch on homnet's pair generator, export it to homnet, quantise it
to int8 and run it on homnet's int8 engine, printing the corner error at every step.

    python python/examples/train_torch.py --iterations 300 --out torch-run

By default the network starts from the bundled compact model (models/compact-regression.safetensors,
loaded into PyTorch by homnet.torch.load) and is fine-tuned with Adam; --from-scratch starts
from random weights instead (a few hundred iterations then barely leave the identity's error:
homnet's own runs take thousands). The training pairs come from six of the bundled photographs
(data/cc0), the test pairs from the other two, both cut as the paper cuts its training pairs
(320x240, 128 px patches, rho 32).
"""

import argparse
import pathlib
import time

import numpy as np
import torch

import homnet
import homnet.torch as ht

ROOT = pathlib.Path(__file__).resolve().parents[2]


def mace(pred, offsets):
    """Mean average corner error in pixels: the mean over pairs and corners of the distance."""
    return float(np.mean(np.linalg.norm(np.asarray(pred).reshape(-1, 4, 2) - offsets.reshape(-1, 4, 2), axis=-1)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-4, help="Adam's learning rate, cosine to 0")
    ap.add_argument("--from-scratch", action="store_true", help="random weights instead of the bundled model")
    ap.add_argument("--preset", default="compact", help="with --from-scratch: paper, compact, wide or mobile")
    ap.add_argument("--init", type=pathlib.Path, default=ROOT / "models" / "compact-regression.safetensors")
    ap.add_argument("--images", type=pathlib.Path, default=ROOT / "data" / "cc0")
    ap.add_argument("--test-pairs", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=pathlib.Path, required=True, help="directory for the f32 and int8 files")
    a = ap.parse_args()
    if a.iterations < 1 or a.batch < 1:
        ap.error("--iterations and --batch must be at least 1")
    photos = sorted(p for p in a.images.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if len(photos) < 3:
        ap.error(f"{a.images} holds {len(photos)} photographs; at least 3 are needed (train and test)")
    train, test = photos[:-2], photos[-2:]
    a.out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(a.seed)

    patches, offsets = homnet.generate(test, preset="paper-train", pairs=a.test_pairs, seed=a.seed + 1000)
    x_test = homnet.network_input(patches)
    print(f"test: {a.test_pairs} pairs from {', '.join(p.name for p in test)}")
    print(f"  identity (no motion)            MACE {mace(np.zeros_like(offsets), offsets):6.2f} px")

    if a.from_scratch:
        model, start = ht.HomographyNet(a.preset, dropout=0.0), f"{a.preset}, random weights"
    else:
        model, start = ht.load(a.init), f"{a.init.name} (homnet-trained)"
    name = a.preset if a.from_scratch else a.init.name.split(".")[0]
    opt = torch.optim.Adam(model.parameters(), lr=a.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, a.iterations)
    data = ht.PairDataset(train, preset="paper-train", seed=a.seed, count=a.iterations * a.batch)
    loader = torch.utils.data.DataLoader(data, batch_size=a.batch)

    def train_mode():
        # Fine-tuning keeps the model's BatchNorm statistics: batches of 16 pairs from six
        # photographs would replace them with noisier ones.
        model.train()
        if not a.from_scratch:
            for m in model.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.eval()

    def test_error():
        model.eval()
        with torch.no_grad():
            pred = model(torch.from_numpy(x_test)).numpy()
        train_mode()
        return mace(pred, offsets)

    print(f"train: from {start} in PyTorch {torch.__version__}, {a.iterations} iterations of {a.batch} pairs from {len(train)} photographs")
    print(f"  before training                 MACE {test_error():6.2f} px")
    t0 = time.perf_counter()
    train_mode()
    every = max(1, a.iterations // 6)
    for it, (x, y) in enumerate(loader, start=1):
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(model(x), y)
        loss.backward()
        opt.step()
        sched.step()
        if it % every == 0 or it == a.iterations:
            print(f"  iteration {it:5d}  loss {loss.item():8.2f}  test MACE {test_error():6.2f} px  ({time.perf_counter() - t0:5.1f} s)")
    model.eval()
    with torch.no_grad():
        torch_pred = model(torch.from_numpy(x_test)).numpy()
    print(f"  PyTorch, eval mode              MACE {mace(torch_pred, offsets):6.2f} px")

    f32 = a.out / f"torch-{name}.safetensors"
    n = ht.export(model, f32, rho=32.0, provenance={"trained_by": "python/examples/train_torch.py"})
    engine = homnet.Model(f32)
    f32_pred = engine.predict(x_test)
    gap = float(np.abs(engine.forward(x_test) - torch_pred).max())
    print(f"export: {n} tensors to {f32} ({f32.stat().st_size:,} bytes)")
    print(f"  homnet f32 engine               MACE {mace(f32_pred, offsets):6.2f} px  (largest output difference to PyTorch {gap:.2e})")

    q = a.out / f"torch-{name}.int8.safetensors"
    size = homnet.quantize(f32, q, train, pairs=256, seed=a.seed + 7)
    print(f"quantise: {q} ({size:,} bytes), calibrated on 256 training pairs")
    int8_pred = homnet.Model(q).predict(x_test)
    print(f"  homnet int8 engine              MACE {mace(int8_pred, offsets):6.2f} px")
    print(f"next: homnet eval --model {q} ..., or the firmware (firmware-sim/run-qemu.sh with HOMNET_FW_MODEL={q})")


if __name__ == "__main__":
    main()
