"""Command line: ``detgn eval`` and ``detgn demo``. Parses arguments and calls the library."""

from __future__ import annotations

import json
import os
import sys
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import tyro

from detgn.data.hrc import task_for_model
from detgn.evaluate import evaluate, format_table, test_windows
from detgn.forecast import BASELINES, make_forecaster
from detgn.uncertainty.calibration import CALIBRATION_FILE


@dataclass(frozen=True)
class EvalConfig:
    """Evaluate a forecaster under one of the field's test protocols."""

    model: str = "zero-velocity"
    """Forecaster: a baseline (zero-velocity, constant-velocity) or a trained run folder / .safetensors."""
    dataset: Literal["h36m", "cmu", "handover", "icl", "npz"] = "h36m"
    """Dataset format of --root (handover, icl, npz: node-group datasets; --subjects then names split
    parts: train, val, test)."""
    root: Path = Path("../shared/data/h36m")
    """Dataset folder (Human3.6M: holds S1, S5, ...; CMU: holds train/, test/)."""
    subjects: tuple[str, ...] = ("S11",)
    """Human3.6M subjects (S11 is validation; S5 is the test subject), or CMU split folders."""
    protocol: Literal["srnn8", "mao256", "all"] = "mao256"
    """srnn8: 8 windows per action (LTD); mao256: 256 per action (HisRepItself); all: every window."""
    input_frames: int = 10
    """N, observed frames at 25 fps."""
    output_frames: int = 25
    """T, forecast frames at 25 fps (25 = 1000 ms, 50 = 2000 ms)."""
    actions: tuple[str, ...] = ()
    """Evaluate only these actions (default: all of the dataset's)."""
    samples: int = 0
    """MC-dropout samples per member for APD (trained ensembles; paper: 32)."""
    uncertainty: bool = False
    """Also report coverage, recalibrated coverage, volume, NLL and energy score (needs --samples)."""
    json: Path | None = None
    """Also write the results as JSON to this file."""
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


@dataclass(frozen=True)
class AssembleConfig:
    """Assemble members trained as separate jobs (`detgn train --member k`) into one ensemble."""

    runs: tuple[Path, ...]
    """Run folders (or best.safetensors files) of the members, in member order."""
    out: Path = Path("runs/assembled")
    """Folder for the assembled ensemble's best.safetensors."""


@dataclass(frozen=True)
class CalibrateConfig:
    """Fit the split-conformal recalibration and the isotropic baseline on validation windows and
    store them with the model (run folder / calibration.json), for evaluation on other subjects."""

    model: Path
    """Trained run folder."""
    dataset: Literal["h36m", "cmu"] = "h36m"
    """Dataset format of --root."""
    root: Path = Path("../shared/data/h36m")
    """Dataset folder."""
    subjects: tuple[str, ...] = ("S11",)
    """Validation subjects to fit on (never the test subject)."""
    protocol: Literal["srnn8", "mao256", "all"] = "mao256"
    """Windows to fit on."""
    samples: int = 32
    """MC-dropout samples per member."""


@dataclass(frozen=True)
class DemoConfig:
    """Evaluate the baselines on the real CMU clip shipped with detgn (no dataset needed)."""

    out: Path | None = None
    """Output folder (default: a new temporary folder, printed)."""


