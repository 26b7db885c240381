"""Ways to lift the per-recording coverage of short recordings, replayed on one part's recordings.

Each variant changes only the sets the online update scores (``detgn.uncertainty.replay.replay``, step
``--step``): ``feed-forward`` adds to every longer horizon's log factor ``c`` times the shortest scored
horizon's deviation from its slow average (the only feedback that arrives within a 2-3 s recording);
``speed`` scales the covariance by ``(v / v_ref) ** b_k``, ``v`` the observed mean joint speed over the
last 3 frames, ``b_k`` the slope of log mean d^2 on log v fitted on ``--fit``; ``shrink`` mixes the
covariance with the ball's ``w sigma_k^2 I``; ``pool`` mixes each joint's covariance with ``w v I``, ``v`` the
window's own variance averaged over its joints and axes (every joint of a window gets the same scale, as in
the ball, but the scale still follows the window). Prints long-run coverage, the per-recording 10th percentile
and the model-to-ball radius ratio at p = 0.95. ``--offline`` prints instead what no online step can beat:
per-recording 10th percentiles of fixed sets whose per-horizon threshold is fitted on ``--fit`` at 0.95,
for the heads, the ball, and the heads scaled by ``realised``: an average of the realised 80 ms errors'
log d^2 (the truth that arrives first), slope per horizon fitted on ``--fit``::

    python experiments/recording_coverage_probes.py handover-giver-receiver-10-25 \\
        --root "$DETGN_DATA/handover" --fit val --part test
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from detgn.data.datasets import WindowSpec, task_for_model, test_windows
from detgn.forecast import make_forecaster
from detgn.model.shipped import model_calibration
from detgn.uncertainty import replay as rp
from detgn.uncertainty.ellipsoid import ellipsoid_mahalanobis_sq
from detgn.uncertainty.online import OnlineCalibration

N_IN, T = 10, 25


def recordings(model: str, dataset: str, root: Path, part: str):
    forecaster = make_forecaster(model, 1, "cpu")
    spec = WindowSpec("all", N_IN, T, task=task_for_model(forecaster.info))
    tw = test_windows(dataset, root, (part,), spec)
    return list(rp.prepare(forecaster, tw, keep_samples=False)), tw.fps, model_calibration(model, [part], T)


def with_sets(rec, eig: np.ndarray, cov: np.ndarray):
    sets = SimpleNamespace(
        center=rec.sets.center, rotation=rec.sets.rotation, eigenvalues=eig, covariance=cov
    )
    return replace(rec, sets=sets)


def toward_isotropic(rec, w: float, var: np.ndarray):
    """``rec`` with every set mixed with the isotropic ``var`` (broadcast to ``(W, T, J, 1)``): ``(1 - w) S
    + w var I``; isotropic, so the sets' axes stay theirs."""
    return with_sets(
        rec,
        (1 - w) * rec.sets.eigenvalues + w * var,
        (1 - w) * rec.sets.covariance + w * var[..., None] * np.eye(3),
    )


def speed(rec, fps: float, last: int = 3) -> np.ndarray:
    """``(W,)`` mean joint speed over each window's last ``last`` observed frames, mm/s."""
    x = np.stack([rec.truth[s + N_IN - 1 - last : s + N_IN] for s in rec.starts])
    return np.nanmean(np.linalg.norm(np.diff(x, axis=1), axis=-1), axis=(1, 2)) * fps


def speed_slopes(recs, fps: float) -> tuple[float, np.ndarray]:
    """The median speed (mm/s) and ``(T,)`` slopes of log mean d^2 on log speed."""
    v = np.concatenate([speed(r, fps) for r in recs])
    d2 = [np.log(scores(r)[0].mean(-1)) for r in recs]
    ref = float(np.median(v))
    lv, ld = np.log(np.maximum(v, 1.0) / ref), np.concatenate(d2)
    return ref, np.array([np.polyfit(lv, ld[:, k], 1)[0] for k in range(T)])


def scores(rec) -> tuple[np.ndarray, np.ndarray]:
    """``(W, T, J)`` squared Mahalanobis distances of the truth under the sets, and squared errors (mm^2)."""
    future = np.stack([rec.truth[s + N_IN : s + N_IN + T] for s in rec.starts])  # (W, T, J, 3)
    e = future - rec.sets.center
    return ellipsoid_mahalanobis_sq(rec.sets, future), (e * e).sum(-1)


def realised(d2s: list[np.ndarray], rho: float = 0.1, k: int = 1) -> list[np.ndarray]:
    """``(W,)`` per window: the running average (rate ``rho``) of log mean-over-joints d^2 at horizon frame
    ``k + 1``, over the forecasts whose truth has arrived when the window is issued; one stream, the
    recordings in order."""
    out, m = [], None
    for d2 in d2s:
        s = np.log(d2[:, k].mean(-1))
        m = s[: k + 1].mean() if m is None else m
        u = np.empty(len(s))
        for w in range(len(s)):
            if w > k:
                m += rho * (s[w - k - 1] - m)
            u[w] = m
        out.append(u)
    return out


