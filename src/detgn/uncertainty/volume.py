"""The human's occupied volume over a forecast horizon, against ISO 13855's separation distance.

What a safety engineer compares: the space the person may occupy within the next ``h`` seconds.

- **Forecast** (level ``p``): the union, over the future frames up to ``h`` and the predicted joints, of the
  joints' level-``p`` ellipsoids (as drawn: recalibrated or online factors applied).
- **ISO 13855 baseline**: every point within ``S = K h + C`` of a joint's last observed position, the
  standard's minimum distance with the human approach speed ``K`` = 1600 mm/s (ISO 13855, for distances
  above 500 mm) and the intrusion distance ``C`` (0 here: the joints themselves are tracked, so no
  reach-through allowance is added; a user may pass the standard's ``C`` for their sensor).

Volumes are counted on a voxel grid (:data:`VOXEL_MM` edges, a voxel counts when its centre is inside), in
m^3. Coverage is exact: the fraction of true joint positions, over the frames up to ``h`` and the
joints, inside the region (for the forecast: inside any of the ellipsoids of frames up to ``h``, not only
their own joint's). Units: positions mm, volumes m^3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from detgn.metrics import horizons
from detgn.uncertainty.boundaries import joint_boundaries
from detgn.uncertainty.calibration import Calibration
from detgn.uncertainty.ellipsoid import chi2_threshold

ISO_K_MM_S = 1600.0
"""ISO 13855's approach speed of the human body, mm/s."""
VOXEL_MM = 20.0
"""Edge of the voxels the volumes are counted on, mm."""
M3_PER_MM3 = 1e-9


@dataclass(frozen=True)
class OccupiedVolume:
    """Per reported horizon: the occupied volume and the coverage of the truth, forecast and ISO baseline.

    Attributes:
        volume_m3: ``(H,)`` the forecast's union of ellipsoids up to each horizon, m^3.
        coverage: ``(H,)`` fraction of true joint positions up to each horizon inside it.
        iso_volume_m3: ``(H,)`` the union of balls of radius ``K h + C`` around the last observed joints.
        iso_coverage: ``(H,)`` fraction of true joint positions up to each horizon inside those balls.
    """

    volume_m3: np.ndarray
    coverage: np.ndarray
    iso_volume_m3: np.ndarray
    iso_coverage: np.ndarray


