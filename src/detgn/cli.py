"""Command line: ``detgn eval``, ``train``, ``viz``, ... Parses arguments and calls the library.

Each verb is a config dataclass and a ``run_*`` function (VERBS). Configs share nested ones,
flattened into the verb's flags: detgn.config.DataConfig (``--dataset``, ``--root``, ``--subjects``,
``--protocol``, ``--actions``) and detgn.viz.options.VizOptions. The library (and torch) is
imported inside the ``run_*`` functions, so ``detgn --help`` and every verb's ``--help`` import neither.
Data settings left unset (``--root``, ``--subjects``, ``--protocol``) take the dataset's defaults
(detgn.data.defaults.resolve_data). The verbs that run the network take ``--device``
(detgn.config.DeviceOption).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import tyro

from detgn.config import (
    Backend,
    ConvertConfig,
    DataConfig,
    DeviceOption,
    Ros2Config,
    TaskOptions,
    TrainConfig,
)
from detgn.realtime.serve import ServeConfig, run_serve
from detgn.viz.options import VizOptions

if TYPE_CHECKING:
    from detgn.evaluate import EvalResult  # the library (numpy, torch) loads inside the run_* functions


@dataclass(frozen=True)
class EvalConfig(DeviceOption):
    """Evaluate a forecaster under one of the field's test protocols."""

    model: str = "zero-velocity"
    """Forecaster: a baseline (zero-velocity, constant-velocity), a trained run folder / .safetensors or a
    shipped model name (e.g. cmu-demo-10-25)."""
    data: Annotated[DataConfig, tyro.conf.OmitArgPrefixes] = DataConfig()
    """The windows to evaluate on."""
    input_frames: int = 10
    """N, observed frames at 25 fps."""
    output_frames: int = 25
    """T, forecast frames at 25 fps (25 = 1000 ms, 50 = 2000 ms)."""
    samples: int = 0
    """MC-dropout samples per member (paper: 32; covariance-heads models need none)."""
    draws: int = 16
    """Covariance-heads models: trajectories drawn per member (and MC-dropout pass) from its
    predictive distribution (Student-t or Gaussian),
    for the energy score, APD and tubes (the ellipsoids come from the covariance itself)."""
    uncertainty: bool = False
    """Also report coverage, recalibrated coverage, sharpness, NLL and energy score (paper-mode models
    need --samples)."""
    json: Path | None = None
    """Also write the results as JSON to this file (-: to stdout, every other message to stderr)."""
    target: str = ""
    """Node-group datasets: the forecast group (default: the model's, else the dataset's)."""
    context: tuple[str, ...] | None = None
    """Node-group datasets: context groups fed to the model (default: the model's, else none)."""
    fps: float | None = None
    """Node-group datasets: resample to this rate (default: the model's, else 25; 0: keep)."""
    split_seed: int | None = None
    """Node-group datasets: seed of the split (default: the model's, else 0)."""
    stride: int = 1
    """Node-group datasets: step between windows (1: every window, protocol all)."""
    online: bool = False
    """Also replay every recording of the subjects (or split parts) frame by frame, one stream per subject
    or part, through the online calibration of the streaming Predictor; JSON key online (model and
    isotropic ball, docs/UNCERTAINTY.md). --protocol still selects the offline windows."""
    online_step: float | None = None
    """--online: the update's step of the log factor per scored forecast (default: the step stored with the
    model's calibration, else detgn.config.ONLINE_STEP)."""
    volume: bool = False
    """Also report the human's occupied volume over the horizon at p = 0.95 and 0.99 (the union of the
    joints' ellipsoids, m^3) beside ISO 13855's separation distance K T + C (JSON key occupied_volume;
    docs/UNCERTAINTY.md)."""
    volume_every: int = 16
    """--volume: every k-th window of each action."""


