"""Safe storage of ensembles: safetensors weights with the config (JSON) in the file's metadata.

Every file :func:`atomic_save` writes gets a sidecar ``NAME.sha256`` (``sha256sum`` format, as the
shipped models have), checked by :func:`read_safetensors` whenever it exists (files written before
sidecars, or copied without theirs, load unchecked). :func:`load_ensemble` also refuses weights whose
dtype is not the stored one (``info["stored_dtype"]``, default float32) or that hold NaN or inf.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load, save_file

from detgn.fileio import atomic_path, read_sum, sha256, sum_file, sum_line
from detgn.model.tgn import TGN, TGNConfig

FORMAT = "detgn-tgn-ensemble"
FORMAT_VERSION = "1"
STORED_DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}
"""The dtypes floating-point weights may be stored in (``info["stored_dtype"]``; absent: float32)."""


class CheckpointError(ValueError):
    """An unreadable, truncated or foreign checkpoint; the message names the file."""


def atomic_save(tensors: dict[str, torch.Tensor], path: Path, metadata: dict[str, str]) -> None:
    """Write a safetensors file and its SHA-256 sidecar ``NAME.sha256`` atomically
    (:func:`detgn.fileio.atomic_path`).

    Order: the weights to a temporary file in the same folder, their sum to another, the old sidecar
    removed, then the weights renamed and the sidecar renamed. A killed process leaves the old pair,
    old or new weights without a sidecar (loaded unchecked), or the new pair: never half a file and
    never a stale sum. A reader racing a writer may see the old sum beside the new weights (a
    :class:`CheckpointError`; reading again succeeds).
    """
    path = Path(path)
    sums = sum_file(path)
    with atomic_path(sums) as sums_tmp, atomic_path(path) as tmp:  # renamed in reverse: weights, then sum
        try:
            flat = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
            save_file(flat, str(tmp), metadata=metadata)
        except SafetensorError as err:  # safetensors' own error for a failed write (a full disk among them)
            raise OSError(f"{path}: could not write the checkpoint (disk full?): {err}") from None
        sums_tmp.write_text(sum_line(sha256(tmp), path.name))
        sums.unlink(missing_ok=True)


def verify_sum(path: Path, data: bytes | None = None) -> None:
    """Raise a :class:`CheckpointError` if ``path`` has a ``.sha256`` sidecar with another SHA-256 than
    its content (``data``: the bytes already read from it; no sidecar: nothing to check)."""
    sums = sum_file(path)
    try:
        expected = read_sum(sums)
    except FileNotFoundError:
        return
    got = sha256(path) if data is None else hashlib.sha256(data).hexdigest()
    if got != expected:
        raise CheckpointError(
            f"{path}: SHA-256 {got} does not match {expected or '(empty)'} in {sums.name}: the file changed "
            f"after it was written (truncated, damaged, or replaced: then delete {sums.name})"
        )


def read_safetensors(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Tensors and metadata of a safetensors file, after the SHA-256 check (:func:`verify_sum`); a
    corrupt or truncated file, or one whose sum differs, is a CheckpointError.

    The file is read into memory once, checked and parsed from those bytes: never memory-mapped, so a file
    replaced or truncated while a process runs cannot crash it (SIGBUS), and what is checked is what loads."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    data = path.read_bytes()
    verify_sum(path, data)
    try:
        size = int.from_bytes(data[:8], "little")
        header = json.loads(data[8 : 8 + size]) if 8 + size <= len(data) else None
        if not isinstance(header, dict):
            raise ValueError(f"a header of {size} bytes in a file of {len(data)}")
        metadata = header.get("__metadata__") or {}
        return load(data), metadata
    except (SafetensorError, OSError, ValueError, RuntimeError) as err:
        raise CheckpointError(
            f"{path}: not a readable safetensors checkpoint (truncated or corrupt?): {err}"
        ) from err


def save_ensemble(
    model: TGN, path: Path, info: dict | None = None, state: dict[str, torch.Tensor] | None = None
) -> None:
    """Save an ensemble's weights (``state``, default the model's own) with its :class:`TGNConfig`
    and ``info`` (e.g. joints, dataset) in the metadata."""
    metadata = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": json.dumps(model.cfg.to_dict()),
        "info": json.dumps(info or {}),
    }
    atomic_save(model.state_dict() if state is None else state, path, metadata)


def load_ensemble(path: Path) -> tuple[TGN, dict]:
    """The ensemble stored at ``path`` (in eval mode) and its ``info`` dict; a CheckpointError for a
    foreign file, bad metadata, weights of another dtype or shape than stored, or non-finite weights."""
    tensors, metadata = read_safetensors(path)
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a detgn ensemble (format {metadata.get('format')!r})")
    try:
        cfg = TGNConfig(**json.loads(metadata["config"]))
        info = json.loads(metadata.get("info", "{}"))
    except (KeyError, TypeError, ValueError) as err:  # json.JSONDecodeError is a ValueError
        raise CheckpointError(f"{path}: bad config metadata: {err}") from err
    if not isinstance(info, dict):
        raise CheckpointError(f"{path}: bad info metadata: {type(info).__name__}, not an object")
    fps = info.get("fps", 25.0)
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not 0.0 < fps < 10_000.0:
        raise CheckpointError(f"{path}: info field fps: {fps!r:.40} is not a frame rate in (0, 10000) Hz")
    model = TGN(cfg)
    check_weights(path, tensors, model.state_dict(), info.get("stored_dtype", "float32"))
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as err:
        raise CheckpointError(f"{path}: weights do not match the stored config: {err}") from err
    return model.eval(), info


def check_weights(
    path: Path, tensors: dict[str, torch.Tensor], reference: dict[str, torch.Tensor], stored_dtype: str
) -> None:
    """Raise a :class:`CheckpointError` naming ``path`` and the tensor unless every floating-point
    weight of ``reference`` (the model's own state) is stored as ``stored_dtype`` (a key of
    :data:`STORED_DTYPES`), every other one in the model's dtype, and all of them are finite. Missing
    or extra names are left to ``load_state_dict``."""
    want = STORED_DTYPES.get(stored_dtype)
    if want is None:
        raise CheckpointError(
            f"{path}: stored_dtype {stored_dtype!r} in the metadata is none of {', '.join(STORED_DTYPES)}"
        )
    for name, t in tensors.items():
        ref = reference.get(name)
        if ref is None:
            continue
        dtype = want if ref.is_floating_point() else ref.dtype
        if t.dtype != dtype:
            raise CheckpointError(
                f"{path}: tensor {name!r} is {str(t.dtype).removeprefix('torch.')}, expected "
                f"{str(dtype).removeprefix('torch.')} (stored_dtype {stored_dtype})"
            )
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(
                f"{path}: tensor {name!r} holds {bad} non-finite value(s) (NaN or inf): the run diverged "
                "or the file is damaged"
            )


def member_state(model: TGN, members: list[int]) -> dict[str, torch.Tensor]:
    """The state dict of the listed members only (every parameter has the member axis first)."""
    return {k: v[members].clone() for k, v in model.state_dict().items()}


def concat_members(models: list[TGN]) -> TGN:
    """One ensemble holding the members of all ``models`` (same architecture), in order. Members
    trained on different data keep their own input scales (:attr:`TGNConfig.input_scale` per member)."""
    shared = {replace(m.cfg, members=1, input_scale=1.0) for m in models}
    if len(shared) != 1:
        raise ValueError(
            "members to assemble must share one architecture (all config fields but members and input_scale)"
        )
    scales = [s for m in models for s in m.cfg.member_scales()]
    scale = scales[0] if len(set(scales)) == 1 else tuple(scales)
    out = TGN(replace(models[0].cfg, members=len(scales), input_scale=scale))
    states = [m.state_dict() for m in models]
    out.load_state_dict({k: torch.cat([s[k] for s in states]) for k in states[0]})
    return out.eval()


def assemble(weights: Sequence[Path], sources: Sequence[str] | None = None) -> tuple[TGN, dict]:
    """One ensemble of the members stored in ``weights`` (ensemble files, in member order;
    :func:`concat_members`) and its ``info``: the first file's, with ``members`` (the member ids of every
    file, in order) and ``assembled_from`` (``sources``, default the file paths). ``stored_dtype`` is
    dropped: the assembled weights are float32 (:func:`load_ensemble` widens stored ones) and saved so."""
    loaded = [load_ensemble(Path(w)) for w in weights]
    first = {k: v for k, v in loaded[0][1].items() if k != "stored_dtype"}
    info = {
        **first,
        "members": [k for _, i in loaded for k in i.get("members", [])],
        "assembled_from": [str(s) for s in (weights if sources is None else sources)],
    }
    return concat_members([m for m, _ in loaded]), info
