"""``detgn demo``: the shipped pretrained ensemble on the shipped held-out CMU clip, with pictures.

Assets (``src/detgn/assets``; how the model was trained: docs/TRAINING.md, "How the shipped models
were made"):

- ``models/cmu-demo-10-25.safetensors``: a DE-TGN ensemble with covariance heads (3 members, ``cpu``
  preset, 10 -> 25 frames, the 25 predicted CMU joints) trained on the CMU training files except the
  last file of each action; its SHA-256 is in ``cmu-demo-10-25.safetensors.sha256`` and is checked
  before loading.
- ``models/cmu-demo-10-25.calibration.json``: its split-conformal recalibration (``detgn calibrate``)
  fitted on the held-out files of the other six actions (not on the demo clip).
- ``cmu/val/walking/walking_5.txt.gz``: the demo clip, a CMU walking recording held out from
  training (used for early stopping only).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from detgn.model import shipped
from detgn.model.shipped import assets
from detgn.uncertainty.calibration import Calibration

if TYPE_CHECKING:
    from detgn.viz.render import VizResult  # matplotlib and torch load when the demo runs

MODEL_NAME = "cmu-demo-10-25"
CLIP = ("cmu", "val", "walking", "walking_5.txt.gz")
DEFAULT_OUT = Path("detgn-demo")
"""Where the demo writes when no folder is given (relative to the working directory)."""


def shipped_model_path() -> Path:
    """The shipped demo weights, after the checksum check."""
    return shipped.shipped_model_path(MODEL_NAME)


def shipped_calibration() -> Calibration:
    """The shipped demo model's stored recalibration (its ``calibration.json``)."""
    return shipped.shipped_calibration(MODEL_NAME)


def demo_clip_path() -> Path:
    """The shipped held-out CMU clip."""
    return assets().joinpath(*CLIP)


def _row(label: str, values: Sequence[float], fmt: str = "7.1f") -> str:
    return f"{label:<28}" + " ".join(f"{v:{fmt}}" for v in values)


def summary(res: VizResult) -> str:
    """The demo's printed tables: MPJPE (model, members, baselines) and coverage per horizon."""
    m, u = res.model, res.model.uncertainty
    if u is None:
        raise ValueError("the demo's result has no uncertainty report (score_windows reports it)")
    joints = str(len(res.scene.predicted))
    hz = m.horizons_ms
    lines = [
        f"MPJPE (mm) at the horizon frame, {joints} predicted joints, {sum(m.windows.values())} windows",
        _row("horizon (ms)", hz, "7.0f"),
    ]
    for name, r in res.baselines.items():
        lines.append(_row(name, r.mpjpe_mm[joints]["average"]))
    for k, member in enumerate(m.members or []):
        lines.append(_row(f"DE-TGN member {k}", member[joints]["average"]))
    lines.append(_row("DE-TGN (ensemble mean)", m.mpjpe_mm[joints]["average"]))
    zv = np.array(res.baselines["zero-velocity"].mpjpe_mm[joints]["average"])
    gain = 100.0 * (1.0 - np.array(m.mpjpe_mm[joints]["average"]) / zv)
    lines.append(_row("  change vs zero-velocity (%)", list(-gain), "+7.0f"))
    members = len(m.members or []) or 1
    source = (
        f"predictive covariance of the {members} members' "
        f"{'Student-t distributions' if u.student_t_dof else 'Gaussians'} (covariance heads)"
        if u.predictive == "heads"
        else f"{m.uncertainty_samples} x {members} MC-dropout samples"
    )
    lines += [
        "",
        f"Coverage: fraction of true joint positions inside the level-p ellipsoid of the {source} "
        f"(calibrated: = p; recalibration {u.recalibration})",
        _row("horizon (ms)", hz, "7.0f"),
    ]
    for p in u.levels:
        lines.append(_row(f"p = {p:<5} raw", u.model.coverage[p], "7.3f"))
        lines.append(_row(f"p = {p:<5} recalibrated", u.model.coverage_recalibrated[p], "7.3f"))
    return "\n".join(lines)


