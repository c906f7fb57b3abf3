"""Models on numpy batches, the weights reader, the network input."""

import numpy as np
import pytest

import homnet


@pytest.fixture(scope="module")
def pairs(photos):
    patches, offsets = homnet.generate(photos, preset="paper-train", pairs=64, seed=11)
    return homnet.network_input(patches), offsets


def mace(pred, offsets):
    return float(np.mean(np.linalg.norm(pred - offsets, axis=-1)))


def test_the_bundled_model_estimates_generated_pairs(models, pairs):
    x, offsets = pairs
    m = homnet.Model(models / "compact-regression.safetensors")
    assert (m.head, m.rho, m.input_side, m.is_int8) == ("regression", 32.0, 128, False)
    raw = m.forward(x)
    assert raw.shape == (64, 8) and raw.dtype == np.float32
    pred = m.predict(x)
    np.testing.assert_allclose(pred.reshape(64, 8), np.clip(raw * m.target_scale, -32, 32), rtol=0, atol=0)
    identity = mace(np.zeros_like(offsets), offsets)
    assert mace(pred, offsets) < identity / 2, (mace(pred, offsets), identity)


def test_the_int8_engine_is_close_to_the_f32_one(models, pairs):
    x, offsets = pairs
    f = homnet.Model(models / "compact-regression.safetensors").predict(x)
    q = homnet.Model(models / "compact-regression.int8.safetensors")
    assert q.is_int8
    assert abs(mace(q.predict(x), offsets) - mace(f, offsets)) < 0.5


def test_network_input_is_homnets_normalisation():
    p = np.arange(256, dtype=np.uint8).reshape(2, 128)
    x = homnet.network_input(p)
    assert x.dtype == np.float32 and x.shape == p.shape
    want = (p.astype(np.float32) / np.float32(255.0) - np.float32(0.5)) * np.float32(2.0)
    np.testing.assert_array_equal(x, want)
    assert x.min() == -1.0 and x.max() == 1.0


def test_bad_input_is_refused(models, pairs, tmp_path):
    x, _ = pairs
    m = homnet.Model(models / "compact-regression.safetensors")
    with pytest.raises(ValueError, match=r"\[N, 2, 128, 128\]"):
        m.forward(x[:, :, :64, :64])
    with pytest.raises(ValueError, match="shape"):
        m.forward(x[0])
    bad = x[:2].copy()
    bad[1, 0, 3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        m.forward(bad)
    with pytest.raises(TypeError, match="network_input"):
        m.forward(np.zeros((1, 2, 128, 128), np.uint8))
    with pytest.raises(homnet.HomnetError, match="missing.safetensors"):
        homnet.Model(tmp_path / "missing.safetensors")
    (tmp_path / "short.safetensors").write_bytes(b"\x10\x00")
    with pytest.raises(homnet.HomnetError, match="short.safetensors"):
        homnet.Model(tmp_path / "short.safetensors")


def test_read_safetensors_gives_every_tensor_with_its_dtype(models, tmp_path):
    t, meta = homnet.read_safetensors(models / "compact-regression.safetensors", metadata=True)
    assert meta["format"] == "homnet-weights/2" and meta["head"] == "regression"
    assert t["conv1.weight"].shape == (32, 2, 3, 3) and t["conv1.weight"].dtype == np.float32
    assert t["fc1.weight"].shape == (128, 8192)
    q = homnet.read_safetensors(models / "compact-regression.int8.safetensors")
    assert {a.dtype for a in q.values()} >= {np.dtype(np.int8)}
    data = bytearray((models / "compact-regression.safetensors").read_bytes())
    data[-3] ^= 0x40
    (tmp_path / "flipped.safetensors").write_bytes(bytes(data))
    with pytest.raises(homnet.HomnetError, match="checksum"):
        homnet.read_safetensors(tmp_path / "flipped.safetensors")


def test_presets_are_homnets(models):
    assert homnet.preset_config("paper")["convs"] == [64, 64, 64, 64, 128, 128, 128, 128]
    wide = homnet.preset_config("wide")
    assert homnet.Model(models / "wide-regression.safetensors").config == dict(wide, dropout=0.0)
    assert homnet.preset_config("mobile")["arch"] == "mobile"
    with pytest.raises(homnet.HomnetError, match="unknown preset"):
        homnet.preset_config("huge")


def test_quantize_equalises_the_board_networks_outlier_channel(models, photos, pairs, tmp_path):
    # The bundled board stage 1 has one outlier channel (layer 8's channel 217); equalised by
    # default, as `homnet quantize` does, and named in the int8 file's metadata.
    f32 = models / "board-regression.safetensors"
    on, off = tmp_path / "on.int8.safetensors", tmp_path / "off.int8.safetensors"
    homnet.quantize(f32, on, photos, pairs=32)
    homnet.quantize(f32, off, photos, pairs=32, equalise=False)
    _, meta_on = homnet.read_safetensors(on, metadata=True)
    _, meta_off = homnet.read_safetensors(off, metadata=True)
    assert meta_on["channel_equalisation"].startswith("on: ") and "channel 217 /" in meta_on["channel_equalisation"]
    assert meta_off["channel_equalisation"] == "off"
    x, _ = pairs
    want = homnet.Model(f32).forward(x)
    err_on = np.abs(homnet.Model(on).forward(x) - want).mean()
    err_off = np.abs(homnet.Model(off).forward(x) - want).mean()
    # Calibrated on 32 pairs of the bundled photographs: both near f32, the equalised one nearer
    # (0.95 against 1.00 px of mean error here, outputs of 14 px on average).
    assert err_on < err_off < 0.1 * np.abs(want).mean(), (err_on, err_off)