@dataclass(frozen=True)
class AssembleConfig:
    """Assemble members trained as separate jobs (`detgn train --member k`) into one ensemble."""

    runs: tuple[Path, ...]
    """Run folders (or best.safetensors files, or shipped model names) of the members, in member order."""
    out: Path = Path("runs/assembled")
    """Folder for the assembled ensemble's best.safetensors."""
    overwrite: bool = False
    """Replace an ensemble already in --out (its best.safetensors; a calibration.json there is removed:
    it belongs to the weights replaced)."""


@dataclass(frozen=True)
class CalibrateConfig(DeviceOption):
    """Fit the split-conformal recalibration and the isotropic baseline on validation windows and
    store them with the model (run folder / calibration.json), for evaluation on other subjects."""

    model: Path
    """Trained run folder (or its .safetensors: calibration.json is written beside it); not a shipped
    model."""
    data: Annotated[DataConfig, tyro.conf.OmitArgPrefixes] = DataConfig()
    """Validation windows to fit on, never the test subject's (node-group datasets: the groups, fps and
    split seed are the run's)."""
    samples: int | None = None
    """MC-dropout samples per member (default: 0 with covariance heads, the paper's 32 without)."""
    draws: int = 16
    """Covariance-heads models: trajectories drawn per member (and MC-dropout pass) from its
    predictive distribution (Student-t or Gaussian),
    for the energy score, APD and tubes (the ellipsoids come from the covariance itself)."""
    online_step: float | None = None
    """Also store this step of the online calibration (chosen on validation data with
    experiments/online_step.py); the Predictor, serve and eval --online then use it by default."""


@dataclass(frozen=True)
class DemoConfig(DeviceOption):
    """Forecast a held-out CMU walking clip with the pretrained ensemble shipped with detgn (no dataset
    needed): MPJPE and coverage next to the baselines, and the pictures of ``detgn viz``."""

    out: Path = Path("detgn-demo")
    """Output folder (its files are listed when written)."""
    samples: int | None = None
    """MC-dropout samples per member (default: 0 with covariance heads, the paper's 32 without)."""
    window: int = 60
    """Which of the clip's windows the grid and the animation show."""
    gif: bool = True
    """Also write the animation (forecast.gif)."""
    seed: int = 0
    """Seed of the MC-dropout masks."""


@dataclass(frozen=True)
class VizConfig(DeviceOption):
    """Draw a trained ensemble's forecast of one window and its uncertainty (headless): forecast_grid.png,
    forecast.gif, error_vs_horizon.png, reliability.png, JSON, and optionally forecast.rrd / forecast_bag/.
    Node-group datasets draw the target group's forecast, and the model's context groups (partner, robot)
    as observed, in green."""

    model: Path
    """Trained run folder (or .safetensors, or a shipped model name); its calibration.json, if any,
    recalibrates the ellipsoids (else they are cross-fitted over two folds of the windows)."""
    data: Annotated[DataConfig, tyro.conf.OmitArgPrefixes] = DataConfig()
    """The windows: the numbers and plots are over those of --actions (default: every action), and the
    drawn window is one of the first of --actions (default: the first action with windows)."""
    task: Annotated[TaskOptions, tyro.conf.OmitArgPrefixes] = TaskOptions()
    """Node-group datasets: the groups, rate and split of the windows (default: the model's)."""
    window: int | None = None
    """Index of the drawn window among the windows of its action (default: the window whose forecast
    horizon moves most, by the mean path length of the predicted joints from the last observed frame to
    the last forecast frame; the first of equals)."""
    file: Path | None = None
    """A recording in the --dataset format instead (every window at stride 1; its action: the first of
    --actions, else the recording's); --root, --subjects and --protocol do not apply."""
    out: Path = Path("viz")
    """Output folder."""
    draw: Annotated[VizOptions, tyro.conf.OmitArgPrefixes] = VizOptions()
    """What to draw and write (detgn.viz.options.VizOptions)."""
    calibrated: bool = True
    """Use the run's calibration.json (if fitted on other subjects) for the numbers and the drawn ellipsoids
    and tubes (else: factors cross-fitted over two folds of the windows)."""
    seed: int = 0
    """Seed of the MC-dropout masks."""


