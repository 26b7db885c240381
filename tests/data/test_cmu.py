"""The CMU loader (:mod:`detgn.data.cmu`) on a real file."""

import numpy as np
from conftest import shared

from data.conftest import bone_lengths
from detgn.data.cmu import load_cmu_file


def test_cmu_real_file_bones_constant():
    root = shared("cmu")
    m = load_cmu_file(root / "train" / "walking" / "walking_1.txt.gz")
    assert m.positions.shape[1:] == (38, 3) and m.fps == 25.0
    lengths = bone_lengths(m)
    np.testing.assert_allclose(lengths, np.broadcast_to(m.skeleton.bone_lengths_mm, lengths.shape), atol=2e-3)