def occupied_volume(
    center: np.ndarray,
    covariance: np.ndarray,
    chi2: np.ndarray,
    last_observed: np.ndarray,
    truth: np.ndarray,
    frames: list[int],
    fps: float,
    c_mm: float = 0.0,
    k_mm_s: float = ISO_K_MM_S,
    voxel_mm: float = VOXEL_MM,
    iso: bool = True,
) -> OccupiedVolume:
    """The forecast's and ISO 13855's occupied volume of one window, at each horizon of ``frames``.

    Args:
        center: ``(T, J, 3)`` mm, the ellipsoids' centres; covariance: ``(T, J, 3, 3)`` mm^2, unscaled.
        chi2: ``(T,)`` the squared Mahalanobis radius of each frame's sets (``factor * chi2_3(p)``).
        last_observed: ``(J, 3)`` mm, the joints at the forecast's start; truth: ``(T, J, 3)`` mm.
        frames: future-frame indices ``k`` of the reported horizons (``(k + 1) / fps`` s ahead).
        c_mm: ISO 13855's intrusion distance ``C``; k_mm_s: its approach speed ``K``.
        iso: also the ISO 13855 baseline (else its fields are NaN; it does not depend on the level).
    """
    prec = np.linalg.inv(covariance) / np.asarray(chi2)[:, None, None, None]  # (T, J, 3, 3): inside <= 1
    half = np.sqrt(np.einsum("tjii->tji", covariance) * np.asarray(chi2)[:, None, None])  # (T, J, 3) bbox
    first = max(frames)
    lo = (center[: first + 1] - half[: first + 1]).reshape(-1, 3).min(0)
    hi = (center[: first + 1] + half[: first + 1]).reshape(-1, 3).max(0)
    shape = np.ceil((hi - lo) / voxel_mm).astype(int) + 1
    earliest = np.full(shape, np.iinfo(np.int32).max, np.int32)  # the first frame whose sets hold a voxel
    for t in range(first + 1):
        for j in range(center.shape[1]):
            a = np.floor((center[t, j] - half[t, j] - lo) / voxel_mm).astype(int)
            b = np.ceil((center[t, j] + half[t, j] - lo) / voxel_mm).astype(int) + 1
            x, y, z = (lo[i] + voxel_mm * np.arange(a[i], b[i]) - center[t, j, i] for i in range(3))  # mm
            view = earliest[a[0] : b[0], a[1] : b[1], a[2] : b[2]]
            # frames run forward: a voxel keeps the first frame that holds it
            view[(_quadratic(prec[t, j], x, y, z) <= 1.0) & (view > t)] = t
    voxel_m3 = voxel_mm**3 * M3_PER_MM3
    volume = np.array([(earliest <= k).sum() * voxel_m3 for k in frames])
    # exact coverage of the truth by the union of the ellipsoids of frames <= k
    e = truth[:, :, None, None, :] - center[None, None]  # (T_truth, J_truth, T, J, 3)
    d2 = (np.einsum("uvtjx,tjxy->uvtjy", e, prec) * e).sum(axis=-1)  # (T_truth, J_truth, T, J)
    coverage = []
    iso_volume, iso_coverage = [], []
    for k in frames:
        inside = (d2[: k + 1, :, : k + 1] <= 1.0).any(axis=(2, 3))  # (k + 1, J)
        coverage.append(inside.mean())
        if not iso:
            iso_coverage.append(np.nan)
            iso_volume.append(np.nan)
            continue
        radius = k_mm_s * (k + 1) / fps + c_mm
        dist = np.linalg.norm(truth[: k + 1, :, None] - last_observed[None, None], axis=-1).min(axis=2)
        iso_coverage.append((dist <= radius).mean())
        iso_volume.append(_balls_volume_m3(last_observed, radius, voxel_mm))
    return OccupiedVolume(volume, np.array(coverage), np.array(iso_volume), np.array(iso_coverage))


