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
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import tyro

from detgn.config import (
    AssembleConfig,
    BenchConfig,
    CalibrateConfig,
    ConvertConfig,
    DataCheckConfig,
    DemoConfig,
    EvalConfig,
    ExportConfig,
    Ros2Config,
    TrainConfig,
    VizConfig,
)
from detgn.realtime.serve import ServeConfig, run_serve

if TYPE_CHECKING:
    from detgn.evaluate import EvalResult  # the library (numpy, torch) loads inside the run_* functions


def run_eval(cfg: EvalConfig) -> EvalResult:
    """Run ``detgn eval``: print the tables, write JSON, return the result."""
    from detgn.data.datasets import WindowSpec, test_windows
    from detgn.evaluate import evaluate
    from detgn.forecast import SamplingForecaster, make_forecaster
    from detgn.model.shipped import model_calibration

    _check_eval_flags(cfg)
    data = cfg.data.select("eval")
    forecaster = make_forecaster(cfg.model, cfg.draws, cfg.device)
    info = forecaster.info if isinstance(forecaster, SamplingForecaster) else None  # baselines: none
    own = forecaster.frames if isinstance(forecaster, SamplingForecaster) else (10, 25)  # the paper's
    n, t = cfg.input_frames or own[0], cfg.output_frames or own[1]
    spec = WindowSpec(data.protocol, n, t, cfg.data.actions or None, cfg.task.for_model(info), cfg.stride,
                      cfg.data.blocks, cfg.data.block_layout)  # fmt: skip
    tw = test_windows(cfg.data.dataset, data.root, data.subjects, spec)
    if not tw.starts:
        raise SystemExit(
            f"no windows to evaluate under {data.root} for {data.subjects}; missing: {tw.missing}"
        )
    wanted = cfg.uncertainty or cfg.volume or cfg.online  # the stored calibration, read once for all three
    cal = model_calibration(cfg.model, data.subjects, t) if wanted else None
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
    checks.group_flags(cfg.data.dataset, {k: v for k, v in cfg.task.flags().items() if k != "--split-seed"})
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
    from detgn.uncertainty.online import online_margin, online_step
    from detgn.uncertainty.replay import online_report

    if not isinstance(forecaster, SamplingForecaster):
        raise SystemExit(f"detgn eval: error: --online: {cfg.model} has no predictive distribution")
    if tw.protocol != "all":  # every window of every recording, whatever --protocol and --stride say
        every = replace(spec, protocol="all", stride=1, blocks="all")
        tw = test_windows(cfg.data.dataset, data.root, data.subjects, every)
    # the step and the margin are hyperparameters of the model, stored with its calibration even where that
    # calibration may not score these subjects
    calib_file = resolve_model(cfg.model)[1]
    own = Calibration.read(calib_file) if has_calibration(calib_file) else None
    step = online_step(cfg.online_step, own)
    return online_report(forecaster, tw, step, stored, cfg.samples, margin=online_margin(own))


def run_demo(cfg: DemoConfig) -> Path:
    """Run ``detgn demo`` (detgn.demo.run_demo); returns the output folder."""
    from detgn.demo import run_demo as demo

    demo(cfg.out, samples=cfg.samples, window=cfg.window, gif=cfg.gif, seed=cfg.seed, device=cfg.device)
    return cfg.out


