"""What more members would buy: the error of every sub-ensemble of a trained ensemble, by size.

Scores the mean forecast of each non-empty subset of the model's members (:func:`detgn.evaluate.evaluate`,
the same windows for all), averages the subsets of each size ``M`` and fits ``e(M) = a + b / M`` per
horizon by least squares (the error of an average of ``M`` independent, equally good members: a floor
``a`` that more members cannot lower, plus a part that falls as ``1/M``). An extrapolation beyond the
largest ``M`` measured, not a measurement. Usage::

    python experiments/ensemble_size.py h36m-10-25 --dataset h36m --root "$DETGN_DATA/h36m" --subjects S11 \\
        --protocol mao256 --json docs/results/backbones/h36m-cosine72/ensemble-size-mao256.json

Prints one row per ``M`` (MPJPE in mm at the standard horizons, the full skeleton's average over
actions) and the fit at ``M`` = 5, 10 and the floor; writes them as JSON.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
from pathlib import Path

import numpy as np

from detgn.data.datasets import WindowSpec, test_windows
from detgn.evaluate import evaluate, horizons
from detgn.fileio import write_json
from detgn.forecast import make_forecaster


class MemberForecasts:
    """A forecaster's ``forecast_members``, run once per batch of observations and reused by every subset
    (each :func:`evaluate` call sees the same windows in the same batches)."""

    def __init__(self, base) -> None:
        self.base, self._memo = base, {}

    def __call__(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        """``(M, B, T, J, 3)`` mm, all members."""
        key = (observed.shape, output_frames, hashlib.sha1(observed.tobytes()).digest())
        if key not in self._memo:
            self._memo[key] = np.asarray(self.base.forecast_members(observed, output_frames))
        return self._memo[key]


class MemberSubset:
    """Members ``idx`` of a sampling forecaster as an ensemble of their own (point forecasts only: no
    predictive distribution, so :func:`evaluate` scores the mean and the members)."""

    heads = False
    draws = 0

    def __init__(self, base, forecasts: MemberForecasts, idx: tuple[int, ...]) -> None:
        self.forecasts, self.idx = forecasts, list(idx)
        self.name = f"{base.name} members {'+'.join(map(str, idx))}"
        self.context_joints, self.info = base.context_joints, base.info

    @property
    def members(self) -> int:
        return len(self.idx)

    def mc_samples(self, requested: int | None) -> int:
        return 0

    def forecast_members(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        """``(M, B, T, J, 3)`` mm: the chosen members' point forecasts."""
        return self.forecasts(observed, output_frames)[self.idx]

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        return self.forecast_members(observed, output_frames).mean(axis=0)

    def predictive(self, observed: np.ndarray, output_frames: int, samples: int):
        raise NotImplementedError("point forecasts only")

    def sample(self, observed: np.ndarray, output_frames: int, samples: int) -> np.ndarray:
        raise NotImplementedError("point forecasts only")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("model", help="a shipped model name or a run folder / .safetensors ensemble")
    parser.add_argument("--dataset", default="h36m")
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--subjects", nargs="+", required=True)
    parser.add_argument("--protocol", default="mao256")
    parser.add_argument("--actions", nargs="*", default=None)
    parser.add_argument("--input-frames", type=int, default=10)
    parser.add_argument("--output-frames", type=int, default=25)
    parser.add_argument("--json", type=Path, required=True)
    args = parser.parse_args()
    base = make_forecaster(args.model, device="cpu")
    n = base.members
    if n < 2:
        raise SystemExit(f"{args.model}: {n} member; sub-ensembles need at least 2")
    actions = tuple(args.actions) if args.actions else None
    spec = WindowSpec(args.protocol, args.input_frames, args.output_frames, actions)
    tw = test_windows(args.dataset, args.root, tuple(args.subjects), spec)
    forecasts = MemberForecasts(base)
    subsets: dict[str, dict] = {}
    by_size: dict[int, list[np.ndarray]] = {}
    joints = ""
    for size in range(1, n + 1):
        for idx in itertools.combinations(range(n), size):
            table = evaluate(MemberSubset(base, forecasts, idx), tw).mpjpe_mm
            joints = max(table, key=int)  # the full skeleton (32 for Human3.6M, 38 for CMU)
            row = np.array(table[joints]["average"])
            subsets["+".join(map(str, idx))] = {j: table[j]["average"] for j in table}
            by_size.setdefault(size, []).append(row)
    sizes = np.array(sorted(by_size), float)
    mean = np.array([np.mean(by_size[int(m)], axis=0) for m in sizes])  # (sizes, horizons)
    design = np.stack([np.ones_like(sizes), 1.0 / sizes], axis=1)
    (floor, slope), *_ = np.linalg.lstsq(design, mean, rcond=None)
    fit = {str(m): (floor + slope / m).tolist() for m in (5, 10)} | {"floor": floor.tolist()}
    ms = [h for h, _ in horizons(args.output_frames, tw.fps)]
    where = f"{args.dataset} {' '.join(args.subjects)} {args.protocol}"
    print(f"{args.model}, {where}, {joints} joints, MPJPE (mm) at", " / ".join(map(str, ms)), "ms")
    for m, row in zip(sizes, mean, strict=True):
        print(f"M = {int(m)} (mean of {len(by_size[int(m)])}): " + " ".join(f"{v:.2f}" for v in row))
    for key, row in fit.items():
        print(f"fit a + b/M, M = {key}: " + " ".join(f"{v:.2f}" for v in row))
    write_json(args.json, {
        "model": args.model, "dataset": args.dataset, "subjects": args.subjects, "protocol": args.protocol,
        "horizons_ms": ms, "joints": joints, "metric": "mpjpe_at_frame",
        "mean_by_size": {str(int(m)): row.tolist() for m, row in zip(sizes, mean, strict=True)},
        "fit_a_plus_b_over_m": fit, "subsets": subsets,
    })  # fmt: skip


if __name__ == "__main__":
    main()
