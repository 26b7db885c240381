"""detgn's own recording format, version 1: node groups, joint names, links, fps, units, frame.

A recording is one :class:`~detgn.data.groups.GroupedMotion`: named node groups (``human``, ``robot``,
``partner``, ``object``, ...), each ``(T, J_g, 3)`` with its joint names and link list, all sharing one
frame count, frame rate, unit and coordinate frame. Two encodings carry the same content.

**NPZ** (``numpy.savez_compressed``; read with ``allow_pickle=False``, so only plain arrays):

=====================  ==========================  ==================================================
key                    value                       meaning
=====================  ==========================  ==================================================
``format``             ``"detgn-motion"``          identifies the file
``format_version``     ``1``                       integer; readers refuse newer versions
``fps``                float > 0                   frames per second
``units``              ``"m"`` or ``"mm"``         length unit of every position
``frame``              string                      the coordinate frame, e.g. ``"world, z up"``
``groups``             ``(G,)`` strings            group names, in order
``<g>/positions``      ``(T, J_g, 3)`` float       positions of group ``g``; the same ``T`` for all
``<g>/joints``         ``(J_g,)`` strings          unique joint (marker, link end) names of ``g``
``<g>/links``          ``(K_g, 2)`` int            segments of ``g`` as joint index pairs (may be empty)
``meta``               JSON string (optional)      free-form description (subject, task, source)
=====================  ==========================  ==================================================

**CSV**: ``#`` header lines, then one header row of column names and one row per frame::

    # detgn-motion 1
    # fps: 30
    # units: mm
    # frame: world, z up
    # links: {"human": [["RShoulder", "RElbow"], ["RElbow", "RWrist"]], "robot": [["base", "tool"]]}
    human/RShoulder/x,human/RShoulder/y,human/RShoulder/z,human/RElbow/x,...,robot/tool/z
    412.1,-80.3,1350.2,...

Columns are ``group/joint/axis`` with ``axis`` in ``x, y, z`` in that order per joint; a group's joints
are contiguous; group and joint names may not contain ``/``. ``links`` (optional, JSON) names the
segments by joint name. The first line must be ``# detgn-motion <version>``.

Values must be finite: a gap (a missing marker) is an error naming the file, group, joint and frame;
fill gaps before converting. A group with links must be in the stated unit: a frame whose median link
length is outside :data:`~detgn.data.motion.PLAUSIBLE_SEGMENT_MM` (metres stated as ``mm`` or the
reverse) is an error naming the unit the values look like. Readers raise
:class:`~detgn.data.motion.DataError` naming the file and the field (and line or frame) for anything
else that is wrong: missing fields or groups, mismatched frame counts, unknown units, bad shapes.

A folder of such recordings is the dataset ``npz`` (:class:`OwnRecordings`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from detgn.data.datasets import Loaded
from detgn.data.groups import UNIT_SCALE, GroupedMotion, link_skeleton
from detgn.data.hrc import (
    PARTS,
    NodeGroupDataset,
    fewest_for_every_part,
    split_defaults,
    split_key_counts,
    split_keys,
)
from detgn.data.motion import DataError, Motion, SkippedFiles, open_npz, require_plausible_units
from detgn.data.textio import read_text
from detgn.fileio import atomic_path, atomic_write_text

FORMAT = "detgn-motion"
FORMAT_VERSION = 1
SUFFIXES = (".npz", ".csv")
_REQUIRED = ("format", "format_version", "fps", "units", "frame", "groups")
_AXES = ("x", "y", "z")


def _check_units(path: Path, units: str) -> str:
    if units not in UNIT_SCALE:
        raise DataError(f"{path}: field units: unknown units {units!r}; use one of {', '.join(UNIT_SCALE)}")
    return units


def _check_fps(path: Path, fps: float) -> float:
    if not np.isfinite(fps) or fps <= 0:
        raise DataError(f"{path}: field fps: {fps} is not a positive frame rate")
    return float(fps)


def _check_version(path: Path, fmt: str, version: int) -> None:
    if fmt != FORMAT:
        raise DataError(f"{path}: field format: {fmt!r}, expected {FORMAT!r}")
    if version > FORMAT_VERSION or version < 1:
        raise DataError(
            f"{path}: field format_version: {version}; this detgn reads versions 1 to {FORMAT_VERSION}"
        )


def _group_motion(
    path: Path, name: str, positions: np.ndarray, joints: list[str], links: list[tuple[int, int]], fps: float,
    units: str,
) -> Motion:  # fmt: skip
    """Validate one group and build its :class:`Motion` (skeleton from the joint names and links)."""
    if "/" in name or not name:
        raise DataError(f"{path}: group name {name!r}: must be non-empty and contain no '/'")
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[1] != len(joints):
        raise DataError(
            f"{path}: field {name}/positions: shape {positions.shape}, expected (T, {len(joints)}, 3) for "
            f"the {len(joints)} joints of {name}/joints"
        )
    if not np.issubdtype(positions.dtype, np.number):
        raise DataError(f"{path}: field {name}/positions: dtype {positions.dtype}, expected numbers")
    bad = ~np.isfinite(positions).all(axis=-1)
    if bad.any():
        frame, joint = (int(i) for i in np.argwhere(bad)[0])
        raise DataError(
            f"{path}: group {name}, joint {joints[joint]}, frame {frame}: missing or non-finite position (a "
            f"gap); {int(bad.any(axis=1).sum())} frame(s) affected; fill gaps before converting"
        )
    try:
        skel = link_skeleton(name, joints, links)
    except ValueError as err:
        raise DataError(f"{path}: fields {name}/joints, {name}/links: {err}") from err
    meta: dict[str, str | int | float] = {"source": str(path), "group": name}
    return Motion(np.ascontiguousarray(positions, dtype=np.float32), fps, units, skel, meta)


def _checked_units(path: Path, rec: GroupedMotion) -> GroupedMotion:
    """``rec``, once every group with links is plausible in the stated unit (after the structural checks)."""
    for name, m in rec.groups.items():
        require_plausible_units(m.positions, m.skeleton.segments, m.units, f"{path}: group {name}")
    return rec


def _scalar(path: Path, data: np.lib.npyio.NpzFile, key: str) -> np.ndarray:
    value = data[key]
    if value.size != 1:
        raise DataError(f"{path}: field {key}: expected one value, got shape {value.shape}")
    return value.reshape(())


def read_npz(path: Path) -> GroupedMotion:
    """Read a version-1 ``.npz`` recording (see the module doc); a :class:`DataError` names what is wrong."""
    path = Path(path)
    data = open_npz(path, "detgn-motion fields")
    with data:
        missing = [k for k in _REQUIRED if k not in data.files]
        if missing:
            raise DataError(f"{path}: missing field(s) {', '.join(missing)} (has {', '.join(data.files)})")
        try:
            _check_version(
                path, str(_scalar(path, data, "format")), int(_scalar(path, data, "format_version"))
            )
            fps = _check_fps(path, float(_scalar(path, data, "fps")))
            units = _check_units(path, str(_scalar(path, data, "units")))
            frame = str(_scalar(path, data, "frame"))
            names = [str(g) for g in np.atleast_1d(data["groups"])]
            meta = json.loads(str(_scalar(path, data, "meta"))) if "meta" in data.files else {}
        except (TypeError, ValueError) as err:
            raise DataError(f"{path}: a header field is malformed: {err}") from err
        if not names:
            raise DataError(f"{path}: field groups: no node groups")
        groups = {}
        for g in names:
            keys = [f"{g}/positions", f"{g}/joints", f"{g}/links"]
            absent = [k for k in keys if k not in data.files]
            if absent:
                raise DataError(
                    f"{path}: group {g!r} listed in field groups but field(s) {', '.join(absent)} absent"
                )
            links = data[keys[2]]
            if links.size and (
                links.ndim != 2 or links.shape[1] != 2 or not np.issubdtype(links.dtype, np.integer)
            ):
                raise DataError(
                    f"{path}: field {keys[2]}: shape {links.shape} {links.dtype}, expected (K, 2) int"
                )
            pairs = [(int(a), int(b)) for a, b in links.reshape(-1, 2)]
            joints = [str(j) for j in np.atleast_1d(data[keys[1]])]
            groups[g] = _group_motion(path, g, data[keys[0]], joints, pairs, fps, units)
    return _checked_units(path, GroupedMotion(groups, frame, {**meta, "source": str(path)}))


def _header(path: Path, lines: list[str]) -> tuple[int, dict[str, str], int]:
    """``(version, {key: value}, index of the column-name line)`` of a CSV recording."""
    if not lines or not lines[0].startswith("#"):
        raise DataError(f"{path}: line 1: expected '# {FORMAT} <version>' (not a detgn-motion CSV)")
    first = lines[0][1:].split()
    if len(first) != 2 or not first[1].isdigit():
        raise DataError(f"{path}: line 1: expected '# {FORMAT} <version>', got {lines[0]!r}")
    _check_version(path, first[0], int(first[1]))
    fields, i = {}, 1
    while i < len(lines) and lines[i].startswith("#"):
        key, sep, value = lines[i][1:].partition(":")
        if not sep:
            raise DataError(f"{path}: line {i + 1}: expected '# key: value', got {lines[i]!r}")
        fields[key.strip()] = value.strip()
        i += 1
    for key in ("fps", "units", "frame"):
        if key not in fields:
            raise DataError(f"{path}: header: missing field {key} ('# {key}: ...')")
    return int(first[1]), fields, i


def number_rows(path: Path, rows: list[tuple[int, list[str]]], n_columns: int) -> np.ndarray:
    """``(R, n_columns)`` float64 of text rows ``(line number, cells)``; blank rows are dropped, an empty
    cell is NaN (a gap, reported by the caller). A :class:`DataError` names the file and line of a row
    of the wrong length or a non-number, or says there are no rows."""
    table = []
    for i, cells in rows:
        if not any(c.strip() for c in cells):
            continue
        if len(cells) != n_columns:
            raise DataError(f"{path}: line {i}: {len(cells)} values, expected {n_columns} (one per column)")
        try:
            table.append([float(c) if c.strip() else np.nan for c in cells])
        except ValueError as err:
            raise DataError(f"{path}: line {i}: not a number: {err}") from err
    if not table:
        raise DataError(f"{path}: no frames")
    return np.asarray(table, dtype=np.float64)


def read_csv(path: Path) -> GroupedMotion:
    """Read a version-1 ``.csv`` recording (see the module doc); a :class:`DataError` names what is wrong."""
    path = Path(path)
    lines = read_text(path, "utf-8-sig").splitlines()
    _, fields, at = _header(path, lines)
    try:
        fps = _check_fps(path, float(fields["fps"]))
    except ValueError as err:
        raise DataError(f"{path}: field fps: {fields['fps']!r} is not a number") from err
    units = _check_units(path, fields["units"])
    try:
        links_by_name = json.loads(fields.get("links", "{}"))
    except json.JSONDecodeError as err:
        raise DataError(f"{path}: field links: not JSON: {err}") from err
    if at >= len(lines):
        raise DataError(f"{path}: no column-name line after the header")
    columns = [c.strip() for c in lines[at].split(",")]
    layout: dict[str, list[str]] = {}
    for k in range(0, len(columns), 3):
        triple = [c.split("/") for c in columns[k : k + 3]]
        ok = len(triple) == 3 and all(len(t) == 3 for t in triple)
        if not ok or [t[2] for t in triple] != list(_AXES) or len({(t[0], t[1]) for t in triple}) != 1:
            raise DataError(
                f"{path}: line {at + 1}, columns {k + 1}-{k + 3} ({', '.join(columns[k : k + 3])}): expected "
                "group/joint/x, group/joint/y, group/joint/z"
            )
        group, joint = triple[0][0], triple[0][1]
        if group in layout and list(layout)[-1] != group:
            raise DataError(f"{path}: line {at + 1}: the columns of group {group!r} are not contiguous")
        layout.setdefault(group, []).append(joint)
    rows = [(i, line.split(",")) for i, line in enumerate(lines[at + 1 :], start=at + 2)]
    values = number_rows(path, rows, len(columns)).reshape(-1, len(columns) // 3, 3)  # (T, P, 3)
    unknown = set(links_by_name) - set(layout)
    if unknown:
        raise DataError(f"{path}: field links: group(s) {', '.join(sorted(unknown))} have no columns")
    groups, start = {}, 0
    for g, joints in layout.items():
        index = {j: n for n, j in enumerate(joints)}
        pairs = []
        for link in links_by_name.get(g, []):
            if len(link) != 2 or any(j not in index for j in link):
                raise DataError(
                    f"{path}: field links: {g}: {link} is not a pair of joints of {g} ({', '.join(joints)})"
                )
            pairs.append((index[link[0]], index[link[1]]))
        groups[g] = _group_motion(path, g, values[:, start : start + len(joints)], joints, pairs, fps, units)
        start += len(joints)
    return _checked_units(path, GroupedMotion(groups, fields["frame"], {"source": str(path)}))


def read_recording(path: Path) -> GroupedMotion:
    """Read a recording in detgn's format, ``.npz`` or ``.csv`` by suffix."""
    path = Path(path)
    if path.suffix == ".npz":
        return read_npz(path)
    if path.suffix == ".csv":
        return read_csv(path)
    raise DataError(f"{path}: unknown suffix {path.suffix!r}; detgn-motion files are {' or '.join(SUFFIXES)}")