def _quadratic(p: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``(nx, ny, nz)`` values of ``d^T p d`` at the grid offsets ``d = (x_i, y_j, z_k)``, built from its six
    separable terms (``p`` ``(3, 3)`` symmetric; offsets 1-D, mm): no ``(nx, ny, nz, 3)`` stack."""
    xy = (p[0, 0] * x * x)[:, None] + (p[1, 1] * y * y)[None, :] + 2 * p[0, 1] * x[:, None] * y[None, :]
    xz = 2 * p[0, 2] * x[:, None] * z[None, :] + (p[2, 2] * z * z)[None, :]
    yz = 2 * p[1, 2] * y[:, None] * z[None, :]
    return xy[:, :, None] + xz[:, None, :] + yz[None, :, :]


def _balls_volume_m3(centres: np.ndarray, radius: float, voxel_mm: float) -> float:
    """Volume of the union of balls of ``radius`` mm around ``(J, 3)`` mm centres, on the voxel grid (coarser
    for large balls: 12 voxels a radius at most, a count within about 2 % of the closed form)."""
    voxel_mm = max(voxel_mm, radius / 12.0)
    lo, hi = centres.min(0) - radius, centres.max(0) + radius
    axes = [np.arange(lo[i], hi[i] + voxel_mm, voxel_mm) for i in range(3)]
    inside = np.zeros([len(a) for a in axes], bool)
    for c in centres:  # each ball fills only the grid block of its bounding box
        a = [np.searchsorted(axes[i], c[i] - radius, "left") for i in range(3)]
        b = [np.searchsorted(axes[i], c[i] + radius, "right") for i in range(3)]
        x, y, z = ((axes[i][a[i] : b[i]] - c[i]) ** 2 for i in range(3))
        block = inside[a[0] : b[0], a[1] : b[1], a[2] : b[2]]
        block |= x[:, None, None] + y[None, :, None] + z[None, None, :] <= radius**2
    return float(inside.sum() * voxel_mm**3 * M3_PER_MM3)


def volume_report(
    forecaster,
    tw,
    levels: tuple[float, ...] = (0.95, 0.99),
    calibration: Calibration | None = None,
    every: int = 16,
    c_mm: float = 0.0,
) -> dict:
    """The ``occupied_volume`` JSON block of ``detgn eval --volume``: per level and reported horizon, the
    mean over every ``every``-th window of :func:`occupied_volume` (forecast and ISO 13855), with the
    stored recalibration's factors where ``calibration`` is given (else the distribution's own levels).

    Args:
        forecaster: a :class:`~detgn.forecast.SamplingForecaster`; tw: its
            :class:`~detgn.data.windows.EvalWindows`.
    """
    hz = horizons(tw.output_frames, tw.fps)
    frames = [k for _, k in hz]
    pred_idx = list(tw.eval_joints.predicted)
    sums = {p: np.zeros((4, len(frames))) for p in levels}
    n = 0
    total = sum(len(range(0, c, every)) for c in tw.counts().values())
    bar = tqdm(total=total, unit="window", desc="occupied volume", leave=False)
    for action in tw.starts:
        win = tw.windows(action)[::every]
        if not len(win):
            continue
        observed, future = tw.split(win, forecaster.context_joints)
        dist = forecaster.predictive(observed, tw.output_frames, 0)
        ell = joint_boundaries(dist, 0.5)  # floored covariance, unscaled
        for i, p in enumerate(levels):
            factor = (calibration or Calibration()).factor(dist, p)
            chi2 = chi2_threshold(p, 3) * (np.ones(tw.output_frames) if factor is None else factor)
            for w in range(len(win)):
                v = occupied_volume(ell.center[w], ell.covariance[w], chi2, observed[w, -1, : len(pred_idx)],
                                    future[w][:, pred_idx], frames, tw.fps, c_mm, iso=i == 0)  # fmt: skip
                sums[p] += np.stack([v.volume_m3, v.coverage, v.iso_volume_m3, v.iso_coverage])
        n += len(win)
        bar.update(len(win))
    bar.close()
    names = ("volume_m3", "coverage", "iso13855_volume_m3", "iso13855_coverage")
    mean = {p: sums[p] / max(n, 1) for p in levels}
    for p in levels[1:]:  # the ISO baseline does not depend on the level: computed once
        mean[p][2:] = mean[levels[0]][2:]
    return {
        "windows": n,
        "every": every,
        "recalibrated": calibration is not None,
        "iso13855": {"K_mm_s": ISO_K_MM_S, "C_mm": c_mm, "T_s": "horizon", "around": "last observed joints"},
        "voxel_mm": VOXEL_MM,
        **{name: {str(p): [float(x) for x in mean[p][i]] for p in levels} for i, name in enumerate(names)},
    }


def format_volume(block: dict, horizons_ms: list[int]) -> str:
    """The console table of :func:`volume_report`'s block."""
    iso = block["iso13855"]
    lines = [
        f"occupied volume over the horizon (m^3, {block['windows']} windows, every {block['every']}th; "
        f"{'recalibrated' if block['recalibrated'] else 'own levels'}; ISO 13855: K {iso['K_mm_s']:g} mm/s, "
        f"C {iso['C_mm']:g} mm); horizons (ms) " + " ".join(f"{h:>7}" for h in horizons_ms)
    ]
    for key in ("volume_m3", "coverage", "iso13855_volume_m3", "iso13855_coverage"):
        for p, row in block[key].items():
            lines.append(f"{key:<20} p={p:<5} " + " ".join(f"{v:7.3g}" for v in row))
    return "\n".join(lines)
