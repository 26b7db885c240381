"""Small file helpers shared by the writers: atomic writes, strict JSON results and SHA-256 sums.

- :func:`atomic_path` (and :func:`atomic_write_bytes`, :func:`atomic_write_text` on top of it): every
  file detgn writes for later reading (weights and their sums, metrics, result JSON, recordings, cache
  entries) is written to a temporary file ``.NAME.PID.tmp`` in the same folder, then renamed onto
  ``NAME``: a reader sees the old file or the new one, never half of one. What a killed writer leaves
  in a run folder is deleted by :func:`detgn.train.checkpoint.remove_orphans` (it matches ``.*.tmp``).
- :func:`write_json`: every result JSON (eval tables, calibration, benchmarks, picture summaries) goes
  through it: NaN and +-inf become ``null`` and the file is always valid JSON (``allow_nan=False``).
  The path ``-`` is standard output; inside :func:`json_to_stdout` (the CLI's ``--json -``) every other
  write to ``sys.stdout`` goes to stderr, so that stdout holds the JSON alone.
- :func:`sha256`, :func:`sum_file`, :func:`read_sum`: a file's SHA-256 and its sidecar
  ``NAME.sha256`` in ``sha256sum`` format (``"<hex>  <name>\\n"``), as shipped models and user runs store.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
from collections.abc import Iterator
from contextlib import contextmanager, redirect_stdout
from contextvars import ContextVar
from pathlib import Path
from typing import TextIO

import numpy as np

SUM_SUFFIX = ".sha256"
STDOUT = "-"
"""The output path that means standard output (``--json -``)."""
_json_stream: ContextVar[TextIO | None] = ContextVar("detgn_json_stream", default=None)


def temporary_path(path: Path) -> Path:
    """Where an atomic write of ``path`` goes first: ``.NAME.PID.tmp`` in the same folder."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield :func:`temporary_path` of ``path`` (its folder created) for a writer to fill; when the
    block ends, rename it onto ``path`` (``os.replace``: atomic within a filesystem). An exception in
    the block deletes the temporary file and leaves ``path`` as it was.

    Nested blocks rename in reverse order (the inner one first), e.g. weights before their sum::

        with atomic_path(sums) as sums_tmp, atomic_path(weights) as tmp:
            ...
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:  # the writer failed, or the rename did (e.g. ``path`` is a folder): no leftovers
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_named_path(path: Path) -> Iterator[Path]:
    """As :func:`atomic_path`, for writers that read the format from the file's name (matplotlib, Pillow,
    onnx, rerun) or write a folder (a rosbag2): yield ``path``'s name inside a temporary folder
    ``.NAME.PID.tmpdir`` beside it, then move what was written onto ``path`` (replacing a symlink there,
    never writing through it; a folder replaces what was at ``path``) and remove the temporary folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = path.with_name(f".{path.name}.{os.getpid()}.tmpdir")
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    tmp = folder / path.name
    try:
        yield tmp
        if tmp.is_dir() and (path.exists() or path.is_symlink()):  # rename cannot put a folder over it
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path)
            else:
                path.unlink()
        os.replace(tmp, path)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`). Returns ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_path`). Returns ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding=encoding)
    return Path(path)


def json_safe(value: object) -> object:
    """``value`` as plain JSON types: non-finite floats become ``None``, tuples and arrays lists,
    numpy scalars Python numbers (dict keys are kept)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps_json(payload: object) -> str:
    """Strict JSON text of ``payload`` (indent 2), non-finite numbers as ``null``."""
    return json.dumps(json_safe(payload), indent=2, allow_nan=False)


def is_stdout(path: Path | str | None) -> bool:
    """Whether an output path is :data:`STDOUT` (``-``)."""
    return path is not None and str(path) == STDOUT


@contextmanager
def json_to_stdout(path: Path | str | None) -> Iterator[None]:
    """When ``path`` is ``-``, reserve standard output for :func:`write_json`: within the block, ``print``
    and other writes to ``sys.stdout`` go to ``sys.stderr``, and ``write_json("-", ...)`` writes to the
    stdout the block began with. Any other ``path``: nothing changes."""
    if not is_stdout(path):
        yield
        return
    token = _json_stream.set(sys.stdout)
    try:
        with redirect_stdout(sys.stderr):
            yield
    finally:
        _json_stream.reset(token)


def write_json(path: Path, payload: object) -> Path:
    """Write ``payload`` as strict JSON (:func:`dumps_json`) atomically (:func:`atomic_write_text`; the
    folder is created if absent), or to standard output when ``path`` is ``-`` (:func:`json_to_stdout`).
    Returns ``path``."""
    if is_stdout(path):
        stream = _json_stream.get() or sys.stdout
        stream.write(dumps_json(payload) + "\n")
        stream.flush()
        return Path(path)
    return atomic_write_text(path, dumps_json(payload))


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sum_file(path: Path) -> Path:
    """Where the SHA-256 of ``path`` is stored: ``path`` with ``.sha256`` appended."""
    path = Path(path)
    return path.with_name(path.name + SUM_SUFFIX)


def sum_line(digest: str, name: str) -> str:
    """One ``sha256sum`` line: ``"<hex>  <name>\\n"``."""
    return f"{digest}  {name}\n"


def read_sum(sum_path: Path) -> str:
    """The hex digest in a ``sha256sum`` file, lower case (``""`` if the file is empty)."""
    words = Path(sum_path).read_text().split()
    return words[0].lower() if words else ""
