"""What detgn.viz.render.render draws; imports nothing heavy, so ``detgn viz --help`` is built
from it (detgn.config.VizConfig holds one)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class VizOptions:
    """What to draw."""

    p: float = 0.95
    """Level of the drawn ellipsoids and tubes."""
    horizons_ms: tuple[float, ...] = (80.0, 400.0, 720.0, 1000.0)
    """Columns of the grid (ms after the last observed frame; rounded to frames)."""
    samples: int | None = None
    """MC-dropout samples per member (default: 0 with covariance heads, the paper's 32 without)."""
    max_windows: int = 512
    """At most this many windows (evenly spaced) for the error and reliability plots."""
    gif: bool = True
    """Also write the animation (forecast.gif)."""
    rerun: bool = False
    """Also write a rerun recording forecast.rrd (extra: rerun)."""
    ros: bool = False
    """Also write a ROS 2 bag of MarkerArray, forecast_bag/ (extra: ros)."""
    draw_recalibrated: bool = True
    """Draw the recalibrated ellipsoids and tubes, by the rule of the printed recalibrated coverage (the
    stored calibration, else cross-fitted over two folds of the windows); else the model's own. The
    pictures say which and at what coverage; the numbers and the reliability plot show both either way."""
    elev: float = 12.0
    """Camera elevation of the 3D panels (degrees)."""
    azim: float = -60.0
    """Camera azimuth of the 3D panels (degrees)."""
    up: Literal["x", "y", "z", "-x", "-y", "-z"] | None = None
    """The data's axis drawn upwards (default: the dataset's vertical axis, e.g. z for handover; y when it
    has none; a camera frame with y down, as ICL's: -y)."""
