"""Converters into detgn's recording format (:mod:`detgn.data.fileformat`): Vicon C3D and generic CSV.

- **C3D** (needs the optional ``ezc3d``: ``pip install "detgn[c3d]"``): every labelled point becomes a
  joint. Vicon Nexus labels markers ``Subject:Marker``; the part before ``:`` names the node group
  (``--groups`` renames them, e.g. ``{"P1": "human", "UR5": "robot"}``), unprefixed labels go to
  ``default_group``. Rate from ``POINT:RATE`` (else the header), units from ``POINT:UNITS`` (``mm`` or
  ``m``). Invalid points (``ezc3d`` gives NaN, Vicon writes a negative residual) are gaps: an error
  naming the marker and frame unless ``drop_gappy`` leaves the markers with gaps out.
- **Generic CSV**: a header row of column names, one row per frame, comma-separated. Position
  columns are ``<joint><sep><axis>`` with ``sep`` one of ``_ . : space`` (or none) and ``axis`` ``x y z``
  (any case), x, y, z consecutive; ``<group>/<joint>...`` puts the joint into that group. A column
  named ``frame``, ``time``, ``timestamp`` or ``t`` is not a position; with ``time_column`` (seconds) and
  no ``fps`` the rate is ``1 / median step`` when the steps are uniform within 1 % (at least two frames).

Groups with links are checked against the stated units (a frame whose median link length is outside
:data:`~detgn.data.motion.PLAUSIBLE_SEGMENT_MM` is an error saying which unit the values look like).

Links cannot be read from either source; give them as ``{"group": [["jointA", "jointB"], ...]}``.
"""

from __future__ import annotations

import csv
import io
import json
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np

from detgn.config import ConvertConfig
from detgn.data.fileformat import number_rows
from detgn.data.groups import GroupedMotion, link_skeleton
from detgn.data.motion import DataError, Motion, require_plausible_units
from detgn.data.textio import read_text
from detgn.extras import import_extra

_AXIS = re.compile(r"^(?P<joint>.*?)[_.: ]?(?P<axis>[xyzXYZ])$")
_NON_POSITION = ("frame", "time", "timestamp", "t")


def _links(groups: dict[str, list[str]], links: dict[str, list[list[str]]] | None, what: str) -> dict:
    """``{group: [(i, j), ...]}`` from joint-name pairs; an error names unknown groups or joints."""
    out: dict[str, list[tuple[int, int]]] = {g: [] for g in groups}
    for g, pairs in (links or {}).items():
        if g not in groups:
            raise DataError(f"{what}: links: no group {g!r} (groups: {', '.join(groups)})")
        index = {j: n for n, j in enumerate(groups[g])}
        for pair in pairs:
            missing = [j for j in pair if j not in index]
            if len(pair) != 2 or missing:
                raise DataError(
                    f"{what}: links: {g}: {pair} is not a pair of joints of {g} (unknown: {missing})"
                )
            out[g].append((index[pair[0]], index[pair[1]]))
    return out


def _assemble(
    positions: np.ndarray, names: list[tuple[str, str]], fps: float, units: str, frame: str,
    links: dict[str, list[list[str]]] | None, source: Path,
) -> GroupedMotion:  # fmt: skip
    """Group ``(T, P, 3)`` points labelled ``(group, joint)`` into a :class:`GroupedMotion`."""
    if units not in ("m", "mm"):
        raise DataError(f"{source}: unknown units {units!r}; use m or mm")
    joints: dict[str, list[str]] = {}
    columns: dict[str, list[int]] = {}
    for p, (g, j) in enumerate(names):
        if j in joints.get(g, []):
            raise DataError(f"{source}: group {g}: joint {j!r} appears twice")
        joints.setdefault(g, []).append(j)
        columns.setdefault(g, []).append(p)
    pairs = _links(joints, links, str(source))
    groups = {}
    for g, cols in columns.items():
        skel = link_skeleton(g, joints[g], pairs[g])
        require_plausible_units(positions[:, cols], skel.segments, units, f"{source}: group {g}")
        meta: dict[str, str | int | float] = {"source": str(source), "group": g}
        groups[g] = Motion(np.ascontiguousarray(positions[:, cols], dtype=np.float32), fps, units, skel, meta)
    return GroupedMotion(groups, frame, {"source": str(source)})


def _gaps(values: np.ndarray, names: list[str], source: Path, drop: bool) -> np.ndarray:
    """Indices of the points to keep; a gap (non-finite) is an error naming point and frame, unless
    ``drop`` (then points with gaps are left out)."""
    bad = ~np.isfinite(values).all(axis=-1)  # (T, P)
    if bad.any() and not drop:
        frame, p = (int(i) for i in np.argwhere(bad)[0])
        gappy = [names[i] for i in np.flatnonzero(bad.any(axis=0))]
        raise DataError(
            f"{source}: marker {names[p]}, frame {frame}: gap (no valid position); markers with gaps: "
            f"{', '.join(gappy)}. Fill the gaps (e.g. in Nexus) or leave these markers out (drop_gappy)"
        )
    keep = np.flatnonzero(~bad.any(axis=0))
    if not len(keep):
        raise DataError(f"{source}: every marker has gaps")
    return keep