def write_recording(path: Path, rec: GroupedMotion) -> Path:
    """Write ``rec`` in format version 1, ``.npz`` or ``.csv`` by the suffix of ``path``, atomically
    (:func:`detgn.fileio.atomic_path`); returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for g in rec.groups:
        if "/" in g or any("/" in j for j in rec.groups[g].joint_names):
            raise ValueError(f"group and joint names may not contain '/': group {g!r}")
    if path.suffix == ".npz":
        meta = json.dumps({k: v for k, v in rec.meta.items() if k != "source"})
        arrays: dict[str, np.ndarray] = {
            "format": np.array(FORMAT), "format_version": np.array(FORMAT_VERSION),
            "fps": np.array(float(rec.fps)), "units": np.array(rec.units), "frame": np.array(rec.frame),
            "groups": np.array(list(rec.groups)), "meta": np.array(meta),
        }  # fmt: skip
        for g, m in rec.groups.items():
            arrays[f"{g}/positions"] = m.positions.astype(np.float32)
            arrays[f"{g}/joints"] = np.array(m.joint_names)
            arrays[f"{g}/links"] = np.array(m.skeleton.segments, dtype=np.int64).reshape(-1, 2)
        with atomic_path(path) as tmp, open(tmp, "wb") as f:  # a file object: numpy adds no ".npz"
            np.savez_compressed(f, **arrays)  # type: ignore[arg-type]  # numpy's stub: **arrays vs allow_pickle
        return path
    if path.suffix != ".csv":
        raise ValueError(f"{path}: unknown suffix; use {' or '.join(SUFFIXES)}")
    links = {
        g: [[m.joint_names[a], m.joint_names[b]] for a, b in m.skeleton.segments]
        for g, m in rec.groups.items()
    }
    links = {g: v for g, v in links.items() if v}
    head = [f"# {FORMAT} {FORMAT_VERSION}", f"# fps: {rec.fps:g}", f"# units: {rec.units}",
            f"# frame: {rec.frame}", f"# links: {json.dumps(links)}"]  # fmt: skip
    cols = [f"{g}/{j}/{a}" for g, m in rec.groups.items() for j in m.joint_names for a in _AXES]
    values = np.concatenate([m.positions.reshape(rec.num_frames, -1) for m in rec.groups.values()], axis=1)
    body = "\n".join(",".join(f"{v:.9g}" for v in row) for row in values)
    return atomic_write_text(path, "\n".join([*head, ",".join(cols), body]) + "\n")


def list_recordings(folder: Path) -> list[Path]:
    """The ``.npz`` and ``.csv`` files directly in ``folder``, sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.is_file() and p.suffix in SUFFIXES)