def run_eval(cfg: EvalConfig) -> EvalResult:
    """Run ``detgn eval``: print the tables, write JSON, return the result."""
    from detgn.data.datasets import WindowSpec, task_for_model, test_windows
    from detgn.evaluate import evaluate
    from detgn.forecast import SamplingForecaster, make_forecaster
    from detgn.model.shipped import model_calibration

    _check_eval_flags(cfg)
    data = cfg.data.select("eval")
    forecaster = make_forecaster(cfg.model, cfg.draws, cfg.device)
    info = forecaster.info if isinstance(forecaster, SamplingForecaster) else None  # baselines: none
    task = task_for_model(info, cfg.target, cfg.context, cfg.fps, cfg.split_seed)
    spec = WindowSpec(data.protocol, cfg.input_frames, cfg.output_frames, cfg.data.actions or None, task,
                      cfg.stride, cfg.data.blocks)  # fmt: skip
    tw = test_windows(cfg.data.dataset, data.root, data.subjects, spec)
    if not tw.starts:
        missing = tw.missing
        raise SystemExit(f"no windows to evaluate under {data.root} for {data.subjects}; missing: {missing}")
    wanted = cfg.uncertainty or cfg.volume or cfg.online  # the stored calibration, read once for all three
    cal = model_calibration(cfg.model, data.subjects, cfg.output_frames) if wanted else None
    result = evaluate(forecaster, tw, samples=cfg.samples, uncertainty=cfg.uncertainty, calibration=cal)
    if cfg.volume:
        from detgn.uncertainty.volume import volume_report

        result.occupied_volume = volume_report(forecaster, tw, calibration=cal, every=cfg.volume_every)
    if cfg.online:
        result.online = run_online(cfg, forecaster, tw, data, spec, cal)
    print(result.format())
    _write_json(cfg.json, result.to_json())
    return result


def _check_eval_flags(cfg: EvalConfig) -> None:
    """``detgn eval``'s flags within their ranges, and --json writable (a one-line error otherwise)."""
    from detgn import checks

    for flag, value, low in (
        ("--input-frames", cfg.input_frames, 1), ("--output-frames", cfg.output_frames, 1),
        ("--samples", cfg.samples, 0), ("--draws", cfg.draws, 1), ("--stride", cfg.stride, 1),
    ):  # fmt: skip
        checks.at_least(flag, value, low)
    checks.group_flags(cfg.data.dataset, {"--target": cfg.target, "--context": cfg.context, "--fps": cfg.fps})
    checks.output_file("--json", cfg.json)


def _write_json(path: Path | None, result: dict) -> None:
    """``--json``: ``result`` into ``path`` (``-``: stdout), and a line saying where (not on stdout)."""
    from detgn.fileio import is_stdout, write_json

    if path is not None:
        write_json(path, result)
        if not is_stdout(path):
            print(f"wrote {path}")


def run_online(cfg: EvalConfig, forecaster, tw, data, spec, stored) -> dict:
    """``detgn eval --online``'s replay on every window of ``data``'s recordings (protocol all, stride 1),
    started from ``stored`` (the calibration usable on these subjects, or None); ``spec``: the offline
    windows' :class:`~detgn.data.datasets.WindowSpec`."""
    from detgn.data.datasets import test_windows
    from detgn.forecast import SamplingForecaster
    from detgn.model.shipped import resolve_model
    from detgn.uncertainty.calibration import Calibration, has_calibration
    from detgn.uncertainty.online import online_step
    from detgn.uncertainty.replay import online_report

    if not isinstance(forecaster, SamplingForecaster):
        raise SystemExit(f"detgn eval: error: --online: {cfg.model} has no predictive distribution")
    if tw.protocol != "all":  # every window of every recording, whatever --protocol and --stride say
        every = replace(spec, protocol="all", stride=1, blocks="all")
        tw = test_windows(cfg.data.dataset, data.root, data.subjects, every)
    # the step is a hyperparameter of the model, stored with its calibration even where that calibration
    # may not score these subjects
    calib_file = resolve_model(cfg.model)[1]
    step = online_step(cfg.online_step, Calibration.read(calib_file) if has_calibration(calib_file) else None)
    return online_report(forecaster, tw, step, stored, cfg.samples)


