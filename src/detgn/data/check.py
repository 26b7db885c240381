"""``detgn data check ROOT``: which datasets a data folder holds, what is missing, and whether the files
are the published ones.

ROOT is either the data folder (one subfolder per dataset, as ``DETGN_DATA`` names it: ``h36m``,
``cmu``, ``handover``, ``icl_assembly``) or one dataset's folder. The shipped manifest
(``assets/data_manifest.json``) lists, per dataset, every expected file with its size, the SHA-256 of
a representative subset of them, and per folder a digest over the SHA-256 of all its files (one hash
per folder instead of one per file: the handover set alone has 900). Checking hashes every expected
file once (a progress bar over the bytes).

Verdicts per dataset: ``ok``; ``absent`` (its folder is not there: fine unless the dataset was asked for
with ``--datasets``); ``incomplete`` (expected files missing); ``mismatch`` (a size, checksum or folder
digest differs). Files the manifest does not list (another subject, the test split) are reported as
unchecked, never as errors. The ``npz`` dataset (one's own recordings) has no manifest: each recording
is read and validated instead.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from detgn.data.datasets import BUILTIN, get_dataset

MANIFEST = "data_manifest.json"
"""The manifest's file name in ``detgn/assets``."""

PICKLE_SUFFIXES = (".pkl", ".pickle")
HANDOVER_CONVERTER = "experiments/handover_pickles_to_npz.py"
"""The one-off script that turns the handover authors' pickles into the npz files detgn reads."""

_BLOCK = 1 << 20


@dataclass
class DatasetReport:
    """What ``detgn data check`` found for one dataset.

    Attributes:
        dataset: the registry name (``h36m`` ...).
        folder: the folder checked.
        present: whether the folder exists.
        required: whether it was asked for (an absent required dataset is an error).
        expected: files the manifest lists.
        found: of those, the files present.
        missing: expected files that are absent (relative paths).
        size_mismatch: files whose size differs from the manifest's.
        checksum_mismatch: files (of the hashed subset) whose SHA-256 differs.
        digest_mismatch: folders whose digest over all their files differs.
        unchecked: files present that the manifest does not list.
        invalid: ``npz``: recordings that do not read, with the reason.
        notes: one-line hints (e.g. the handover pickles to convert).
    """

    dataset: str
    folder: str
    present: bool
    required: bool = False
    expected: int = 0
    found: int = 0
    missing: list[str] = field(default_factory=list)
    size_mismatch: list[str] = field(default_factory=list)
    checksum_mismatch: list[str] = field(default_factory=list)
    digest_mismatch: list[str] = field(default_factory=list)
    unchecked: list[str] = field(default_factory=list)
    invalid: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        if not self.present:
            return "absent"
        if self.size_mismatch or self.checksum_mismatch or self.digest_mismatch or self.invalid:
            return "mismatch"
        return "incomplete" if self.missing else "ok"

    @property
    def failed(self) -> bool:
        """Whether this dataset makes the check fail (exit code 1)."""
        return self.verdict in ("mismatch", "incomplete") or (self.required and not self.present)

    def to_json(self) -> dict:
        out = {k: v for k, v in self.__dict__.items()}
        return {**out, "verdict": self.verdict, "failed": self.failed}

    def format(self) -> str:
        """Readable lines: the verdict, then what is missing or differs (long lists cut to 5)."""
        if not self.present:
            why = "asked for, " if self.required else ""
            return f"{self.dataset:<9} absent ({why}no folder {self.folder})"
        counts = f"{self.found} of {self.expected} expected files" if self.expected else f"{self.found} files"
        lines = [f"{self.dataset:<9} {self.verdict}: {self.folder}: {counts}"]
        for label, items in (
            ("missing", self.missing),
            ("size differs", self.size_mismatch),
            ("SHA-256 differs", self.checksum_mismatch),
            ("folder digest differs (a file's content changed)", self.digest_mismatch),
            ("not in the manifest (unchecked)", self.unchecked),
        ):
            if items:
                more = f" ... (+{len(items) - 5})" if len(items) > 5 else ""
                lines.append(f"          {label}: {len(items)}: {', '.join(items[:5])}{more}")
        lines += [f"          invalid: {why}" for why in list(self.invalid.values())[:5]]
        lines += [f"          note: {n}" for n in self.notes]
        return "\n".join(lines)


