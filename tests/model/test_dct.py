"""The DCT matrix (:mod:`detgn.model.dct`) against scipy."""

import numpy as np
import scipy.fft

from detgn.model.dct import dct_matrix


def test_dct_matches_scipy_and_inverts():
    x = np.random.default_rng(0).normal(size=(35, 4))
    d = dct_matrix(35)
    np.testing.assert_allclose(d @ x, scipy.fft.dct(x, type=2, norm="ortho", axis=0), atol=1e-12)
    np.testing.assert_allclose(d.T @ (d @ x), x, atol=1e-12)
