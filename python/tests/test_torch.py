"""PyTorch HomographyNets: homnet's layer names and layouts, export to homnet's engines within
1e-4, the dataset over the exact generator, and on to int8.

Skipped when torch is not installed, unless HOMNET_REQUIRE_TORCH=1 (CI sets it where torch
installed), where a missing torch fails."""

import os

import numpy as np
import pytest

import homnet

if os.environ.get("HOMNET_REQUIRE_TORCH") == "1":
    import torch  # noqa: F401  (a failure here is the point)
else:
    torch = pytest.importorskip("torch")

import homnet.torch as ht  # noqa: E402


def randomised(module, seed):
    """A module with random weights and BatchNorm statistics away from (0, 1), in eval mode."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, b in module.named_buffers():
            if name.endswith("running_mean"):
                b.copy_(torch.randn(b.shape, generator=g) * 0.2)
            elif name.endswith("running_var"):
                b.copy_(torch.rand(b.shape, generator=g) + 0.5)
        for name, p in module.named_parameters():
            if "bn" in name:
                p.copy_(torch.rand(p.shape, generator=g) + 0.5 if name.endswith("weight") else torch.randn(p.shape, generator=g) * 0.1)
    return module.eval()


def inputs(photos, n, side=128, seed=4):
    patches, offsets = homnet.generate(photos, preset="paper-train", pairs=n, seed=seed)
    assert patches.shape[-1] == side
    return homnet.network_input(patches), offsets


def close(theirs, ours):
    """Within 1e-4 of the outputs' scale."""
    scale = max(1.0, float(np.abs(theirs).max()))
    err = float(np.abs(theirs - ours).max())
    assert err <= 1e-4 * scale, (err, scale)


@pytest.mark.parametrize("preset", ["paper", "compact", "wide", "mobile"])
def test_an_exported_module_runs_on_homnets_engine_as_in_torch(preset, photos, tmp_path):
    torch.manual_seed(1)
    m = randomised(ht.HomographyNet(preset), seed=2)
    x, _ = inputs(photos, 3)
    with torch.no_grad():
        want = m(torch.from_numpy(x)).numpy()
    path = tmp_path / f"{preset}.safetensors"
    n = ht.export(m, path)
    assert n == len([k for k in m.state_dict() if not k.endswith("num_batches_tracked")])
    ours = homnet.Model(path)
    assert ours.config["convs"] == homnet.preset_config(preset)["convs"]
    close(want, ours.forward(x))


def test_the_classification_head_exports_its_logits(photos, tmp_path):
    torch.manual_seed(3)
    m = randomised(ht.HomographyNet("compact", head="classification", bins=21), seed=4)
    x, _ = inputs(photos, 2)
    with torch.no_grad():
        want = m(torch.from_numpy(x)).numpy()
    ht.export(m, tmp_path / "cls.safetensors")
    ours = homnet.Model(tmp_path / "cls.safetensors")
    assert (ours.head, ours.bins) == ("classification", 21)
    close(want, ours.forward(x))


def test_a_homnet_file_loads_into_the_module_and_agrees(models, photos):
    path = models / "compact-regression.safetensors"
    m = ht.load(path)
    x, _ = inputs(photos, 4)
    with torch.no_grad():
        theirs = m(torch.from_numpy(x)).numpy()
    close(theirs, homnet.Model(path).forward(x))
    # The mobile network as well (the board's).
    mob = models / "board-regression.safetensors"
    with torch.no_grad():
        theirs = ht.load(mob)(torch.from_numpy(x)).numpy()
    close(theirs, homnet.Model(mob).forward(x))


def test_export_refuses_what_homnet_could_not_run(tmp_path):
    m = ht.HomographyNet("compact")
    with torch.no_grad():
        m.fc1.weight[0, 0] = float("nan")
    with pytest.raises(homnet.HomnetError, match="fc1.weight"):
        ht.export(m, tmp_path / "nan.safetensors")
    assert not (tmp_path / "nan.safetensors").exists()
    with pytest.raises(TypeError):
        ht.export(torch.nn.Linear(2, 2), tmp_path / "x.safetensors")
    with pytest.raises(homnet.HomnetError, match="rho"):
        ht.export(ht.HomographyNet("compact"), tmp_path / "r.safetensors", rho=0)
    with pytest.raises(ValueError, match="head"):
        ht.HomographyNet("compact", head="segmentation")


def test_the_dataset_is_the_generator_and_workers_share_it_without_repeats(photos):
    ds = ht.PairDataset(photos, preset="paper-train", seed=6, count=10, chunk=4)
    got = list(ds)
    patches, offsets = homnet.generate(photos, preset="paper-train", pairs=10, seed=6)
    assert len(got) == 10
    for i, (x, y) in enumerate(got):
        np.testing.assert_array_equal(x.numpy(), homnet.network_input(patches[i]))
        np.testing.assert_array_equal(y.numpy(), offsets[i].reshape(8))
    loader = torch.utils.data.DataLoader(
        ht.PairDataset(photos, preset="paper-train", seed=6, count=10, chunk=3), batch_size=None, num_workers=2
    )
    seen = sorted(tuple(y.numpy().tolist()) for _, y in loader)
    assert seen == sorted(tuple(o.reshape(8).tolist()) for o in offsets)


def test_trained_in_torch_then_quantised_and_run_on_the_int8_engine(photos, tmp_path):
    torch.manual_seed(5)
    m = ht.HomographyNet("compact", dropout=0.0)
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    loader = torch.utils.data.DataLoader(ht.PairDataset(photos, seed=8, count=8 * 16), batch_size=16)
    m.train()
    for x, y in loader:
        opt.zero_grad()
        loss = torch.nn.functional.mse_loss(m(x), y)
        loss.backward()
        opt.step()
    m.eval()
    f32 = tmp_path / "torch.safetensors"
    ht.export(m, f32)
    q = tmp_path / "torch.int8.safetensors"
    size = homnet.quantize(f32, q, photos, pairs=32)
    assert size == q.stat().st_size and size < f32.stat().st_size / 3
    x, offsets = inputs(photos, 16, seed=12)
    with torch.no_grad():
        want = m(torch.from_numpy(x)).numpy()
    close(want, homnet.Model(f32).forward(x))
    got = homnet.Model(q).forward(x)
    # int8 against f32: within a few percent of the outputs' spread.
    assert np.abs(got - want).mean() < 0.05 * np.abs(want).mean() + 0.05, np.abs(got - want).mean()