def load_manifest(path: Path | None = None) -> dict:
    """The manifest: ``{dataset: {"folders": {folder: {"files": {name: size}, "digest": hex}},
    "sha256": {relpath: hex}}}`` (paths relative to the dataset's folder, ``/``-separated)."""
    if path is not None:
        return json.loads(Path(path).read_text())
    return json.loads(resources.files("detgn").joinpath("assets", MANIFEST).read_text())


def folder_digest(hashes: dict[str, str]) -> str:
    """SHA-256 over the sorted ``name hash`` lines of one folder's files."""
    text = "".join(f"{name} {hashes[name]}\n" for name in sorted(hashes))
    return hashlib.sha256(text.encode()).hexdigest()


def _files(folder: Path) -> list[str]:
    """Every regular file under ``folder`` (no symlinks followed), relative, ``/``-separated, sorted."""
    out = []
    for p in folder.rglob("*"):
        if p.is_file() and not p.is_symlink() and not any(part.startswith(".") for part in p.parts[-1:]):
            out.append(p.relative_to(folder).as_posix())
    return sorted(out)


def _hash_files(paths: list[Path], label: str) -> dict[Path, str]:
    """SHA-256 of each file, one progress bar over all their bytes (on stderr)."""
    from tqdm import tqdm

    out = {}
    total = sum(p.stat().st_size for p in paths)
    with tqdm(total=total, unit="B", unit_scale=True, desc=f"sha256 {label}", leave=False) as bar:
        for p in paths:
            h = hashlib.sha256()
            with open(p, "rb") as f:
                for block in iter(functools.partial(f.read, _BLOCK), b""):
                    h.update(block)
                    bar.update(len(block))
            out[p] = h.hexdigest()
    return out