def run_demo(cfg: DemoConfig) -> Path:
    """Run ``detgn demo`` (detgn.demo.run_demo); returns the output folder."""
    from detgn.demo import run_demo as demo

    demo(cfg.out, samples=cfg.samples, window=cfg.window, gif=cfg.gif, seed=cfg.seed, device=cfg.device)
    return cfg.out


def run_viz(cfg: VizConfig) -> Path:
    """Run ``detgn viz``: evaluate on the windows of the data (or of ``--file``), draw one; returns the
    output folder."""
    from dataclasses import replace

    import torch

    from detgn import checks
    from detgn.data.datasets import WindowSpec, get_dataset, test_windows
    from detgn.data.windows import motion_windows
    from detgn.evaluate import score_windows
    from detgn.model.ensemble import EnsembleForecaster
    from detgn.model.shipped import model_calibration
    from detgn.viz.render import drawn_scene, moving_window, render

    checks.at_least("--samples", cfg.draw.samples, 0)
    checks.at_least("--max-windows", cfg.draw.max_windows, 1)
    checks.at_least("--window", cfg.window, 0)
    if not 0 < cfg.draw.p < 1:
        raise ValueError(f"--p {cfg.draw.p}: a level in (0, 1)")
    checks.group_flags(cfg.data.dataset, cfg.task.flags())
    dataset = get_dataset(cfg.data.dataset)
    if cfg.file is not None:
        unused = [f for f, v in (("--root", cfg.data.root), ("--subjects", cfg.data.subjects),
                                 ("--protocol", cfg.data.protocol)) if v is not None]  # fmt: skip
        if unused:
            raise ValueError(f"--file {cfg.file}: one recording; {', '.join(unused)} do not apply")
    else:
        data = cfg.data.select("eval")
    torch.manual_seed(cfg.seed)
    forecaster = EnsembleForecaster.from_path(cfg.model, device=cfg.device)
    n, t = forecaster.model.cfg.input_frames, forecaster.model.cfg.output_frames
    task = dataset.task(cfg.task.for_model(forecaster.info))
    if cfg.file is not None:
        rec = dataset.load_file(cfg.file)
        rec = rec.resampled(task.fps) if task.fps else rec
        target = rec.group(task.target).skeleton
        motion = rec.in_units("mm").stacked(task.target, task.context)
        action = cfg.data.actions[0] if cfg.data.actions else str(rec.meta.get("action", dataset.name))
        tw = motion_windows(motion, dataset.eval_joints(target), n, t, action,
                            context_joints=motion.skeleton.num_joints - target.num_joints,
                            input_groups=(task.target, *task.context))  # fmt: skip
        where = cfg.file.name
    else:
        spec = WindowSpec(data.protocol, n, t, cfg.data.actions or None, task)
        tw = test_windows(cfg.data.dataset, data.root, data.subjects, spec)
        where = f"{cfg.data.dataset} {'/'.join(data.subjects)}"
        counts = tw.counts()
        action = cfg.data.actions[0] if cfg.data.actions else next((a for a, k in counts.items() if k), "")
        if not counts.get(action):
            what = f"{action} windows" if action else "windows"
            raise ValueError(f"no {what} for {', '.join(data.subjects)} under {data.root} ({data.protocol})")
    window = moving_window(tw, action) if cfg.window is None else cfg.window
    axis = dataset.vertical_axis
    options = replace(cfg.draw, up=cfg.draw.up or ("xyz"[axis] if axis is not None else "y"))
    calibration = model_calibration(cfg.model, tw.subjects, t) if cfg.calibrated else None
    title = f"{Path(cfg.model).name}: {where} {action} ({tw.protocol}), window {window}"
    # the drawn window first: a seeded run draws its samples in the order it always has
    scene = drawn_scene(forecaster, tw, action, window, options, title)
    samples = forecaster.mc_samples(options.samples)
    scored = score_windows(forecaster, tw, samples, calibration, options.max_windows)
    res = render(scene, scored, tw, action, window, cfg.out, options, calibration)
    chosen = "the one that moves most over the horizon" if cfg.window is None else "--window"
    print(f"window: {action} {window} of {tw.counts()[action]} ({chosen})")
    print(f"drawn: {res.drawn.label}\n{res.listing()}")
    return cfg.out


