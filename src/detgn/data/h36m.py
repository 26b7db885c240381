"""Human3.6M exp-map release (``S{n}/{action}_{1,2}.txt[.gz]``, 50 fps) to 25 fps positions in mm, and
the dataset ``h36m`` (:class:`Human36M`)."""

from __future__ import annotations

import itertools
from pathlib import Path

from tqdm import tqdm

from detgn.data.datasets import DatasetDefaults, WindowSpec
from detgn.data.expmap import ExpmapRelease, load_expmap_motion
from detgn.data.motion import Motion, SkippedFiles
from detgn.data.textio import text_file
from detgn.data.windows import EvalWindows, h36m_protocol_starts
from detgn.skeleton import H36M_EVAL, skeleton

H36M_ACTIONS = (
    "walking", "eating", "smoking", "discussion", "directions", "greeting", "phoning", "posing",
    "purchases", "sitting", "sittingdown", "takingphoto", "waiting", "walkingdog", "walkingtogether",
)  # fmt: skip
"""The 15 actions, in the literature's table order."""

H36M_TRAIN_SUBJECTS = ("S1", "S6", "S7", "S8", "S9")
H36M_VALIDATION_SUBJECTS = ("S11",)
H36M_TEST_SUBJECTS = ("S5",)
H36M_SUBJECTS = tuple(
    sorted((*H36M_TRAIN_SUBJECTS, *H36M_VALIDATION_SUBJECTS, *H36M_TEST_SUBJECTS), key=lambda s: int(s[1:]))
)
"""The Human3.6M subjects with released motion (S2, S3, S4 have none)."""
SOURCE_FPS = 50.0
SUBSAMPLE = 2  # keep every 2nd frame: 50 fps -> 25 fps


def subject_name(subject: str | int) -> str:
    """``"S11"`` for ``11``, ``"11"`` or ``"S11"``."""
    s = str(subject)
    return s if s.upper().startswith("S") else f"S{s}"


def h36m_file(root: Path, subject: str | int, action: str, subsequence: int) -> Path | None:
    """The file for one recording (:func:`~detgn.data.textio.text_file`), or ``None`` if absent."""
    return text_file(Path(root) / subject_name(subject) / f"{action}_{subsequence}")


def load_h36m_file(path: Path, use_cache: bool = True) -> Motion:
    """One Human3.6M exp-map file as 25 fps, 32-joint positions in mm with global motion removed.

    Args:
        path: ``.../S{n}/{action}_{k}.txt[.gz]``; subject, action and sub-sequence are read from it.
        use_cache: use the conversion cache (:mod:`detgn.data.cache`).
    Returns:
        :class:`Motion` with ``positions`` ``(T, 32, 3)`` float32 mm at 25 fps.
    """
    path = Path(path)
    stem = path.name.split(".")[0]
    action, _, sub = stem.rpartition("_")
    meta = {"subject": path.parent.name, "action": action, "subsequence": int(sub) if sub.isdigit() else sub}
    return load_expmap_motion(
        path, "h36m", skeleton("h36m32"), SUBSAMPLE, SOURCE_FPS / SUBSAMPLE, meta, use_cache
    )


def load_h36m(
    root: Path,
    subjects: tuple[str | int, ...] = H36M_TRAIN_SUBJECTS,
    actions: tuple[str, ...] = H36M_ACTIONS,
    subsequences: tuple[int, ...] = (1, 2),
    use_cache: bool = True,
) -> tuple[list[Motion], SkippedFiles]:
    """Load every requested (subject, action, sub-sequence), in that order. Shows a progress bar (a cold
    cache parses and converts every file).

    Returns:
        ``(motions, skipped)``: ``skipped.absent`` lists the requested files that do not exist (skipped,
        never invented).
    """
    motions, absent = [], []
    keys = list(itertools.product(subjects, actions, subsequences))
    for subject, action, sub in tqdm(keys, desc="load h36m", unit="file", leave=False):
        path = h36m_file(root, subject, action, sub)
        if path is None:
            absent.append(Path(root) / subject_name(subject) / f"{action}_{sub}.txt.gz")
            continue
        motions.append(load_h36m_file(path, use_cache))
    return motions, SkippedFiles(absent)


class Human36M(ExpmapRelease):
    """Human3.6M (``h36m``): a part is a subject; train S1 S6 S7 S8 S9, validate and evaluate on S11 (S5,
    the test subject, only when asked for: ``--subjects S5``), protocol ``mao256``; 22 predicted joints
    (:data:`~detgn.skeleton.H36M_EVAL`)."""

    name = "h36m"
    defaults = DatasetDefaults(
        "h36m",
        H36M_TRAIN_SUBJECTS,
        H36M_VALIDATION_SUBJECTS,
        H36M_VALIDATION_SUBJECTS,
        "mao256",
    )
    actions = H36M_ACTIONS
    joints = H36M_EVAL
    fps = SOURCE_FPS / SUBSAMPLE

    read_parts = staticmethod(load_h36m)
    read_file = staticmethod(load_h36m_file)

    def check_parts(self, flag: str, parts: tuple[str, ...], root: Path) -> None:
        """Subjects must be ones with released motion (:data:`H36M_SUBJECTS`)."""
        unknown = [s for s in parts if s not in H36M_SUBJECTS]
        if unknown:
            known = ", ".join(H36M_SUBJECTS)
            raise ValueError(f"{flag} {' '.join(unknown)}: not a Human3.6M subject ({known})")

    def test_windows(self, root: Path, parts: tuple[str, ...], spec: WindowSpec) -> EvalWindows:
        """Per action and subject, the windows of ``spec.protocol`` over both sub-sequences
        (:func:`~detgn.data.windows.h36m_protocol_starts`); an action lacking one is ``missing``
        (``S7/discussion`` when several subjects are asked for). ``spec.task`` and ``spec.stride`` do
        not apply."""
        protocol, n, t = spec.protocol, spec.input_frames, spec.output_frames
        subjects = tuple(subject_name(s) for s in parts)
        actions = spec.actions or self.actions
        motions, absent = self.motions(root, subjects, actions)
        tw = EvalWindows(self.name, protocol, subjects, n, t, self.fps, self.joints)
        tw.missing_files = [str(p) for p in absent]
        by_key = {(m.meta["subject"], m.meta["action"], m.meta["subsequence"]): m for m in motions}
        for action in actions:
            for subject in subjects:
                subs = {k: by_key[(subject, action, k)] for k in (1, 2) if (subject, action, k) in by_key}
                frames = {k: m.num_frames for k, m in subs.items()}
                sources = {k: str(m.meta["source"]) for k, m in subs.items()}
                starts = h36m_protocol_starts(protocol, frames, n, t, sources) if subs else None
                if starts is None:
                    tw.missing.append(action if len(subjects) == 1 else f"{subject}/{action}")
                    continue
                tw.starts.setdefault(action, []).extend((subs[k], s) for k, s in starts.items())
        return tw.in_blocks(spec.blocks, spec.block_layout)
