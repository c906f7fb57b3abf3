"""The generator from Python gives exactly the pairs `homnet generate` writes."""

import numpy as np
import pytest

import homnet


def generated(run_homnet, tmp_path, photos, *flags):
    out = tmp_path / "pairs.safetensors"
    run_homnet("generate", *[f for p in photos for f in ("--images", p)], "--out", out, *flags)
    return homnet.read_safetensors(out, metadata=True)


def test_paper_test_pairs_equal_the_command_bit_for_bit(run_homnet, tmp_path, photos):
    t, meta = generated(run_homnet, tmp_path, photos, "--preset", "paper-test", "--pairs", "24", "--seed", "5")
    patches, offsets = homnet.generate(photos, preset="paper-test", pairs=24, seed=5)
    assert patches.dtype == np.uint8 and patches.shape == (24, 2, 256, 256)
    assert offsets.dtype == np.float32 and offsets.shape == (24, 4, 2)
    np.testing.assert_array_equal(patches, t["patches"])
    np.testing.assert_array_equal(offsets.reshape(24, 8), t["offsets"].reshape(24, 8))
    assert meta["preset"] == "paper-test" and meta["seed"] == "5"
    assert np.all(np.abs(offsets) <= 64)


def test_augmented_training_pairs_equal_the_command(run_homnet, tmp_path, photos):
    flags = ("--preset", "paper-train", "--pairs", "16", "--seed", "9", "--real-photo", "--jpeg", "30")
    t, _ = generated(run_homnet, tmp_path, photos, *flags)
    patches, offsets = homnet.generate(photos, preset="paper-train", pairs=16, seed=9, real_photo=True, jpeg=30)
    np.testing.assert_array_equal(patches, t["patches"])
    np.testing.assert_array_equal(offsets.reshape(16, 8), t["offsets"].reshape(16, 8))
    plain, _ = homnet.generate(photos, preset="paper-train", pairs=16, seed=9)
    assert not np.array_equal(plain, patches), "the augmentations changed nothing"


def test_a_batch_is_the_same_pairs_wherever_it_starts(photos):
    g = homnet.Generator(photos, preset="paper-train", seed=2)
    p, o = g.batch(0, 12)
    p2, o2 = g.batch(5, 4)
    np.testing.assert_array_equal(p[5:9], p2)
    np.testing.assert_array_equal(o[5:9], o2)
    assert (g.patch, g.rho, g.preset) == (128, 32.0, "paper-train")


def test_bad_arguments_are_refused_naming_the_problem(photos, tmp_path):
    with pytest.raises(ValueError, match="unknown augmentation 'blurr'"):
        homnet.Generator(photos, blurr=3)
    with pytest.raises(ValueError, match="whole number"):
        homnet.Generator(photos, jpeg=2.5)
    with pytest.raises(homnet.HomnetError, match="preset"):
        homnet.Generator(photos, preset="paper-huge")
    with pytest.raises(ValueError, match="no images"):
        homnet.Generator([])
    with pytest.raises(ValueError, match="number of pairs"):
        homnet.Generator(photos).batch(0, 0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(homnet.HomnetError):
        homnet.generate([tmp_path / "empty"], pairs=2)
    with pytest.raises(TypeError):
        homnet.Generator(3)


def test_load_gray_is_the_file_the_command_reads(photos, tmp_path):
    from conftest import write_pgm

    g = homnet.load_gray(photos[1])
    assert g.dtype == np.uint8 and g.ndim == 2
    back = homnet.load_gray(write_pgm(tmp_path / "g.pgm", g))
    np.testing.assert_array_equal(back, g)
    (tmp_path / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    with pytest.raises(homnet.HomnetError, match="bad.png"):
        homnet.load_gray(tmp_path / "bad.png")