def run_calibrate(cfg: CalibrateConfig) -> Path:
    """Fit and write ``calibration.json`` into the run folder (a shipped model is refused: its files
    are the package's)."""
    from detgn import checks
    from detgn.data.datasets import WindowSpec, task_for_model, test_windows
    from detgn.fileio import write_json
    from detgn.model.ensemble import EnsembleForecaster
    from detgn.model.shipped import calibration_target
    from detgn.uncertainty.report import fit_calibration

    checks.at_least("--samples", cfg.samples, 0)
    checks.at_least("--draws", cfg.draws, 1)
    path = calibration_target(cfg.model)
    data = cfg.data.select("val")
    forecaster = EnsembleForecaster.from_path(cfg.model, device=cfg.device, draws=cfg.draws)
    mc = forecaster.model.cfg
    spec = WindowSpec(data.protocol, mc.input_frames, mc.output_frames, cfg.data.actions or None,
                      task_for_model(forecaster.info), blocks=cfg.data.blocks)  # fmt: skip
    tw = test_windows(cfg.data.dataset, data.root, data.subjects, spec)
    if cfg.online_step is not None and not 0.0 < cfg.online_step <= 1.0:
        raise SystemExit(f"detgn calibrate: error: --online-step {cfg.online_step}: not in (0, 1]")
    fitted = fit_calibration(forecaster, tw, cfg.samples)
    if cfg.online_step is not None:
        fitted["online_step"] = cfg.online_step
    write_json(path, fitted)
    print(f"wrote {path}: conformal factors per horizon, p in {fitted['levels']}")
    return path


def run_assemble(cfg: AssembleConfig) -> Path:
    """Concatenate the members of several runs into ``cfg.out/best.safetensors``."""
    from detgn.model.io import assemble, save_ensemble
    from detgn.model.shipped import resolve_model
    from detgn.uncertainty.calibration import CALIBRATION_FILE

    path, calibration = cfg.out / "best.safetensors", cfg.out / CALIBRATION_FILE
    held = [p.name for p in (path, calibration) if p.exists()]
    if held and not cfg.overwrite:
        raise ValueError(f"--out {cfg.out}: holds {', '.join(held)}; --overwrite replaces it")
    model, info = assemble([resolve_model(p)[0] for p in cfg.runs], [str(p) for p in cfg.runs])
    calibration.unlink(missing_ok=True)  # fitted to the weights being replaced
    save_ensemble(model, path, info)
    print(f"wrote {path}: {model.cfg.members} members")
    return path


