"""Orthonormal DCT-II over time as a matrix (LTD's ``get_dct_matrix``; ``scipy.fft.dct(norm="ortho")``)."""

from __future__ import annotations

import numpy as np
import torch


def dct_matrix(length: int) -> np.ndarray:
    """``(length, length)`` orthonormal DCT-II matrix ``D``: coefficients ``c = D x`` of a length-``length``
    signal ``x``; its inverse is ``D.T``.

    ``D[k, i] = w_k cos(pi (i + 1/2) k / length)``, ``w_0 = sqrt(1 / length)``, ``w_k = sqrt(2 / length)``.
    """
    k = np.arange(length)[:, None]
    i = np.arange(length)[None, :]
    d = np.sqrt(2.0 / length) * np.cos(np.pi * (i + 0.5) * k / length)
    d[0] /= np.sqrt(2.0)
    return d


def dct_pair(length: int, coefficients: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(F, length)`` forward and ``(length, F)`` inverse matrices keeping the first ``F`` coefficients."""
    d = dct_matrix(length)[:coefficients]
    return torch.from_numpy(d).float(), torch.from_numpy(d.T.copy()).float()