def _declared_frames(path: Path) -> int | None:
    """The frame count in a C3D file's own header (words 4 and 5: first and last frame), read from its
    bytes (ezc3d rewrites its parsed header to what it could read, so a truncated file looks whole there);
    None for a non-Intel file (other byte orders) or a header that says nothing."""
    with open(path, "rb") as f:
        head = f.read(512)
        if len(head) < 10 or head[0] < 1:
            return None
        f.seek((head[0] - 1) * 512)
        params = f.read(4)
    if len(params) < 4 or params[3] != 84:  # processor type 84: Intel, little-endian
        return None
    first, last = struct.unpack("<HH", head[6:10])
    return last - first + 1 if last >= first else None


def _first(group: dict, name: str, default: Any) -> Any:  # ezc3d's values: strings, numbers, arrays
    """The first value of a C3D parameter (``group[name]["value"][0]``), or ``default`` when the
    parameter is absent or empty."""
    values = group.get(name, {}).get("value", [])
    return values[0] if len(values) else default


def c3d_to_recording(
    path: Path,
    groups: dict[str, str] | None = None,
    default_group: str = "human",
    links: dict[str, list[list[str]]] | None = None,
    frame: str = "Vicon world (lab), z up",
    drop_gappy: bool = False,
) -> GroupedMotion:
    """Read a C3D file's labelled points as node groups (see the module doc).

    Returns:
        :class:`GroupedMotion`: each group ``(T, J_g, 3)`` in the file's units (mm or m), at its point rate.
    Raises:
        DataError: naming the file and the parameter, marker or frame: unknown units, a gap, no points.
        ImportError: ``ezc3d`` is not installed (``pip install "detgn[c3d]"``).
    """
    ezc3d = import_extra("ezc3d", "reading C3D", "ezc3d", "c3d")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such C3D file")
    try:
        c = ezc3d.c3d(str(path))
    except Exception as err:  # ezc3d raises plain RuntimeError/IOError for broken files
        raise DataError(f"{path}: not a readable C3D file: {err}") from err
    point = c["parameters"]["POINT"]
    labels = [str(s).strip() for s in point["LABELS"]["value"]]
    units = str(_first(point, "UNITS", "")).strip().lower()
    if units not in ("mm", "m"):
        raise DataError(f"{path}: parameter POINT:UNITS: unknown units {units!r}; expected mm or m")
    try:
        fps = float(_first(point, "RATE", c["header"]["points"]["frame_rate"]))
    except (TypeError, ValueError) as err:
        raise DataError(f"{path}: parameter POINT:RATE: not a number ({err})") from None
    if not 0.1 <= fps <= 100_000.0:  # NaN fails too
        raise DataError(f"{path}: parameter POINT:RATE: {fps:g} Hz is not a frame rate (0.1 Hz to 100 kHz)")
    data = np.asarray(c["data"]["points"], dtype=np.float64)  # (4, P, T) homogeneous
    if data.shape[1] == 0 or data.shape[2] == 0:
        raise DataError(f"{path}: no points or no frames")
    declared = _declared_frames(path)
    if declared is not None and data.shape[2] < declared:
        raise DataError(f"{path}: truncated: {data.shape[2]} of the {declared} frames its header declares")
    values = data[:3].transpose(2, 1, 0)  # (T, P, 3)
    residuals = c["data"]["meta_points"]["residuals"] if "meta_points" in c["data"] else None
    if residuals is not None and np.size(residuals) == values.shape[0] * values.shape[1]:
        invalid = np.asarray(residuals).reshape(values.shape[1], values.shape[0]).T < 0  # (T, P)
        values = np.where(invalid[..., None], np.nan, values)
    keep = _gaps(values, labels, path, drop_gappy)
    rename = groups or {}
    names = []
    for i in keep:
        subject, sep, marker = labels[i].rpartition(":")
        g = rename.get(subject, subject) if sep else default_group
        names.append((g, marker))
    return _assemble(values[:, keep], names, fps, units, frame, links, path)