@dataclass(frozen=True)
class ExportConfig:
    """Export a trained ensemble's sampling graph as one ONNX graph (onnxruntime draws new samples on
    every run). Input ``observed_mm`` (B, N, C) mm, B a dynamic batch of windows; outputs ``mean_mm``
    (B, T, J, 3), ``center_mm`` (B, T, J, 3), ``covariance_mm2`` (B, T, J, 3, 3) and ``samples_mm``
    (B, K, T, J, 3) (docs/REALTIME.md, The ONNX graph)."""

    model: Path
    """Trained run folder (its best.safetensors), a .safetensors ensemble or a shipped model name."""
    onnx: Path = Path("model.onnx")
    """The .onnx file to write."""
    samples: int | None = None
    """S, MC-dropout samples per member, fixed in the graph (default: 0 with covariance heads, else 32)."""
    draws: int = 16
    """Covariance-heads models: trajectories drawn per member (and MC-dropout pass) from its
    predictive distribution (Student-t or Gaussian),
    for the energy score, APD and tubes (the ellipsoids come from the covariance itself)."""
    opset: int = 18
    """ONNX opset (>= 17)."""
    exporter: Literal["dynamo", "legacy"] = "legacy"
    """torch.onnx exporter: legacy (TorchScript tracing, fast to export) or dynamo (torch.export)."""


@dataclass(frozen=True)
class BenchConfig(DeviceOption):
    """Latency of the streaming predictor's step (forward pass + ellipsoids) per backend and (M, S)."""

    presets: tuple[str, ...] = ("paper", "cpu", "realtime")
    """Model presets to time (random weights: speed does not depend on them)."""
    runs: tuple[Path, ...] = ()
    """Also time these trained run folders (or shipped model names)."""
    backends: tuple[Backend, ...] = ("torch", "torch-bf16", "torch-compile", "torch-compile-bf16", "onnx")
    """Predictor backends."""
    ensembles: tuple[str, ...] = ("1x1", "3x1", "3x32")
    """(M members) x (S samples per member) cases."""
    heads: bool = False
    """Time the presets with covariance heads (their ellipsoids need no MC samples: try S = 0)."""
    draws: int = 8
    """Covariance heads: trajectories drawn per member and pass for the Forecast's samples."""
    steps: int = 500
    """Timed steps per case (after the window is full and the warm-up)."""
    warmup: int = 50
    """Untimed steps per case."""
    threads: int = 0
    """Network threads (0: library default)."""
    json: Path | None = Path("bench_predictor.json")
    """Write the rows and the machine to this file (-: to stdout, every other message to stderr)."""


def run_export(cfg: ExportConfig) -> Path:
    """Write the ONNX sampling graph of a trained ensemble."""
    from detgn import checks
    from detgn.export import export_onnx
    from detgn.model.io import load_ensemble
    from detgn.model.predictive import mc_samples
    from detgn.model.shipped import resolve_model

    checks.at_least("--samples", cfg.samples, 0)
    checks.at_least("--draws", cfg.draws, 1)
    checks.output_file("--onnx", cfg.onnx)
    model, info = load_ensemble(resolve_model(cfg.model)[0])
    mc = model.cfg
    samples = mc_samples(cfg.samples, mc.covariance_heads)
    export_onnx(model, cfg.onnx, samples, info, fps=float(info.get("fps", 25.0)), opset=cfg.opset,
                exporter=cfg.exporter, draws=cfg.draws)  # fmt: skip
    print(
        f"wrote {cfg.onnx}: {mc.members} members x {samples} MC samples"
        + (f" x {cfg.draws} draws" if mc.covariance_heads else "")
        + f", {mc.input_frames} -> {mc.output_frames} frames"
    )
    return cfg.onnx


def run_bench(cfg: BenchConfig) -> list[dict]:
    """Run ``detgn bench``: print the table, write JSON, return the rows."""
    from detgn.bench import benchmark, results
    from detgn.fileio import is_stdout, write_json

    ensembles = []
    for e in cfg.ensembles:
        m, _, s = e.partition("x")
        if not (m.isdigit() and s.isdigit()):
            raise SystemExit(f"--ensembles: {e!r} is not MxS (e.g. 3x32)")
        ensembles.append((int(m), int(s)))
    models = (*cfg.presets, *(str(r) for r in cfg.runs))
    rows = benchmark(models, cfg.backends, tuple(ensembles), steps=cfg.steps, warmup=cfg.warmup,
                     threads=cfg.threads, heads=cfg.heads, draws=cfg.draws, device=cfg.device)  # fmt: skip
    if cfg.json is not None:
        write_json(cfg.json, results(rows))
        if not is_stdout(cfg.json):
            print(f"wrote {cfg.json}")
    return rows