def run_viz(cfg: VizConfig) -> Path:
    """Run ``detgn viz``: evaluate on the windows of the data (or of ``--file``), draw one; returns the
    output folder."""
    import torch

    from detgn.data.windows import moving_window
    from detgn.evaluate import score_windows
    from detgn.model.ensemble import EnsembleForecaster
    from detgn.model.shipped import model_calibration
    from detgn.viz.render import drawn_scene, render
    from detgn.viz.selection import check_viz_flags, draw_options, viz_windows

    data = check_viz_flags(cfg)
    torch.manual_seed(cfg.seed)
    forecaster = EnsembleForecaster.from_path(cfg.model, device=cfg.device)
    tw, action, where = viz_windows(cfg, forecaster, data)
    window = moving_window(tw, action) if cfg.window is None else cfg.window
    options = draw_options(cfg)
    calibration = model_calibration(cfg.model, tw.subjects, tw.output_frames) if cfg.calibrated else None
    title = f"{Path(cfg.model).name}: {where} {action} ({tw.protocol}), window {window}"
    # the drawn window first: a seeded run draws its samples in the order it always has
    scene = drawn_scene(forecaster, tw, action, window, options, title)
    scored = score_windows(forecaster, tw, forecaster.mc_samples(options.samples), calibration,
                           options.max_windows)  # fmt: skip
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
    from detgn.uncertainty.calibration import MAX_MARGIN
    from detgn.uncertainty.report import fit_calibration

    checks.at_least("--samples", cfg.samples, 0)
    checks.at_least("--draws", cfg.draws, 1)
    path = calibration_target(cfg.model)
    data = cfg.data.select("val")
    forecaster = EnsembleForecaster.from_path(cfg.model, device=cfg.device, draws=cfg.draws)
    mc = forecaster.model.cfg
    spec = WindowSpec(data.protocol, mc.input_frames, mc.output_frames, cfg.data.actions or None,
                      task_for_model(forecaster.info), blocks=cfg.data.blocks,
                      block_layout=cfg.data.block_layout)  # fmt: skip
    tw = test_windows(cfg.data.dataset, data.root, data.subjects, spec)
    if cfg.online_step is not None and not 0.0 < cfg.online_step <= 1.0:
        raise SystemExit(f"detgn calibrate: error: --online-step {cfg.online_step}: not in (0, 1]")
    if not 0.0 <= cfg.online_margin <= MAX_MARGIN:
        raise SystemExit(
            f"detgn calibrate: error: --online-margin {cfg.online_margin}: not in [0, {MAX_MARGIN:g}]"
        )
    fitted = fit_calibration(forecaster, tw, cfg.samples)
    if cfg.online_step is not None:
        fitted["online_step"] = cfg.online_step
    if cfg.online_margin:
        fitted["online_margin"] = cfg.online_margin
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
    from detgn.cpu import train_speed_warning
    from detgn.train.distributed import train_resolved

    resolved = cfg.resolve()  # once, here: the library takes the resolved config
    warning = train_speed_warning(resolved.run.bf16, resolved.run.compile, resolved.device)
    if warning:
        print(f"detgn train: {warning}", file=sys.stderr)
    return train_resolved(resolved)


def run_convert(cfg: ConvertConfig) -> Path:
    """Run ``detgn convert`` (detgn.convert.convert); returns the written file."""
    from detgn import checks
    from detgn.convert import convert

    checks.output_file("--out", cfg.out)
    return convert(cfg)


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

    def field_help(cls: type[Any], field_name: str, markers: tuple[Any, ...]) -> str | None:
        doc = field_doc(cls, field_name, markers)  # tyro keeps the docstring's line breaks: rewrapped here
        return None if doc is None else plain_help(re.sub(r"(?<!\n)\n(?!\n)", " ", doc))

    def description(f: Callable[..., Any]) -> str:
        return plain_help(callable_doc(f))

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
    configs: dict[str, Callable[..., Any]] = {name: config for name, (config, _) in VERBS.items()}
    with _plain_docstrings():
        cfg = tyro.extras.subcommand_cli_from_dict(configs, args=args, prog="detgn", description=DESCRIPTION)
    if ros_args:
        cfg = replace(cfg, ros_args=ros_args)
    run = {config: run for config, run in VERBS.values()}[type(cfg)]
    with json_to_stdout(getattr(cfg, "json", None)):  # --json -: stdout holds the JSON alone
        run(cfg)


if __name__ == "__main__":
    main()