def csv_to_recording(
    path: Path,
    fps: float | None,
    units: str,
    group: str = "human",
    links: dict[str, list[list[str]]] | None = None,
    frame: str = "unspecified",
    time_column: str | None = None,
) -> GroupedMotion:
    """Read a generic CSV (see the module doc) as node groups.

    Args:
        path: the file.
        fps: frame rate; ``None``: from ``time_column``.
        units: ``m`` or ``mm``, the unit of the values.
        group: group of the columns without a ``group/`` prefix.
        links, frame: as :func:`c3d_to_recording`.
        time_column: the column of timestamps in seconds (optional).
    Raises:
        DataError: naming the file and the line or column: not a text file, unparsable header,
            incomplete xyz triples, rows of the wrong length, non-numbers, gaps, missing, too few or
            non-uniform timestamps, unknown units, values not in ``units`` (groups with links).
    """
    path = Path(path)
    try:
        rows = list(csv.reader(io.StringIO(read_text(path, "utf-8-sig"), newline="")))
    except csv.Error as err:
        raise DataError(f"{path}: not a readable CSV file: {err}") from err
    if not rows:
        raise DataError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    names, cols, k = [], [], 0
    while k < len(header):
        if header[k].lower() in _NON_POSITION or header[k] == time_column:
            k += 1
            continue
        triple = [_AXIS.match(h) for h in header[k : k + 3]]
        axes = [m.group("axis").lower() if m else None for m in triple]
        stems = {m.group("joint") for m in triple if m}
        if len(triple) != 3 or axes != ["x", "y", "z"] or len(stems) != 1:
            raise DataError(
                f"{path}: line 1, column {k + 1} ({header[k]!r}): expected three columns <joint>_x, "
                f"<joint>_y, <joint>_z (got {header[k : k + 3]})"
            )
        stem = stems.pop()
        g, sep, joint = stem.rpartition("/")
        names.append((g if sep else group, joint))
        cols.append([k, k + 1, k + 2])
        k += 3
    if not names:
        raise DataError(f"{path}: line 1: no position columns (<joint>_x, <joint>_y, <joint>_z)")
    values = number_rows(path, list(enumerate(rows[1:], start=2)), len(header))
    if fps is None:
        if time_column is None or time_column not in header:
            raise DataError(f"{path}: no frame rate: give --fps, or --time-column naming a column of seconds")
        times = values[:, header.index(time_column)]
        if len(times) < 2:
            raise DataError(
                f"{path}: column {time_column}: {len(times)} frame(s); a frame rate needs at least two "
                "timestamps: give --fps"
            )
        if not np.isfinite(times).all():
            row = int(np.argmin(np.isfinite(times)))
            lines = [i for i, cells in enumerate(rows[1:], start=2) if any(c.strip() for c in cells)]
            raise DataError(f"{path}: line {lines[row]}, column {time_column}: no timestamp ({times[row]})")
        steps = np.diff(times)
        step = float(np.median(steps))
        if step <= 0 or np.abs(steps - step).max() > 0.01 * step:
            raise DataError(
                f"{path}: column {time_column}: timestamps are not uniform (median step {step:g} s, range "
                f"{steps.min():g} to {steps.max():g} s); resample first or give --fps"
            )
        fps = 1.0 / step
    positions = values[:, np.asarray(cols)]  # (T, P, 3)
    _gaps(positions, [f"{g}/{j}" for g, j in names], path, drop=False)
    return _assemble(positions, names, float(fps), units, frame, links, path)


def _starts_with(path: Path, prefix: str) -> bool:
    """Whether the file's first bytes are ``prefix`` (ASCII); reads only those bytes."""
    with open(path, "rb") as f:
        return f.read(len(prefix)) == prefix.encode("ascii")


def convert(cfg: ConvertConfig) -> Path:
    """Run ``detgn convert``: read ``cfg.input``, write ``cfg.out`` (format version 1), return its path."""
    from detgn.data.fileformat import FORMAT, read_recording, write_recording

    src = Path(cfg.input)
    links = None
    if cfg.links:
        text = Path(cfg.links).read_text() if Path(cfg.links).is_file() else cfg.links
        try:
            links = json.loads(text)
        except json.JSONDecodeError as err:
            raise DataError(f"--links: not JSON: {err}") from err
    suffix = src.suffix.lower()
    if suffix == ".c3d":
        rename = dict(item.split("=", 1) for item in cfg.rename)
        rec = c3d_to_recording(
            src, rename, cfg.group, links, cfg.frame or "Vicon world (lab), z up", cfg.drop_gappy
        )
    elif suffix == ".npz" or (suffix == ".csv" and _starts_with(src, f"# {FORMAT}")):
        rec = read_recording(src)
    elif suffix == ".csv":
        if cfg.units is None:
            raise SystemExit(f"{src}: a generic CSV needs --units m or --units mm")
        rec = csv_to_recording(
            src, cfg.fps, cfg.units, cfg.group, links, cfg.frame or "unspecified", cfg.time_column
        )
    else:
        raise SystemExit(f"{src}: unknown input type {src.suffix!r}; detgn convert reads .c3d, .csv, .npz")
    write_recording(cfg.out, rec)
    shapes = ", ".join(f"{g} {m.num_frames}x{m.skeleton.num_joints}" for g, m in rec.groups.items())
    print(f"wrote {cfg.out}: {shapes} at {rec.fps:g} fps, {rec.units}")
    return Path(cfg.out)
