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

from detgn.evaluate import evaluate, format_table, test_windows
from detgn.forecast import BASELINES, make_forecaster


@dataclass(frozen=True)
class EvalConfig:
    """Evaluate a forecaster under one of the field's test protocols."""

    model: str = "zero-velocity"
    """Forecaster: a baseline (zero-velocity, constant-velocity) or a trained run folder / .safetensors."""
    dataset: Literal["h36m", "cmu"] = "h36m"
    """Dataset format of --root."""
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


CALIBRATION_FILE = "calibration.json"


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


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``detgn`` console script."""
    from detgn.train import TrainConfig

    cfg = tyro.extras.subcommand_cli_from_dict(
        {
            "eval": Annotated[EvalConfig, tyro.conf.arg(name="")],
            "train": TrainConfig,
            "assemble": AssembleConfig,
            "calibrate": CalibrateConfig,
            "demo": DemoConfig,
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
    elif isinstance(cfg, CalibrateConfig):
        run_calibrate(cfg)
    elif isinstance(cfg, DemoConfig):
        run_demo(cfg)


if __name__ == "__main__":
    main()