_NOTED: set[tuple[str, int]] = set()
"""(folder, split seed) whose split note :meth:`OwnRecordings.recordings` has printed."""


class OwnRecordings(NodeGroupDataset):
    """A folder of one's own recordings in this format (``npz``; ``.npz`` and ``.csv`` files may be
    mixed), no default folder. Parts: the subfolders ``train/``, ``val/``, ``test/`` when present,
    otherwise an 80/10/10 split of the files (sorted by name). Target ``human`` by default; an invalid
    file is an error (nothing is skipped); no vertical axis is known."""

    name = "npz"
    defaults = split_defaults(None)
    default_target = "human"
    split_fractions = (0.8, 0.1, 0.1)
    vertical_axis = None

    def split(self, root: Path, seed: int) -> tuple[dict[str, list[Path]], bool]:
        """The files of each part, and whether they come from ``train/``, ``val/``, ``test/`` folders
        (else: the :attr:`split_fractions` split of the files in ``root``, seeded by ``seed``)."""
        if not root.is_dir():
            raise FileNotFoundError(f"{root}: no such folder of recordings")
        if any((root / p).is_dir() for p in PARTS):
            return {p: list_recordings(root / p) if (root / p).is_dir() else [] for p in PARTS}, True
        return split_keys(list_recordings(root), self.split_fractions, seed), False

    def split_note(self, root: Path, seed: int) -> str:
        """One line on the split of ``root``: the recordings of each part, how to change it, and which part
        is empty or a single recording (e.g. ``train 8, val 1, test 1, 10 recordings split 80/10/10 ...``)."""
        parts, folders = self.split(Path(root), seed)
        counts = {p: len(parts[p]) for p in PARTS}
        shares = "/".join(f"{100 * f / sum(self.split_fractions):g}" for f in self.split_fractions)
        if folders:
            how = f"from the folders {', '.join(f'{p}/' for p in PARTS)}"
        else:
            how = (
                f"{sum(counts.values())} recordings split {shares} by file (--split-seed {seed}; "
                f"{fewest_for_every_part(self.split_fractions)} or more give every part one; train/, val/, "
                "test/ subfolders choose the split yourself)"
            )
        thin = [f"{p} is {'empty' if n == 0 else 'a single recording'}" for p, n in counts.items() if n < 2]
        note = f"; {', '.join(thin)}" if thin else ""
        return f"npz split of {root}: {split_key_counts(counts)}, {how}{note}"

    def recordings(self, root: Path, part: str, seed: int) -> Loaded:
        parts, _ = self.split(root, seed)
        if not parts[part]:
            raise ValueError(
                f"{root}: no recordings in the {part} part: {self.split_note(root, seed)} "
                f"(docs/OWN_DATA.md, Lay out the folder)"
            )
        key = (str(Path(root).resolve()), seed)
        if key not in _NOTED:  # once per folder and seed: training and evaluation read several parts
            _NOTED.add(key)
            print(self.split_note(root, seed), file=sys.stderr)
        return [self.load_file(f) for f in parts[part]], SkippedFiles()

    def load_file(self, path: Path) -> GroupedMotion:
        return read_recording(path)
