"""Pretrained ensembles shipped inside the package (``src/detgn/assets/models``).

Each shipped model ``NAME`` is three files: ``NAME.safetensors`` (the run's ``best.safetensors`` with
its floating-point tensors stored as float16, widened back to float32 on loading), its SHA-256 in
``NAME.safetensors.sha256`` (``sha256sum`` format), checked before every load, and optionally
``NAME.calibration.json`` (the run's stored recalibration, ``detgn calibrate``). A shipped name can
be given wherever a run folder can (``detgn eval --model h36m-10-25``); loading needs no dataset.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

from detgn import fileio
from detgn.fileio import atomic_write_bytes, read_sum, sha256
from detgn.uncertainty.calibration import (
    CALIBRATION_FILE,
    Calibration,
    has_calibration,
    read_calibration,
    stored_calibration,
)


class ChecksumError(ValueError):
    """A shipped asset whose SHA-256 differs from the committed sum; the message names the file."""


def assets() -> Path:
    """The package's asset folder."""
    return Path(str(resources.files("detgn") / "assets"))


def models_dir() -> Path:
    return assets() / "models"


def verify(path: Path, sum_file: Path) -> None:
    """Raise :class:`ChecksumError` unless ``path`` has the SHA-256 written in ``sum_file``
    (``sha256sum`` format: ``<hex>  <name>``)."""
    if not sum_file.is_file():
        raise ChecksumError(f"{sum_file}: checksum file missing for {path}")
    expected = read_sum(sum_file)
    got = sha256(path)
    if got != expected:
        raise ChecksumError(f"{path}: SHA-256 {got} does not match {expected} in {sum_file}; reinstall detgn")


def shipped_names() -> list[str]:
    """Names of the shipped models."""
    return sorted(p.name.removesuffix(".safetensors") for p in models_dir().glob("*.safetensors"))


def shipped_model_path(name: str) -> Path:
    """The shipped weights ``name``, after the checksum check."""
    path = models_dir() / f"{name}.safetensors"
    if not path.is_file():
        raise FileNotFoundError(f"no shipped model {name!r} (shipped: {', '.join(shipped_names())})")
    verify(path, fileio.sum_file(path))
    return path


def shipped_calibration_path(name: str) -> Path:
    """Where the shipped model's stored recalibration is (the file may be absent)."""
    return models_dir() / f"{name}.calibration.json"


def shipped_calibration(name: str) -> Calibration:
    """The shipped model's stored recalibration (its ``calibration.json``, fields checked by
    :func:`~detgn.uncertainty.calibration.read_calibration`)."""
    return Calibration.read(shipped_calibration_path(name))


def is_shipped(model: str | Path) -> bool:
    """Whether ``model`` names a shipped model rather than a path (a path that exists wins)."""
    return str(model) in shipped_names() and not Path(model).exists()


def resolve_model(model: str | Path) -> tuple[Path, Path]:
    """``(weights, calibration.json)`` of a shipped model name, a run folder or a weights file (the
    calibration file may be absent; a weights file's is beside it); a shipped model's weights are
    checksum-verified. A path that exists wins over a shipped model of the same name (:func:`is_shipped`).
    Every ``--model`` / run path of the CLI, the Predictor and the benchmarks is resolved here."""
    if is_shipped(model):
        return shipped_model_path(str(model)), shipped_calibration_path(str(model))
    path = Path(model)
    folder = path if path.is_dir() else path.parent
    return (path / "best.safetensors" if path.is_dir() else path), folder / CALIBRATION_FILE


def model_calibration(model: str | Path, subjects: Sequence[str], output_frames: int) -> Calibration | None:
    """The stored recalibration of ``model`` (a shipped name, run folder or weights file,
    :func:`resolve_model`) if it may score ``subjects`` over ``output_frames`` horizons, else ``None``: the
    caller then cross-fits on the scored windows (the rule: :func:`~detgn.uncertainty.calibration.
    stored_calibration`). ``detgn eval --uncertainty`` and ``detgn viz`` score with it."""
    return stored_calibration(resolve_model(model)[1], tuple(subjects), output_frames)


def calibration_target(model: str | Path) -> Path:
    """Where ``detgn calibrate`` stores ``model``'s recalibration: its run folder's ``calibration.json``
    (a weights file's is beside it). A shipped model is a ``ValueError``: its files are the package's."""
    if is_shipped(model):
        raise ValueError(
            f"--model {model}: a shipped model; calibrate needs a run folder to write "
            f"{CALIBRATION_FILE} into (copy the model into one, or train a run)"
        )
    return resolve_model(model)[1]


def ship(run: Path, name: str) -> Path:
    """Copy ``run``'s ``best.safetensors`` into the package as shipped model ``name`` (float16), with its
    SHA-256 and, if the run has one, its ``calibration.json`` (checked by :func:`read_calibration`);
    returns the weights' path."""
    from detgn.model.io import atomic_save, read_safetensors

    weights, calibration = resolve_model(run)
    present = has_calibration(calibration)
    if present:
        read_calibration(calibration)  # refuse a malformed one before anything is written
    tensors, metadata = read_safetensors(weights)
    half = {k: v.half() if v.is_floating_point() else v for k, v in tensors.items()}
    info = json.loads(metadata.get("info", "{}"))
    info.update(stored_dtype="float16", shipped_from=str(run))
    dest = models_dir() / f"{name}.safetensors"
    atomic_save(half, dest, {**metadata, "info": json.dumps(info)})  # writes NAME.safetensors.sha256 too
    dest.chmod(0o644)  # a package file, readable by all
    if present:
        atomic_write_bytes(shipped_calibration_path(name), calibration.read_bytes())
    return dest
