"""Safe storage of ensembles: safetensors weights with the config (JSON) in the file's metadata."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file

from detgn.model.tgn import TGN, TGNConfig

FORMAT = "detgn-tgn-ensemble"
FORMAT_VERSION = "1"


class CheckpointError(ValueError):
    """An unreadable, truncated or foreign checkpoint; the message names the file."""


def atomic_save(tensors: dict[str, torch.Tensor], path: Path, metadata: dict[str, str]) -> None:
    """Write a safetensors file atomically: a temporary file in the same folder, then a rename, so a
    killed process leaves either the old file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp), metadata=metadata)
    os.replace(tmp, path)


def read_safetensors(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Tensors and metadata of a safetensors file; a corrupt or truncated file is a CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
        return load_file(str(path)), metadata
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
    """The ensemble stored at ``path`` (in eval mode) and its ``info`` dict."""
    tensors, metadata = read_safetensors(path)
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a detgn ensemble (format {metadata.get('format')!r})")
    try:
        cfg = TGNConfig(**json.loads(metadata["config"]))
        info = json.loads(metadata.get("info", "{}"))
    except (KeyError, TypeError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{path}: bad config metadata: {err}") from err
    model = TGN(cfg)
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as err:
        raise CheckpointError(f"{path}: weights do not match the stored config: {err}") from err
    return model.eval(), info


def member_state(model: TGN, members: list[int]) -> dict[str, torch.Tensor]:
    """The state dict of the listed members only (every parameter has the member axis first)."""
    return {k: v[members].clone() for k, v in model.state_dict().items()}


def concat_members(models: list[TGN]) -> TGN:
    """One ensemble holding the members of all ``models`` (same architecture), in order."""
    shared = {replace(m.cfg, members=1) for m in models}
    if len(shared) != 1:
        raise ValueError("members to assemble must share one architecture (all config fields but members)")
    out = TGN(replace(models[0].cfg, members=sum(m.cfg.members for m in models)))
    states = [m.state_dict() for m in models]
    out.load_state_dict({k: torch.cat([s[k] for s in states]) for k in states[0]})
    return out.eval()