def calibration_note(forecaster, tw, horizons_ms: list[int]) -> str:
    """Why the clip's recalibrated coverage is off, in one line, and the streaming Predictor's online
    calibration over the same clip (started from the stored factors) beside it."""
    from detgn.uncertainty.online import online_margin, online_step
    from detgn.uncertainty.replay import online_report

    stored = shipped_calibration()
    online = online_report(forecaster, tw, online_step(None, stored), stored, margin=online_margin(stored))
    cov = online["coverage"]["0.95"]
    return (
        "\nWhy the recalibrated rows miss p: the stored factors were fitted on held-out blocks of other "
        "CMU recordings, and one clip of one person is a shift from them.\n"
        + _row("p = 0.95  online (Predictor)", cov, "7.3f")
        + f"\n  (the streaming Predictor's online update, from the stored factors, over this one "
        f"{tw.counts()['walking'] + tw.input_frames + tw.output_frames - 1}-frame clip; long-run "
        f"coverage = p: docs/UNCERTAINTY.md)"
    )


def run_demo(
    out: Path | None = None,
    samples: int | None = None,
    window: int = 60,
    gif: bool = True,
    seed: int = 0,
    max_windows: int = 512,
    device: str = "auto",
) -> VizResult:
    """Forecast the shipped clip with the shipped model, print the tables, write the pictures and list
    them.

    The pictures draw the ellipsoids and tubes recalibrated by the shipped recalibration (fitted on other
    actions), the one whose coverage is printed; the boundary row and a printed line say so, with its
    coverage on the clip's windows.

    Args:
        out: output folder (default: :data:`DEFAULT_OUT`, ``./detgn-demo``).
        samples: MC-dropout samples per member (None: the model's default,
            :meth:`detgn.model.ensemble.EnsembleForecaster.mc_samples`).
        window: which of the clip's windows the grid and GIF show.
        gif: also write the animation.
        seed: torch seed of the MC-dropout masks and the trajectory draws.
        max_windows: at most this many of the clip's 131 windows (evenly spaced) behind the numbers.
        device: where the network runs (:func:`detgn.config.resolve_device`).
    Returns:
        the :class:`detgn.viz.render.VizResult`.
    """
    import torch

    from detgn.data.cmu import load_cmu_file
    from detgn.data.windows import motion_windows
    from detgn.evaluate import score_windows
    from detgn.model.ensemble import EnsembleForecaster
    from detgn.skeleton import CMU_EVAL
    from detgn.viz.render import VizOptions, drawn_scene, render

    torch.manual_seed(seed)
    out = Path(out) if out is not None else DEFAULT_OUT
    forecaster = EnsembleForecaster.from_path(shipped_model_path(), device=device)
    forecaster.name = f"de-tgn {MODEL_NAME} (shipped)"
    cfg = forecaster.model.cfg
    clip = load_cmu_file(demo_clip_path(), use_cache=False)
    tw = motion_windows(clip, CMU_EVAL, cfg.input_frames, cfg.output_frames, "walking")
    name = Path(CLIP[-1]).name.split(".")[0]
    print(
        f"model: {MODEL_NAME}, {cfg.members} members, {cfg.input_frames} -> {cfg.output_frames} frames; "
        f"clip: CMU {name} (held out from training), {clip.num_frames} frames at {clip.fps:g} fps"
    )
    options = VizOptions(samples=samples, gif=gif, max_windows=max_windows)
    title = f"CMU {name} (held out from training), window {window}"
    # the drawn window first: a seeded run draws its samples in the order it always has
    scene = drawn_scene(forecaster, tw, "walking", window, options, title)
    stored = shipped_calibration()
    scored = score_windows(forecaster, tw, forecaster.mc_samples(samples), stored, max_windows)
    res = render(scene, scored, tw, "walking", window, out, options, stored)
    print(summary(res))
    print(calibration_note(forecaster, tw, scored.model.horizons_ms))
    print(f"\ndrawn: {res.drawn.label}")
    print(f"pictures and JSON in {out}/:\n{res.listing()}")
    return res