def run_ros2(cfg: Ros2Config) -> dict[str, int]:
    """Run ``detgn ros2`` (detgn.realtime.ros2.run); returns the counts by status."""
    from detgn.realtime.ros2 import run

    return run(cfg)


def run_train(cfg: TrainConfig) -> Path:
    """Run ``detgn train`` (detgn.train.train); returns the path of the run's best.safetensors."""
    from detgn.config import resolve_device
    from detgn.cpu import train_speed_warning
    from detgn.train import train

    warning = train_speed_warning(cfg.bf16, cfg.compile, resolve_device(cfg.device))
    if warning:
        print(f"detgn train: {warning}", file=sys.stderr)
    return train(cfg)


def run_convert(cfg: ConvertConfig) -> Path:
    """Run ``detgn convert`` (detgn.convert.convert); returns the written file."""
    from detgn import checks
    from detgn.convert import convert

    checks.output_file("--out", cfg.out)
    return convert(cfg)


@dataclass(frozen=True)
class DataCheckConfig:
    """Check a data folder: per dataset what is present and missing, and the files' sizes and SHA-256
    against the manifest shipped with detgn (docs/DATA.md). Exit code 1 when an expected file is
    missing, a checksum differs or a dataset asked for is absent."""

    command: tyro.conf.Positional[Literal["check"]]
    """What to do: check."""
    root: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="ROOT")]
    """The data folder (one subfolder per dataset, as DETGN_DATA names it) or one dataset's folder."""
    datasets: tuple[str, ...] = ()
    """Only these datasets (h36m, cmu, handover, icl, npz), each then required (default: every one
    found)."""
    json: bool = False
    """Print the report as JSON on stdout instead of lines."""


def run_data_check(cfg: DataCheckConfig) -> dict:
    """Run ``detgn data check``: print the report; ``SystemExit(1)`` when something required is missing
    or differs. Returns the JSON report."""
    from detgn.data.check import check_data, report_json
    from detgn.fileio import dumps_json

    reports = check_data(cfg.root, cfg.datasets)
    result = report_json(cfg.root, reports)
    if cfg.json:
        print(dumps_json(result))
    else:
        for r in reports:
            print(r.format())
        print("data check: ok" if result["ok"] else "data check: FAILED (see above; docs/DATA.md)")
    if not result["ok"]:
        raise SystemExit(1)
    return result


VERBS: dict[str, tuple[type, Callable[[Any], object]]] = {
    "eval": (EvalConfig, run_eval),
    "train": (TrainConfig, run_train),
    "assemble": (AssembleConfig, run_assemble),
    "convert": (ConvertConfig, run_convert),
    "calibrate": (CalibrateConfig, run_calibrate),
    "demo": (DemoConfig, run_demo),
    "export": (ExportConfig, run_export),
    "bench": (BenchConfig, run_bench),
    "serve": (ServeConfig, run_serve),
    "ros2": (Ros2Config, run_ros2),
    "viz": (VizConfig, run_viz),
    "data": (DataCheckConfig, run_data_check),
}
"""``detgn VERB``: the config whose fields are its flags, and the function that runs it (in the order of
``detgn --help``)."""

DESCRIPTION = "detgn --version: the installed version. --debug (anywhere): tracebacks for bad input."
"""The first lines of ``detgn --help``."""