def build_manifest(datasets: dict[str, Path], subset: int = 16) -> dict:
    """The manifest of the given dataset folders (``{dataset: folder}``): every file's size, the SHA-256
    of ``subset`` files spread over each dataset's sorted list, and a digest per folder."""
    manifest = {}
    for name, root in datasets.items():
        rel = _files(root)
        hashes = _hash_files([root / r for r in rel], name)
        folders: dict[str, dict] = {}
        for r in rel:
            parent, _, leaf = r.rpartition("/")
            folders.setdefault(parent, {"files": {}, "digest": ""})["files"][leaf] = (root / r).stat().st_size
        for parent, entry in folders.items():
            prefix = f"{parent}/" if parent else ""
            entry["digest"] = folder_digest(
                {leaf: hashes[root / f"{prefix}{leaf}"] for leaf in entry["files"]}
            )
        step = max(1, len(rel) // subset)
        manifest[name] = {"folders": folders, "sha256": {r: hashes[root / r] for r in rel[::step][:subset]}}
    return manifest


def _folder_name(dataset: str) -> str | None:
    return get_dataset(dataset).defaults.folder


def locate(root: Path, manifest: dict) -> dict[str, Path]:
    """``{dataset: folder}`` to check under ``root``: the parent layout when ``root`` has a dataset's
    subfolder (every dataset with a default folder then, present or not), else ``root`` as the one
    dataset whose name or expected files it matches, else as a folder of ``npz`` recordings.

    Raises:
        ValueError: ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"ROOT {root}: no such folder")
    folders = {d: f for d in BUILTIN if (f := _folder_name(d)) is not None}
    if any((root / f).is_dir() for f in folders.values()):
        return {d: root / f for d, f in folders.items()}
    for d, f in folders.items():
        if root.name == f:
            return {d: root}
    best = max(folders, key=lambda d: _matches(root, manifest.get(d, {})))
    if _matches(root, manifest.get(best, {})) > 0:
        return {best: root}
    return {"npz": root}


def _matches(root: Path, entry: dict) -> int:
    """How many of the manifest entry's files exist under ``root``."""
    n = 0
    for parent, folder in entry.get("folders", {}).items():
        base = root / parent if parent else root
        n += sum((base / leaf).is_file() for leaf in folder["files"])
    return n


def check_dataset(dataset: str, root: Path, entry: dict | None, required: bool = False) -> DatasetReport:
    """Check one dataset folder against its manifest ``entry`` (None: ``npz``, each recording read)."""
    report = DatasetReport(dataset, str(root), Path(root).is_dir(), required)
    if not report.present:
        return report
    present = _files(Path(root))
    pickles = [p for p in present if p.endswith(PICKLE_SUFFIXES)]
    if pickles and dataset == "handover":
        report.notes.append(
            f"{len(pickles)} pickle file(s) (the authors' release): detgn reads no pickles; convert them "
            f"once with {HANDOVER_CONVERTER} (docs/DATA.md, Handover)"
        )
    if entry is None:
        return _check_recordings(report, Path(root), present)
    expected = {
        f"{parent}/{leaf}" if parent else leaf: size
        for parent, folder in entry["folders"].items()
        for leaf, size in folder["files"].items()
    }
    report.expected = len(expected)
    have = set(present)
    report.missing = sorted(set(expected) - have)
    report.unchecked = sorted(have - set(expected))
    found = [r for r in expected if r in have]
    report.found = len(found)
    report.size_mismatch = [r for r in found if (Path(root) / r).stat().st_size != expected[r]]
    hashes = _hash_files([Path(root) / r for r in found], dataset)
    by_rel = {r: hashes[Path(root) / r] for r in found}
    report.checksum_mismatch = [
        r for r, h in entry.get("sha256", {}).items() if r in by_rel and by_rel[r] != h
    ]
    for parent, folder in entry["folders"].items():
        prefix = f"{parent}/" if parent else ""
        names = {leaf: by_rel.get(f"{prefix}{leaf}") for leaf in folder["files"]}
        if all(names.values()) and folder_digest(names) != folder["digest"]:  # type: ignore[arg-type]
            report.digest_mismatch.append(parent or ".")
    return report


def _check_recordings(report: DatasetReport, root: Path, present: list[str]) -> DatasetReport:
    """``npz``: every ``.npz`` / ``.csv`` recording must read (detgn.data.fileformat.read_recording)."""
    from detgn.data.fileformat import SUFFIXES, read_recording
    from detgn.data.motion import DataError

    files = [r for r in present if Path(r).suffix in SUFFIXES]
    report.found = len(files)
    for r in files:
        try:
            read_recording(root / r)
        except (DataError, OSError) as err:
            report.invalid[r] = str(err)
    if not files:
        report.notes.append(
            "no .npz or .csv recordings, and no dataset folder (h36m, cmu, handover, icl_assembly) here: "
            "see docs/DATA.md for the layouts"
        )
        report.missing = ["*.npz or *.csv"]
    return report


def check_data(
    root: Path, datasets: tuple[str, ...] = (), manifest: dict | None = None
) -> list[DatasetReport]:
    """Check ``root`` (the data folder or one dataset's folder): one report per dataset found (or asked
    for in ``datasets``, which are then required)."""
    manifest = load_manifest() if manifest is None else manifest
    located = locate(Path(root), manifest)
    if datasets:
        unknown = [d for d in datasets if d not in BUILTIN]
        if unknown:
            raise ValueError(f"--datasets {' '.join(unknown)}: unknown; choose from {', '.join(BUILTIN)}")
        if len(located) == 1 and set(datasets) != set(located):  # one folder, asked to be another dataset
            located = {d: Path(root) for d in datasets}
        located = {d: located.get(d, Path(root) / (_folder_name(d) or d)) for d in datasets}
    return [
        check_dataset(d, p, manifest.get(d) if d != "npz" else None, d in datasets)
        for d, p in located.items()
    ]


def report_json(root: Path, reports: list[DatasetReport]) -> dict:
    """The JSON of ``detgn data check --json``: ``root``, ``ok`` and one entry per dataset."""
    return {
        "root": str(root),
        "ok": not any(r.failed for r in reports),
        "datasets": {r.dataset: r.to_json() for r in reports},
    }