def _write_json(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    os.replace(tmp, path)


def run_eval(cfg: EvalConfig) -> dict:
    """Run ``detgn eval``: print the tables, write JSON, return the result dict."""
    forecaster = make_forecaster(cfg.model)
    tw = test_windows(
        cfg.dataset,
        cfg.root,
        cfg.subjects,
        cfg.protocol,
        cfg.input_frames,
        cfg.output_frames,
        cfg.actions or None,
        task_for_model(getattr(forecaster, "info", None), cfg.target, cfg.context, cfg.fps, cfg.split_seed),
        cfg.stride,
    )
    if not tw.starts:
        raise SystemExit(f"no windows to evaluate under {cfg.root} for {cfg.subjects}; missing: {tw.missing}")
    calibration = _stored_calibration(cfg) if cfg.uncertainty else None
    result = evaluate(
        forecaster, tw, samples=cfg.samples, uncertainty=cfg.uncertainty, calibration=calibration
    )
    for joints in result["mpjpe_mm"]:
        print(format_table(result, joints), end="\n\n")
    for k, member in enumerate(result.get("members", [])):
        key = next(iter(member))
        print(
            f"member {k}: average MPJPE ({key} joints) "
            + " ".join(f"{v:.2f}" for v in member[key]["average"])
        )
    if "apd_mm" in result:
        members = " ".join(f"{m['average']:.2f}" for m in result["apd_members_mm"])
        ens = result["apd_mm"]["average"]
        print(f"APD (mm, {cfg.samples} samples per member): ensemble {ens:.2f}, members {members}")
    if "coverage" in result:
        print(format_uncertainty(result))
    if tw.missing_files:
        print(f"{len(tw.missing_files)} requested file(s) absent and skipped: {', '.join(tw.missing_files)}")
    if cfg.json is not None:
        _write_json(cfg.json, result)
        print(f"wrote {cfg.json}")
    return result


def _stored_calibration(cfg: EvalConfig) -> dict | None:
    """The run's stored recalibration, if it was fitted on subjects disjoint from the evaluated ones."""
    path = Path(cfg.model) / CALIBRATION_FILE
    if not path.is_file():
        return None
    stored = json.loads(path.read_text())
    if (
        set(stored["fitted_on"]["subjects"]) & set(cfg.subjects)
        or stored["output_frames"] != cfg.output_frames
    ):
        return None  # scoring on the fitting data would flatter it: cross-fit instead
    return stored


def format_uncertainty(result: dict) -> str:
    """Coverage (raw and recalibrated), volume, NLL and energy score per horizon, model vs isotropic."""
    u, hz = result, result["horizons_ms"]
    head = f"uncertainty ({u['uncertainty_windows']} windows, recalibration {u['recalibration']})"
    lines = [f"{head}; horizons (ms) " + " ".join(f"{h:>7}" for h in hz)]
    for name, block in (("model", u), ("isotropic", u["isotropic"])):
        for p in u["levels"]:
            for key in ("coverage", "coverage_recalibrated"):
                row = " ".join(f"{v:7.3f}" for v in block[key][str(p)])
                lines.append(f"{name:<9} {key:<22} p={p:<5} {row}")
        lines.append(
            f"{name:<9} {'volume_mm3 p=0.95':<30} "
            + " ".join(f"{v:7.0f}" for v in block["volume_mm3"]["0.95"])
        )
        lines.append(f"{name:<9} {'nll (nats)':<30} " + " ".join(f"{v:7.2f}" for v in block["nll"]))
        lines.append(
            f"{name:<9} {'energy_score_mm':<30} " + " ".join(f"{v:7.2f}" for v in block["energy_score_mm"])
        )
    return "\n".join(lines)


def demo_clip_root() -> Path:
    """Folder of the shipped CMU clip, laid out as a CMU root (``train/walking/walking_1.txt.gz``)."""
    return Path(str(resources.files("detgn") / "assets" / "cmu"))


def run_demo(cfg: DemoConfig) -> Path:
    """Run ``detgn demo``: both baselines on the shipped clip, protocol ``all``, 10 -> 25 frames."""
    out = cfg.out or Path(tempfile.mkdtemp(prefix="detgn-demo-"))
    out.mkdir(parents=True, exist_ok=True)
    for name in BASELINES:
        print(f"== {name}")
        run_eval(
            EvalConfig(
                model=name, dataset="cmu", root=demo_clip_root(), subjects=("train",), protocol="all",
                actions=("walking",), json=out / f"{name}.json",
            )
        )  # fmt: skip
    print(f"results in {out}")
    return out


def run_calibrate(cfg: CalibrateConfig) -> Path:
    """Fit and write ``calibration.json`` into the run folder."""
    from detgn.model.ensemble import EnsembleForecaster
    from detgn.uncertainty.report import UncertaintyCollector

    forecaster = EnsembleForecaster.from_path(cfg.model)
    mc = forecaster.model.cfg
    tw = test_windows(cfg.dataset, cfg.root, cfg.subjects, cfg.protocol, mc.input_frames, mc.output_frames)
    pred = list(tw.eval_joints.predicted)
    collector = UncertaintyCollector()
    for action in tw.starts:
        win = tw.windows(action)
        for b in range(0, len(win), 512):
            chunk = win[b : b + 512]
            obs, fut = chunk[:, : mc.input_frames, pred], chunk[:, mc.input_frames :, pred]
            s = forecaster.sample(obs, mc.output_frames, cfg.samples)
            collector.add(s, forecaster.forecast(obs, mc.output_frames), fut, np.zeros(len(chunk), int))
    fitted = collector.fit()
    fitted.update(
        fitted_on={"dataset": cfg.dataset, "subjects": list(tw.subjects), "protocol": cfg.protocol},
        samples_per_member=cfg.samples,
        output_frames=mc.output_frames,
    )
    path = Path(cfg.model) / CALIBRATION_FILE
    _write_json(path, fitted)
    print(f"wrote {path}: conformal factors per horizon, p in {fitted['levels']}")
    return path


def run_assemble(cfg: AssembleConfig) -> Path:
    """Concatenate the members of several runs into ``cfg.out/best.safetensors``."""
    from detgn.model.io import concat_members, load_ensemble, save_ensemble

    loaded = [load_ensemble(p / "best.safetensors" if p.is_dir() else p) for p in cfg.runs]
    model = concat_members([m for m, _ in loaded])
    info = {**loaded[0][1], "members": [k for _, i in loaded for k in i.get("members", [])],
            "assembled_from": [str(p) for p in cfg.runs]}  # fmt: skip
    path = cfg.out / "best.safetensors"
    save_ensemble(model, path, info)
    print(f"wrote {path}: {model.cfg.members} members")
    return path


@dataclass(frozen=True)
class ExportConfig:
    """Export a trained ensemble with live MC dropout as one ONNX graph (onnxruntime draws new samples
    on every run). Input ``observed_mm`` (N, C) mm; outputs ``mean_mm`` (T, J, 3), ``samples_mm``
    (M * S, T, J, 3) mm."""

    model: Path
    """Trained run folder (its best.safetensors) or a .safetensors ensemble."""
    onnx: Path = Path("model.onnx")
    """The .onnx file to write."""
    samples: int = 32
    """S, MC-dropout samples per member, fixed in the graph."""
    opset: int = 18
    """ONNX opset (>= 17)."""
    exporter: Literal["dynamo", "legacy"] = "legacy"
    """torch.onnx exporter: legacy (TorchScript tracing, fast to export) or dynamo (torch.export)."""


@dataclass(frozen=True)
class BenchConfig:
    """Latency of the streaming predictor's step (forward pass + ellipsoids) per backend and (M, S)."""

    presets: tuple[str, ...] = ("paper", "cpu")
    """Model presets to time (random weights: speed does not depend on them)."""
    runs: tuple[Path, ...] = ()
    """Also time these trained run folders."""
    backends: tuple[Literal["torch", "torch-bf16", "onnx"], ...] = ("torch", "torch-bf16", "onnx")
    """Predictor backends."""
    ensembles: tuple[str, ...] = ("1x1", "3x1", "3x32")
    """(M members) x (S samples per member) cases."""
    steps: int = 500
    """Timed steps per case (after the window is full and the warm-up)."""
    warmup: int = 50
    """Untimed steps per case."""
    threads: int = 0
    """Network threads (0: library default)."""
    json: Path | None = Path("bench_predictor.json")
    """Write the rows and the machine to this file."""


def run_export(cfg: ExportConfig) -> Path:
    """Write the ONNX sampling graph of a trained ensemble."""
    from detgn.export import export_onnx
    from detgn.model.io import load_ensemble

    file = cfg.model / "best.safetensors" if cfg.model.is_dir() else cfg.model
    model, info = load_ensemble(file)
    export_onnx(model, cfg.onnx, cfg.samples, info, fps=float(info.get("fps", 25.0)), opset=cfg.opset,
                exporter=cfg.exporter)  # fmt: skip
    mc = model.cfg
    print(f"wrote {cfg.onnx}: {mc.members} members x {cfg.samples} samples, {mc.input_frames} -> "
          f"{mc.output_frames} frames")
    return cfg.onnx


def run_bench(cfg: BenchConfig) -> list[dict]:
    """Run ``detgn bench``: print the table, write JSON, return the rows."""
    from detgn.bench import benchmark, machine

    ensembles = []
    for e in cfg.ensembles:
        m, _, s = e.partition("x")
        if not (m.isdigit() and s.isdigit()):
            raise SystemExit(f"--ensembles: {e!r} is not MxS (e.g. 3x32)")
        ensembles.append((int(m), int(s)))
    models = (*cfg.presets, *(str(r) for r in cfg.runs))
    rows = benchmark(models, cfg.backends, tuple(ensembles), steps=cfg.steps, warmup=cfg.warmup,
                     threads=cfg.threads)  # fmt: skip
    if cfg.json is not None:
        _write_json(cfg.json, {"machine": machine(), "rows": rows})
        print(f"wrote {cfg.json}")
    return rows


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``detgn`` console script."""
    from detgn.convert import ConvertConfig
    from detgn.train import TrainConfig

    cfg = tyro.extras.subcommand_cli_from_dict(
        {
            "eval": Annotated[EvalConfig, tyro.conf.arg(name="")],
            "train": TrainConfig,
            "assemble": AssembleConfig,
            "convert": ConvertConfig,
            "calibrate": CalibrateConfig,
            "demo": DemoConfig,
            "export": ExportConfig,
            "bench": BenchConfig,
        },
        args=argv if argv is not None else sys.argv[1:],
        prog="detgn",
    )
    if isinstance(cfg, EvalConfig):
        run_eval(cfg)
    elif isinstance(cfg, TrainConfig):
        from detgn.train import train

        train(cfg)
    elif isinstance(cfg, AssembleConfig):
        run_assemble(cfg)
    elif isinstance(cfg, ConvertConfig):
        from detgn.convert import convert

        convert(cfg)
    elif isinstance(cfg, CalibrateConfig):
        run_calibrate(cfg)
    elif isinstance(cfg, DemoConfig):
        run_demo(cfg)
    elif isinstance(cfg, ExportConfig):
        run_export(cfg)
    elif isinstance(cfg, BenchConfig):
        run_bench(cfg)


if __name__ == "__main__":
    main()