USER_ERRORS = (ValueError, OSError)
"""What bad input raises (DataError and CheckpointError are ValueErrors; missing files are OSErrors):
the CLI prints its one-line message and exits 2, with the traceback only under --debug."""


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``detgn`` console script (``--debug`` anywhere: tracebacks for bad input;
    ``detgn --version``: the installed version)."""
    args = list(argv if argv is not None else sys.argv[1:])
    if args == ["--version"]:
        from detgn import __version__  # the package alone: no numpy, no torch

        print(f"detgn {__version__}")
        return
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    try:
        _dispatch(args)
    except BrokenPipeError:  # the reader left (`detgn ... | head`): end quietly, as SIGPIPE would
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        raise SystemExit(141) from None
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"\n{_verb(args)}: interrupted{_kept(args)}", file=sys.stderr)  # after a progress bar's line
        raise SystemExit(130) from None
    except USER_ERRORS as err:
        if debug:
            raise
        print(f"{_verb(args)}: error: {err}{_kept(args) if isinstance(err, OSError) else ''} (--debug shows "
              "the traceback)", file=sys.stderr)  # fmt: skip
        raise SystemExit(2) from None


def _verb(args: list[str]) -> str:
    return next((f"detgn {a}" for a in args if not a.startswith("-")), "detgn")


def _kept(args: list[str]) -> str:
    """What a stopped ``train`` leaves and how it goes on (every finished epoch is in its checkpoint)."""
    if "train" not in args:
        return ""
    return (
        "; every finished epoch is kept in --out's last.safetensors: the same command with --resume continues"
    )


_ROLE = re.compile(r":(?:py:)?[a-z]+:`(~?)([^`<]*?)\s*(?:<[^`>]*>)?`")
"""A Sphinx role, ``:attr:`x```, ``:func:`~a.b``` or ``:class:`text <target>```: group 2 is what is shown."""


def plain_help(text: str) -> str:
    """``text`` (a config docstring) without Sphinx markup, as ``--help`` shows it: a role gives its text
    (``:attr:`~a.b.c``` -> ``c``, ``:mod:`a.b``` -> ``a.b``), double backticks are dropped."""
    text = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    return text.replace("``", "")


@contextlib.contextmanager
def _plain_docstrings() -> Iterator[None]:
    """While tyro builds the parser, every docstring it reads (a field's help, a config's description)
    goes through :func:`plain_help`: the one place the help text loses its markup."""
    from tyro import _docstrings  # tyro reads docstrings only through these two functions

    field_doc, callable_doc = _docstrings.get_field_docstring, _docstrings.get_callable_description

    def field_help(*args: Any) -> str | None:
        doc = field_doc(*args)
        return None if doc is None else plain_help(doc)

    def description(*args: Any) -> str:
        return plain_help(callable_doc(*args))

    _docstrings.get_field_docstring, _docstrings.get_callable_description = field_help, description
    try:
        yield
    finally:
        _docstrings.get_field_docstring, _docstrings.get_callable_description = field_doc, callable_doc


def _dispatch(args: list[str]) -> None:
    from detgn.fileio import json_to_stdout

    ros_args: tuple[str, ...] = ()
    if "--ros-args" in args:  # ROS 2's own arguments (a launch file adds them): for rclpy, not tyro
        i = args.index("--ros-args")
        args, ros_args = args[:i], tuple(args[i:])
        if _verb(args) != "detgn ros2":
            raise SystemExit(f"{_verb(args)}: error: --ros-args: only detgn ros2 takes ROS 2 arguments")
    configs = {name: config for name, (config, _) in VERBS.items()}
    with _plain_docstrings():
        cfg = tyro.extras.subcommand_cli_from_dict(configs, args=args, prog="detgn", description=DESCRIPTION)
    if ros_args:
        cfg = replace(cfg, ros_args=ros_args)
    run = {config: run for config, run in VERBS.values()}[type(cfg)]
    with json_to_stdout(getattr(cfg, "json", None)):  # --json -: stdout holds the JSON alone
        run(cfg)


if __name__ == "__main__":
    main()
