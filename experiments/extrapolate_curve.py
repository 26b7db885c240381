"""What a longer run would likely reach: fit the validation curve of a run's ``metrics.csv``.

Fits ``v(e) = a + b * e^(-c)`` (a power law in the epoch ``e``, the usual shape of these curves) to
the ensemble's validation MPJPE (mm) by least squares and prints the fitted values at a few later
epochs and the asymptote ``a``. An extrapolation, not a measurement: it assumes the learning-rate
schedule and everything else stay as they were. Usage::

    python experiments/extrapolate_curve.py runs/h36m-10-25/metrics.csv [--skip 2]
"""

from __future__ import annotations

import argparse
import csv

import numpy as np
from scipy.optimize import curve_fit


def power_law(e: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
    return a + b * np.power(e, -c)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("metrics")
    parser.add_argument("--skip", type=int, default=2, help="leave out the first epochs (warm-up)")
    args = parser.parse_args()
    with open(args.metrics) as f:
        rows = list(csv.DictReader(f))
    epoch = np.array([float(r["epoch"]) for r in rows])
    val = np.array([float(r["val_ensemble_mpjpe_mm"]) for r in rows])
    keep = epoch > args.skip
    # bounded: with a short, still-falling curve an unbounded fit drifts to a logarithm (c -> 0)
    bounds = ([0.0, 0.0, 0.1], [float(val.min()), np.inf, 3.0])
    p0 = (val.min() * 0.8, 20.0, 0.5)
    (a, b, c), _ = curve_fit(power_law, epoch[keep], val[keep], p0=p0, bounds=bounds, maxfev=20000)
    last = int(epoch.max())
    fitted = power_law(epoch[keep], a, b, c)
    rms = float(np.sqrt(np.mean((fitted - val[keep]) ** 2)))
    print(f"{args.metrics}: {len(rows)} epochs, last val {val[-1]:.2f} mm, best {val.min():.2f} mm")
    print(f"fit v(e) = {a:.2f} + {b:.2f} e^-{c:.3f} (rms residual {rms:.2f} mm on epochs > {args.skip})")
    for e in (last, 2 * last, 4 * last, 10 * last):
        print(f"  epoch {e:4d}: {power_law(e, a, b, c):.2f} mm")
    print(f"  asymptote: {a:.2f} mm (weakly determined by a short curve; the later epochs say more)")


if __name__ == "__main__":
    main()
