"""CMU mocap exp-map release of ConvSeq2Seq / LTD (``{split}/{action}/{action}_{i}.txt[.gz]``).

38-joint forward kinematics with the same conventions as Human3.6M: every 2nd frame kept, global
translation and rotation zeroed, positions in the release's mm scale (LTD's offsets x 70). The field
reports these as 25 fps after subsampling; the capture rate of the release files is not documented.

The dataset ``cmu`` is :class:`CMUMocap`.
"""

from __future__ import annotations

import re
from pathlib import Path

from tqdm import tqdm

from detgn.data.datasets import DatasetDefaults, WindowSpec
from detgn.data.expmap import ExpmapRelease, load_expmap_motion
from detgn.data.motion import Motion, SkippedFiles
from detgn.data.windows import EvalWindows, cmu_protocol_starts
from detgn.skeleton import CMU_EVAL, skeleton

CMU_ACTIONS = (
    "basketball", "basketball_signal", "directing_traffic", "jumping", "running", "soccer", "walking",
    "washwindow",
)  # fmt: skip
"""The 8 actions of the LTD CMU benchmark, in its table order."""

SUBSAMPLE = 2
FPS = 25.0
_INDEX = re.compile(r"_(\d+)\.txt(\.gz)?$")


def load_cmu_file(path: Path, use_cache: bool = True) -> Motion:
    """One CMU exp-map file as ``(T, 38, 3)`` float32 positions (mm scale) at 25 fps."""
    path = Path(path)
    match = _INDEX.search(path.name)
    meta = {
        "subject": path.parent.parent.name,  # the split folder ("train" / "test")
        "action": path.parent.name,
        "subsequence": int(match.group(1)) if match else path.name,
    }
    return load_expmap_motion(path, "cmu", skeleton("cmu38"), SUBSAMPLE, FPS, meta, use_cache)


def cmu_files(root: Path, split: str, action: str) -> tuple[list[Path], list[Path]]:
    """Files of one action, ordered by index, and the gaps in the numbering (reported as missing).

    A missing action folder is reported as missing as a whole. Files missing after the highest
    present index cannot be detected from the folder.
    """
    folder = Path(root) / split / action
    if not folder.is_dir():
        return [], [folder]
    found: dict[int, Path] = {}
    name = re.compile(rf"{re.escape(action)}_(\d+)\.txt(\.gz)?")
    for path in folder.iterdir():
        match = name.fullmatch(path.name)
        if match:
            index = int(match.group(1))
            if index not in found or path.suffix == ".gz":  # .txt.gz over .txt (detgn.data.textio)
                found[index] = path
    present = [found[i] for i in sorted(found)]
    gaps = [folder / f"{action}_{i}.txt.gz" for i in range(1, max(found, default=0)) if i not in found]
    return present, gaps


def load_cmu(
    root: Path,
    splits: tuple[str, ...] = ("train",),
    actions: tuple[str, ...] = CMU_ACTIONS,
    use_cache: bool = True,
) -> tuple[list[Motion], SkippedFiles]:
    """Load every file of the requested splits and actions, in that order. Shows a progress bar (a cold
    cache parses and converts every file).

    Returns:
        ``(motions, skipped)``: ``skipped.absent`` lists the gaps in the numbering and absent actions.
    """
    present, absent = [], []
    for split in splits:
        for action in actions:
            files, gaps = cmu_files(root, split, action)
            present += files
            absent += gaps
    motions = [load_cmu_file(p, use_cache) for p in tqdm(present, desc="load cmu", unit="file", leave=False)]
    return motions, SkippedFiles(absent)


class CMUMocap(ExpmapRelease):
    """CMU (``cmu``): a part is a split folder; train on ``train``, validate and evaluate on ``test`` (the
    release has no validation split; ``experiments/cmu_split.py`` makes one: ``--val-subjects val``), protocol
    ``srnn8`` (LTD's CMU protocol; ``mao256`` is not defined for CMU); 25 predicted joints
    (:data:`~detgn.skeleton.CMU_EVAL`)."""

    name = "cmu"
    defaults = DatasetDefaults("cmu", ("train",), ("test",), ("test",), "srnn8")
    actions = CMU_ACTIONS
    joints = CMU_EVAL
    fps = FPS

    read_parts = staticmethod(load_cmu)
    read_file = staticmethod(load_cmu_file)

    def check_parts(self, flag: str, parts: tuple[str, ...], root: Path) -> None:
        """The split folders must exist under ``root``."""
        absent = [s for s in parts if not (Path(root) / s).is_dir()]
        if absent:
            raise ValueError(f"{flag} {' '.join(absent)}: no such split folder under {root}")

    def test_windows(self, root: Path, parts: tuple[str, ...], spec: WindowSpec) -> EvalWindows:
        """Per action, the windows of ``spec.protocol`` in each of its files
        (:func:`~detgn.data.windows.cmu_protocol_starts`); an action without files is ``missing``.
        ``spec.task`` and ``spec.stride`` do not apply."""
        protocol, n, t = spec.protocol, spec.input_frames, spec.output_frames
        actions = spec.actions or self.actions
        motions, absent = self.motions(root, parts, actions)
        tw = EvalWindows(self.name, protocol, parts, n, t, self.fps, self.joints)
        tw.missing_files = [str(p) for p in absent]
        for action in actions:
            files = [m for m in motions if m.meta["action"] == action]
            if not files:
                tw.missing.append(action)
                continue
            tw.starts[action] = [
                (m, cmu_protocol_starts(protocol, m.num_frames, n, t, str(m.meta["source"]))) for m in files
            ]
        return tw.in_blocks(spec.blocks, spec.block_layout)
