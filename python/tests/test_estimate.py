"""The estimator from Python equals `homnet estimate --json` on the same files."""

import json
import threading
import time

import numpy as np
import pytest

import homnet


def cascade(models, int8=False):
    ext = ".int8.safetensors" if int8 else ".safetensors"
    return [models / f"compact-regression{s}{ext}" for s in ("", "-stage2", "-stage3")]


def same(py, cli):
    """The package's dict against the command's JSON: every key, the arrays exactly."""
    assert set(py) == set(cli), (set(py), set(cli))
    for k, v in cli.items():
        if isinstance(py[k], np.ndarray):
            np.testing.assert_array_equal(py[k].ravel(), np.asarray(v, dtype=np.float64).ravel(), err_msg=k)
        else:
            assert py[k] == v, k


def test_the_default_estimator_equals_the_command_and_finds_the_shift(shifted_pair, run_homnet):
    fa, fb, a, b = shifted_pair
    cli = json.loads(run_homnet("estimate", fa, fb, "--json"))
    est = homnet.Estimator()
    r = est.estimate(a, b)
    same(r, cli)
    same(est.estimate_files(fa, fb), cli)
    # A's pixel (x + 6, y + 4) is B's (x, y): A -> B moves by (-6, -4).
    assert r["h"].shape == (3, 3) and r["h"][2, 2] == 1.0
    np.testing.assert_allclose(r["h"][:2, 2], [-6.0, -4.0], atol=0.5)
    np.testing.assert_allclose(r["offsets"], np.tile([6.0, 4.0], (4, 1)), atol=0.5)


@pytest.mark.parametrize("int8", [False, True])
def test_a_stage_list_equals_the_command(shifted_pair, run_homnet, models, int8):
    fa, fb, a, b = shifted_pair
    s = cascade(models, int8)
    cli = json.loads(run_homnet("estimate", "--model", s[0], "--stage", s[1], "--stage", s[2], fa, fb, "--json"))
    r = homnet.Estimator(s).estimate(a, b)
    same(r, cli)
    assert r["offsets"].shape == (4, 2)
    cli2 = json.loads(run_homnet("estimate", "--model", s[0], fa, fb, "--json", "--symmetries", "2"))
    same(homnet.Estimator(s[0], symmetries=2).estimate(a, b), cli2)


def test_the_classification_head_gives_confidences_as_the_command_does(shifted_pair, run_homnet, models):
    fa, fb, a, b = shifted_pair
    m = models / "compact-classification.safetensors"
    cli = json.loads(run_homnet("estimate", "--model", m, fa, fb, "--json"))
    r = homnet.Estimator([m]).estimate(a, b)
    same(r, cli)
    assert r["confidence"].shape == (4,) and np.all((r["confidence"] >= 0) & (r["confidence"] <= 1))


def test_arrays_of_any_strides_are_the_images_they_show(shifted_pair, models):
    _, _, a, b = shifted_pair
    est = homnet.Estimator(cascade(models)[0])
    flipped = est.estimate(np.ascontiguousarray(a[::-1]), np.ascontiguousarray(b[::-1]))
    np.testing.assert_array_equal(est.estimate(a[::-1], b[::-1])["h"], flipped["h"])


def test_bad_input_raises_a_clear_error(shifted_pair, models, tmp_path):
    _, _, a, b = shifted_pair
    est = homnet.Estimator(cascade(models)[0])
    with pytest.raises(TypeError, match="uint8"):
        est.estimate(a.astype(np.float32), b)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        est.estimate(np.stack([a, a], -1), b)
    with pytest.raises(ValueError, match="same size"):
        est.estimate(a, b[:-1])
    with pytest.raises(ValueError, match="symmetries"):
        homnet.Estimator(symmetries=2)
    with pytest.raises(ValueError, match="empty"):
        homnet.Estimator([])
    with pytest.raises(homnet.HomnetError, match="no-such-model"):
        homnet.Estimator([tmp_path / "no-such-model.safetensors"])
    broken = tmp_path / "broken.safetensors"
    data = bytearray((models / "compact-regression.int8.safetensors").read_bytes())
    data[len(data) // 2] ^= 0xFF
    broken.write_bytes(bytes(data))
    with pytest.raises(homnet.HomnetError, match="checksum"):
        homnet.Estimator([broken])
    with pytest.raises(homnet.HomnetError, match="HOMNET_HOME|not there"):
        homnet.Estimator(home=tmp_path)
    with pytest.raises(homnet.HomnetError):
        est.estimate_files(tmp_path / "missing.png", tmp_path / "missing.png")


def test_the_gil_is_released_while_homnet_computes(photos, models):
    """A Python thread keeps counting while a long batch runs in homnet."""
    g = homnet.Generator(photos, preset="paper-train", seed=3)
    x = homnet.network_input(g.batch(0, 48)[0])
    m = homnet.Model(models / "wide-regression.safetensors")
    counted, stop = [0], threading.Event()

    def count():
        while not stop.is_set():
            counted[0] += 1

    t = threading.Thread(target=count)
    t.start()
    time.sleep(0.05)
    before = counted[0]
    t0 = time.perf_counter()
    m.forward(x)
    elapsed = time.perf_counter() - t0
    during = counted[0] - before
    stop.set()
    t.join()
    # Holding the GIL would leave the counter at most a switch interval's worth of steps.
    assert elapsed > 0.05 and during > 10_000, (elapsed, during)
