"""Fixtures: the homnet checkout the package was built from, its `homnet` command (the reference
every result is compared with), bundled photographs, and grey image files."""

import os
import pathlib
import subprocess

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def write_pgm(path, a):
    """A uint8 (H, W) array as a binary PGM file (homnet reads PNM), without any image library."""
    a = np.ascontiguousarray(a, dtype=np.uint8)
    with open(path, "wb") as f:
        f.write(b"P5\n%d %d\n255\n" % (a.shape[1], a.shape[0]))
        f.write(a.tobytes())
    return path


@pytest.fixture(scope="session")
def homnet_bin():
    """The `homnet` command: $HOMNET_BIN, else the checkout's release build. Missing is a
    failure, not a skip: these tests exist to compare the package with the command."""
    p = pathlib.Path(os.environ.get("HOMNET_BIN", ROOT / "target" / "release" / "homnet"))
    if not p.is_file():
        pytest.fail(f"the homnet command is not at {p}: build it (cargo build --release -p homnet-train) or set HOMNET_BIN")
    return p


@pytest.fixture(scope="session")
def run_homnet(homnet_bin):
    def run(*args):
        r = subprocess.run([str(homnet_bin), *map(str, args)], capture_output=True, text=True, cwd=ROOT)
        if r.returncode != 0:
            raise AssertionError(f"homnet {' '.join(map(str, args))} failed ({r.returncode}): {r.stderr}")
        return r.stdout

    return run


@pytest.fixture(scope="session")
def photos():
    files = sorted(p for p in (ROOT / "data" / "cc0").iterdir() if p.suffix in (".png", ".jpg"))
    assert len(files) >= 4, "the bundled photographs (data/cc0) are missing"
    return files


@pytest.fixture(scope="session")
def models():
    return ROOT / "models"


@pytest.fixture()
def shifted_pair(tmp_path, photos):
    """A photograph and a copy moved by (6, 4) px, as PGM files: A's pixel (x + 6, y + 4) is
    B's pixel (x, y)."""
    import homnet

    g = homnet.load_gray(photos[0])
    a, b = g[:-4, :-6], g[4:, 6:]
    return write_pgm(tmp_path / "a.pgm", a), write_pgm(tmp_path / "b.pgm", b), a, b
