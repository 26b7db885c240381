"""Reading numeric text tables (plain or gzip) with errors that name the file and line.

Where a recording exists both as ``name.txt.gz`` and as ``name.txt``, every loader reads the ``.txt.gz``
(:func:`text_file`, :data:`TEXT_SUFFIXES`).
"""

from __future__ import annotations

import gzip
import io
import zlib
from pathlib import Path

import numpy as np

from detgn.data.motion import DataError

TEXT_SUFFIXES = (".txt.gz", ".txt")
"""The suffixes of a text recording, the preferred first."""


MAX_TEXT_BYTES = 512 << 20
"""The largest text table read (decompressed), bytes: the largest recording of these datasets is a few tens
of MiB of text; more is a damaged or hostile file, refused before it is held in memory."""


def text_file(stem: Path) -> Path | None:
    """``stem.txt.gz`` if that file exists, else ``stem.txt``, else None (``stem`` without suffix)."""
    stem = Path(stem)
    for suffix in TEXT_SUFFIXES:
        path = stem.with_name(stem.name + suffix)
        if path.is_file():
            return path
    return None


def read_text(path: Path, encoding: str = "ascii") -> str:
    """The file's text in ``encoding`` (``"utf-8-sig"``: UTF-8, a leading byte-order mark dropped);
    ``.gz`` files are decompressed. Truncated or corrupt gzip, bytes that are not text in the encoding
    and NUL bytes (a binary file) are a DataError naming the file and the byte."""
    path = Path(path)
    try:
        if path.suffix == ".gz":
            with gzip.open(path, "rb") as f:  # read in bounded steps: a gzip bomb stops at the limit
                raw = f.read(MAX_TEXT_BYTES + 1)
        else:
            raw = path.read_bytes()
    except (EOFError, gzip.BadGzipFile, zlib.error) as err:
        raise DataError(f"{path}: truncated or corrupt gzip file ({err})") from err
    if len(raw) > MAX_TEXT_BYTES:
        raise DataError(f"{path}: over {MAX_TEXT_BYTES >> 20} MiB of text (decompressed): not a recording")
    name = "ASCII" if encoding == "ascii" else encoding.upper().removesuffix("-SIG")
    try:
        text = raw.decode(encoding)
    except UnicodeDecodeError as err:
        raise DataError(f"{path}: not a text file (byte {err.start} is not {name})") from err
    if "\x00" in text:
        raise DataError(f"{path}: not a text file (NUL byte at {raw.index(0)})")
    return text


def read_float_table(path: Path, delimiter: str | None, columns: int) -> np.ndarray:
    """Parse a table of floats, one row per non-blank line.

    Args:
        path: ``.txt`` or ``.txt.gz`` file.
        delimiter: column separator, ``None`` for any whitespace.
        columns: the number of values every line must have.
    Returns:
        ``(rows, columns)`` float64 array. Non-finite values are returned as parsed; callers reject
        them naming the frame and its line (:func:`line_numbers`).
    Raises:
        DataError: naming the file and the 1-based line number of the first malformed line.
    """
    text = read_text(path)
    try:
        values = np.loadtxt(io.StringIO(text), delimiter=delimiter, dtype=np.float64, ndmin=2)
    except ValueError:
        _raise_first_bad_line(path, text, delimiter, columns)
        raise  # unreachable: _raise_first_bad_line always raises
    if values.shape[0] == 0:
        raise DataError(f"{path}: no data lines")
    if values.shape[1] != columns:
        raise DataError(f"{path}: line 1: {values.shape[1]} values, expected {columns}")
    return values


def line_numbers(path: Path) -> np.ndarray:
    """1-based line numbers of the non-blank lines of ``path`` (row ``i`` of :func:`read_float_table`)."""
    lines = read_text(path).splitlines()
    return np.array([i + 1 for i, ln in enumerate(lines) if ln.strip()], dtype=np.int64)


def _raise_first_bad_line(path: Path, text: str, delimiter: str | None, columns: int) -> None:
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.strip().split(delimiter)
        if len(fields) != columns:
            raise DataError(f"{path}: line {number}: {len(fields)} values, expected {columns}")
        for col, field in enumerate(fields):
            try:
                float(field)
            except ValueError:
                raise DataError(f"{path}: line {number}, column {col + 1}: not a number: {field!r}") from None
    raise DataError(f"{path}: could not be parsed as a table of {columns} numbers per line")