def offline(fit: list, recs: list, level: float = 0.95) -> None:
    """Fixed sets, each horizon's threshold fitted on ``fit`` at ``level``; per-recording p10 on ``recs``."""
    fit_s, rec_s = [scores(r) for r in fit], [scores(r) for r in recs]
    u_fit, u_rec = realised([d for d, _ in fit_s]), realised([d for d, _ in rec_s])
    ref = np.concatenate(u_fit).mean()
    log_d2 = np.log(np.concatenate([d.mean(-1) for d, _ in fit_s]))  # (W, T)
    b = np.polyfit(np.concatenate(u_fit) - ref, log_d2, 1)[0]  # (T,)

    def scaled(d2: np.ndarray, u: np.ndarray) -> np.ndarray:
        return d2 / np.exp(b[None, :] * (u - ref)[:, None])[..., None]

    variants = {
        "heads": ([d for d, _ in fit_s], [d for d, _ in rec_s]),
        "ball": ([e for _, e in fit_s], [e for _, e in rec_s]),
        "realised": ([scaled(d, u) for (d, _), u in zip(fit_s, u_fit, strict=True)],
                     [scaled(d, u) for (d, _), u in zip(rec_s, u_rec, strict=True)]),
    }  # fmt: skip
    for name, (f, r) in variants.items():
        q = np.quantile(np.concatenate(f).transpose(1, 0, 2).reshape(T, -1), level, axis=1)
        per_rec = np.array([(x <= q[None, :, None]).mean(axis=(0, 2)) for x in r])  # (R, T)
        cov = np.concatenate([(x <= q[None, :, None]).mean(axis=2) for x in r]).mean(0)
        p10 = np.percentile(per_rec, 10, axis=0)
        p10s = " ".join(f"{p10[k - 1]:.3f}" for k in (2, 4, 8, 10, 14, 18, 22, 25))  # 80 ... 1000 ms
        print(f"offline {name:<14} coverage {cov.min():.3f}-{cov.max():.3f}  p10 {p10s}", flush=True)


def feed_forward(c: float, rho: float = 0.05, short: int = 1) -> type[OnlineCalibration]:
    class FeedForward(OnlineCalibration):
        def reset(self) -> None:
            super().reset()
            self.slow = self.theta[:, short].copy()

        def issue(self, timestamp, center, eigvecs, eigvals) -> int:
            fid = super().issue(timestamp, center, eigvecs, eigvals)
            offset = np.zeros_like(self.theta)
            offset[:, short + 1 :] = c * (self.theta[:, short] - self.slow)[:, None]
            self._issued[fid % self.capacity] = self.theta + offset
            return fid

        def _update(self, s) -> None:
            super()._update(s)
            self.slow += rho * (self.theta[:, short] - self.slow)

    return FeedForward


def show(name: str, block: dict) -> None:
    cov, p10 = np.asarray(block["coverage"]["0.95"]), np.asarray(block["recording_coverage_p10"]["0.95"])
    ratio = np.asarray(block["radius_mm"]["0.95"]) / np.asarray(block["isotropic"]["radius_mm"]["0.95"])
    p10s = " ".join(f"{x:.3f}" for x in p10)
    span = f"{cov.min():.3f}-{cov.max():.3f}"
    print(f"{name:<22} coverage {span}  p10 {p10s}  ratio <= {ratio.max():.2f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("--dataset", default="handover")
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--fit", default="val", help="the part the speed slopes are fitted on")
    ap.add_argument("--part", default="val", help="the part replayed")
    ap.add_argument("--step", type=float, default=0.2)
    ap.add_argument("--offline", action="store_true", help="fixed sets fitted on --fit (see above)")
    a = ap.parse_args()
    fit, fps, _ = recordings(a.model, a.dataset, a.root, a.fit)
    same = a.part == a.fit
    recs, fps, stored = (fit, fps, None) if same else recordings(a.model, a.dataset, a.root, a.part)
    if a.offline:
        offline(fit, recs)
        return

    def run(name: str, recs_, cls: type[OnlineCalibration] = OnlineCalibration) -> None:
        rp.OnlineCalibration = cls
        try:
            show(name, rp.replay(recs_, N_IN, T, fps, a.step, stored))
        finally:
            rp.OnlineCalibration = OnlineCalibration

    run("as shipped", recs)
    for c in (1.0, 2.0):
        run(f"feed-forward c={c:g}", recs, feed_forward(c))
    ref, b = speed_slopes(fit, fps)
    for gain in (0.5, 1.0):
        scaled = []
        for r in recs:
            g = np.exp(gain * b[None, :] * np.log(np.maximum(speed(r, fps), 1.0) / ref)[:, None])  # (W, T)
            eig, cov = r.sets.eigenvalues * g[..., None, None], r.sets.covariance * g[..., None, None, None]
            scaled.append(with_sets(r, eig, cov))
        run(f"speed x{gain:g}", scaled)
    var = np.mean([r.sets.eigenvalues.mean(axis=(0, 2, 3)) for r in fit], axis=0)[None, :, None, None]
    for w in (0.25, 0.5):
        run(f"shrink w={w:g}", [toward_isotropic(r, w, var) for r in recs])
    for w in (0.5, 1.0):  # each window's own scale, (W, T, 1, 1)
        run(
            f"pool w={w:g}",
            [toward_isotropic(r, w, r.sets.eigenvalues.mean(axis=(2, 3), keepdims=True)) for r in recs],
        )


if __name__ == "__main__":
    main()
