"""The forecaster interfaces, and the two classical baselines.

- :class:`Forecaster`: point forecasts (the baselines).
- :class:`SamplingForecaster`: a point forecaster with members and a predictive distribution (the
  ensemble, :class:`detgn.model.ensemble.EnsembleForecaster`). The evaluation, the uncertainty report and
  the pictures need one; they check ``isinstance(f, SamplingForecaster)`` and read its members directly.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from detgn.uncertainty.boundaries import Predictive


@runtime_checkable
class Forecaster(Protocol):
    """Anything that forecasts future poses from observed ones.

    Implementations receive only the joints they predict (e.g. the 22 moving Human3.6M joints, in
    the evaluation skeleton's order); the evaluation assembles the full skeleton afterwards.
    """

    name: str

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        """Point forecast (for stochastic models, the mean over samples; never best-of-N).

        Args:
            observed: ``(B, N, J, 3)`` observed poses, oldest first, in mm.
            output_frames: ``T``, the number of future frames.
        Returns:
            ``(B, T, J, 3)`` forecast poses in mm, frame ``0`` being the first future frame.
        """
        ...


@runtime_checkable
class SamplingForecaster(Forecaster, Protocol):
    """A forecaster of ``M`` members whose predictive distribution gives trajectory samples.

    Shapes as in :meth:`Forecaster.forecast`, mm: ``observed`` ``(B, N, J + J_context, 3)`` (the
    :attr:`context_joints` after the ``J`` forecast joints), every output ``(..., B, T, J, 3)``.
    The evaluation scores the mean of :meth:`forecast_members` as the point forecast, which
    :meth:`forecast` should return.
    """

    @property
    def members(self) -> int:
        """``M``, the members of :meth:`forecast_members` (each is scored on its own)."""
        ...

    @property
    def context_joints(self) -> int:
        """Joints of the context groups (partner, robot) observed after the forecast joints (0: none)."""
        ...

    @property
    def frames(self) -> tuple[int, int]:
        """``(N, T)``: the observed and forecast frames it was trained on (``detgn eval``'s default)."""
        ...

    @property
    def heads(self) -> bool:
        """Whether :meth:`predictive` has a spread with ``samples = 0`` (covariance heads); False: it needs
        ``samples >= 1`` MC-dropout passes."""
        ...

    @property
    def draws(self) -> int:
        """Trajectories drawn per member (and MC-dropout pass) from covariance heads (reported with a
        ``"heads"`` predictive)."""
        ...

    @property
    def info(self) -> dict:
        """What the model was trained on (e.g. ``joints``, ``fps``, ``groups``: the node-group task);
        ``{}`` when unknown."""
        ...

    def mc_samples(self, requested: int | None) -> int:
        """MC-dropout passes per member for ``requested`` (None: this forecaster's default)."""
        ...

    def forecast_members(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        """``(M, B, T, J, 3)`` the point forecast of each member, mm."""
        ...

    def predictive(self, observed: np.ndarray, output_frames: int, samples: int) -> Predictive:
        """The predictive distribution (batch ``(B, T, J)``, mm) with ``samples`` MC-dropout passes per
        member; its ``K`` trajectory samples member major (member ``m``'s: ``[m K / M, (m + 1) K / M)``)."""
        ...

    def sample(self, observed: np.ndarray, output_frames: int, samples: int) -> np.ndarray:
        """``(K, B, T, J, 3)`` trajectory samples of :meth:`predictive`, mm."""
        ...


class ZeroVelocity:
    """Repeats the last observed pose: the baseline every forecaster must beat at short horizons."""

    name = "zero-velocity"

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        last = observed[:, -1:]  # (B, 1, J, 3)
        return np.repeat(last, output_frames, axis=1)


class ConstantVelocity:
    """Extrapolates the last observed velocity: ``x_{N-1} + (t + 1) (x_{N-1} - x_{N-2})``."""

    name = "constant-velocity"

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        if observed.shape[1] < 2:
            raise ValueError("constant velocity needs at least 2 observed frames")
        last = observed[:, -1:]  # (B, 1, J, 3)
        velocity = last - observed[:, -2:-1]  # per frame
        steps = np.arange(1, output_frames + 1, dtype=observed.dtype)[None, :, None, None]
        return last + steps * velocity


BASELINES: dict[str, type] = {ZeroVelocity.name: ZeroVelocity, ConstantVelocity.name: ConstantVelocity}


def make_forecaster(name: str, draws: int | None = None, device: str = "auto") -> Forecaster:
    """A forecaster by name: ``zero-velocity``, ``constant-velocity``, a shipped model
    (:func:`detgn.model.shipped.shipped_names`), or the path of a trained run folder / ``.safetensors``
    ensemble (``draws``: its trajectories per member with covariance heads; None: the default;
    ``device``: where its network runs, :func:`detgn.config.resolve_device`; the baselines run in numpy)."""
    from detgn.model.shipped import shipped_names

    if name in BASELINES:
        return BASELINES[name]()
    if Path(name).exists() or name in shipped_names():
        from detgn.model.ensemble import DEFAULT_DRAWS, EnsembleForecaster  # torch: trained models only

        return EnsembleForecaster.from_path(
            name, device=device, draws=DEFAULT_DRAWS if draws is None else draws
        )
    raise ValueError(
        f"unknown model {name!r}: not a baseline ({', '.join(BASELINES)}), a shipped model "
        f"({', '.join(shipped_names())}) nor an existing run path"
    )
