"""What ``detgn viz`` draws from: its flags checked, and the windows of the data (or of one recording,
``--file``) a trained model is scored on, with the action whose window is drawn."""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Literal

from detgn import checks
from detgn.config import VizConfig
from detgn.data.datasets import WindowSpec, get_dataset, test_windows

if TYPE_CHECKING:
    from detgn.data.defaults import DataSelection
    from detgn.data.windows import EvalWindows
    from detgn.model.ensemble import EnsembleForecaster
    from detgn.viz.options import VizOptions


def check_viz_flags(cfg: VizConfig) -> DataSelection | None:
    """Refuse flags out of range or that do not apply (``ValueError`` naming the flag) before any model
    or data is read; returns the data selection (None with ``--file``)."""
    checks.at_least("--samples", cfg.draw.samples, 0)
    checks.at_least("--max-windows", cfg.draw.max_windows, 1)
    checks.at_least("--window", cfg.window, 0)
    if not 0 < cfg.draw.p < 1:
        raise ValueError(f"--p {cfg.draw.p}: a level in (0, 1)")
    checks.group_flags(cfg.data.dataset, cfg.task.flags())
    if cfg.file is None:
        return cfg.data.select("eval")
    unused = [f for f, v in (("--root", cfg.data.root), ("--subjects", cfg.data.subjects),
                             ("--protocol", cfg.data.protocol)) if v is not None]  # fmt: skip
    if unused:
        raise ValueError(f"--file {cfg.file}: one recording; {', '.join(unused)} do not apply")
    return None


def viz_windows(
    cfg: VizConfig, forecaster: EnsembleForecaster, data: DataSelection | None
) -> tuple[EvalWindows, str, str]:
    """``(windows, action, where)``: the windows (mm) of ``data`` (None: of ``--file``, every window at
    stride 1) at the model's N and T and task, the action whose window is drawn (the first of
    ``--actions``, else the first with windows, or the recording's) and a label of where they are from."""
    from detgn.data.windows import motion_windows

    dataset = get_dataset(cfg.data.dataset)
    n, t = forecaster.frames
    task = dataset.task(cfg.task.for_model(forecaster.info))
    if data is None:
        assert cfg.file is not None  # check_viz_flags returns None for --file alone
        rec = dataset.load_file(cfg.file)
        rec = rec.resampled(task.fps) if task.fps else rec
        target = rec.group(task.target).skeleton
        motion = rec.in_units("mm").stacked(task.target, task.context)
        action = cfg.data.actions[0] if cfg.data.actions else str(rec.meta.get("action", dataset.name))
        tw = motion_windows(motion, dataset.eval_joints(target), n, t, action,
                            context_joints=motion.skeleton.num_joints - target.num_joints,
                            input_groups=(task.target, *task.context))  # fmt: skip
        return tw, action, cfg.file.name
    spec = WindowSpec(data.protocol, n, t, cfg.data.actions or None, task)
    tw = test_windows(cfg.data.dataset, data.root, data.subjects, spec)
    counts = tw.counts()
    action = cfg.data.actions[0] if cfg.data.actions else next((a for a, k in counts.items() if k), "")
    if not counts.get(action):
        what = f"{action} windows" if action else "windows"
        raise ValueError(f"no {what} for {', '.join(data.subjects)} under {data.root} ({data.protocol})")
    return tw, action, f"{cfg.data.dataset} {'/'.join(data.subjects)}"


def draw_options(cfg: VizConfig) -> VizOptions:
    """``cfg.draw`` with the up axis filled in: ``--up``, else the dataset's vertical axis, else y."""
    axis = get_dataset(cfg.data.dataset).vertical_axis
    up: Literal["x", "y", "z"] = ("x", "y", "z")[axis] if axis is not None else "y"
    return replace(cfg.draw, up=cfg.draw.up or up)
