"""Training windows, the field's named test protocols, and the test windows of a dataset.

A dataset lays out its test windows as :class:`EvalWindows`
(:func:`detgn.data.datasets.test_windows`), the input of :func:`detgn.evaluate.evaluate`,
``detgn calibrate``, ``detgn viz`` and training's validation; :func:`motion_windows` gives every window
of one recording (``detgn viz --file``, the demo's clip), and :func:`thin_windows` an evenly spaced
subset of them.

Test protocols, all at 25 fps, for any observation length ``N`` and horizon ``T``:

- ``srnn8`` (LTD): per action, a fresh ``np.random.RandomState(1234567890)``; 4 times, draw
  ``idx1 = randint(16, frames1 - 150)`` then ``idx2 = randint(16, frames2 - 150)`` (sub-sequences 1
  and 2 alternating); each window is ``[idx + 50 - N, idx + 50 + T)``. 8 windows per action.
- ``mao256`` (HisRepItself, siMLPe, STS-GCN, EqMotion): the same sampler with 128 draws per
  sub-sequence, 256 windows per action; its first 4 draws per sub-sequence are ``srnn8``'s.
- ``all`` (PGBIG, MSR-GCN): every window ``[s, s + N + T)`` at stride 1 of each sub-sequence.

``srnn8`` and ``mao256`` need both sub-sequences of an action (the draws alternate); an action with
one missing is reported missing under them and evaluated under ``all``.

For CMU (no sub-sequence pairs) ``srnn8`` is LTD's CMU sampler: per file a fresh
``RandomState(1234567890)`` and 8 draws ``idx = randint(0, frames - 75)`` (``frames - 50 - T`` when
``T > 25``, so the window fits), window ``[idx + 50 - N, idx + 50 + T)``. ``mao256`` is not defined
for CMU and is refused.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from detgn.data.blocks import BLOCK_LAYOUTS, DEFAULT_BLOCK_LAYOUT, BlockLayout, BlockPart
from detgn.data.motion import DataError, Motion
from detgn.skeleton import EvalJoints

SRNN_SEED = 1234567890
PROTOCOLS = ("srnn8", "mao256", "all")
_DRAWS_PER_SUBSEQUENCE = {"srnn8": 4, "mao256": 128}


def srnn_draws(
    frames_1: int, frames_2: int, draws: int, sources: Mapping[int, str] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The SRNN sampler's raw indices for sub-sequences 1 and 2 (frame counts at 25 fps).

    Args:
        sources: the file of each sub-sequence (``{1: ..., 2: ...}``), named by the error of a too
            short one.
    Returns:
        ``(idx_1, idx_2)``, each ``(draws,)`` int64: ``randint(16, frames - 150)`` drawn alternately
        from one ``RandomState(1234567890)``.
    """
    for sub, n in ((1, frames_1), (2, frames_2)):
        if n - 150 <= 16:
            where = f"{sources[sub]}: " if sources and sub in sources else ""
            raise DataError(
                f"{where}sub-sequence {sub} of {n} frames is too short for the SRNN sampler (needs > 166)"
            )
    rng = np.random.RandomState(SRNN_SEED)
    idx = np.empty((2, draws), dtype=np.int64)
    for k in range(draws):
        idx[0, k] = rng.randint(16, frames_1 - 150)
        idx[1, k] = rng.randint(16, frames_2 - 150)
    return idx[0], idx[1]


def _check_fits(start: np.ndarray, length: int, frames: int, what: str) -> None:
    if len(start) and (start.min() < 0 or start.max() + length > frames):
        raise DataError(
            f"{what}: window [{start.min()}, {start.max() + length}) does not fit in {frames} frames"
        )


def h36m_protocol_starts(
    protocol: str,
    frames: dict[int, int],
    input_frames: int,
    output_frames: int,
    sources: Mapping[int, str] | None = None,
) -> dict[int, np.ndarray] | None:
    """Window start frames of one action under ``protocol``.

    Args:
        protocol: ``srnn8``, ``mao256`` or ``all``.
        frames: frame count (25 fps) per present sub-sequence, e.g. ``{1: 1200, 2: 1340}``.
        input_frames: ``N``, observed frames.
        output_frames: ``T``, forecast frames.
        sources: the file of each sub-sequence, named in the error when one is too short.
    Returns:
        ``{subsequence: (W,) start frames}`` (each window is ``[start, start + N + T)``), in the
        protocol's order, or ``None`` when the protocol cannot be applied because a sub-sequence is
        missing.
    """
    length = input_frames + output_frames
    if protocol == "all":
        out = {}
        for sub, n in sorted(frames.items()):
            out[sub] = np.arange(0, max(n - length + 1, 0), dtype=np.int64)
        return out
    if protocol not in _DRAWS_PER_SUBSEQUENCE:
        raise ValueError(f"unknown protocol {protocol!r}; choose from {PROTOCOLS}")
    if 1 not in frames or 2 not in frames:
        return None
    # idx is drawn in [16, frames - 151]: the window starts at >= 0 and ends inside the recording
    # for every draw only when N <= 66 and T <= 101
    if input_frames > 66 or output_frames > 101:
        raise DataError(
            f"the SRNN sampler supports N <= 66 and T <= 101, got N={input_frames}, T={output_frames}"
        )
    idx_1, idx_2 = srnn_draws(frames[1], frames[2], _DRAWS_PER_SUBSEQUENCE[protocol], sources)
    return {1: idx_1 + 50 - input_frames, 2: idx_2 + 50 - input_frames}


def cmu_protocol_starts(
    protocol: str, frames: int, input_frames: int, output_frames: int, source: str = "CMU file"
) -> np.ndarray:
    """Window start frames of one CMU file under ``protocol`` (``srnn8`` or ``all``); see module doc.
    ``source`` (the file) is named by the error of a file too short for ``srnn8``."""
    length = input_frames + output_frames
    if protocol == "all":
        return np.arange(0, max(frames - length + 1, 0), dtype=np.int64)
    if protocol != "srnn8":
        raise ValueError(f"protocol {protocol!r} is not defined for CMU; use 'srnn8' (LTD) or 'all'")
    high = frames - 50 - max(output_frames, 25)
    if high <= 0:
        raise DataError(f"{source}: {frames} frames, too short for the srnn8 sampler")
    rng = np.random.RandomState(SRNN_SEED)
    idx = np.array([rng.randint(0, high) for _ in range(8)], dtype=np.int64)
    starts = idx + 50 - input_frames
    _check_fits(starts, length, frames, source)
    return starts


def training_starts(frames: int, length: int, stride: int = 1) -> np.ndarray:
    """Start frames of all windows of ``length`` frames at ``stride`` inside ``frames`` frames."""
    if stride < 1:
        raise ValueError("stride must be >= 1")
    return np.arange(0, max(frames - length + 1, 0), stride, dtype=np.int64)


def gather_windows(positions: np.ndarray, starts: np.ndarray, length: int) -> np.ndarray:
    """``(W, length, J, 3)`` windows of a ``(frames, J, 3)`` motion (a copy; no invented frames)."""
    idx = starts[:, None] + np.arange(length)[None, :]  # (W, length)
    if len(starts) and idx.max() >= len(positions):
        raise DataError(f"window ends at frame {idx.max()} beyond the motion's {len(positions)} frames")
    return positions[idx]


@dataclass
class EvalWindows:
    """The windows of one protocol, grouped by action, drawn on demand from the loaded motions.

    Attributes:
        starts: ``{action: [(motion, (W,) start frames), ...]}``; each window is
            ``[start, start + input_frames + output_frames)`` of the motion (mm).
        missing: actions that could not be evaluated as the protocol requires (``S7/discussion``
            style when several subjects are requested).
        missing_files: every requested file that was absent (node-group datasets: or invalid, or too
            short for one window).
        skipped: node-group datasets: one line saying which files were left out and why.
        context_joints: node-group datasets: the windows carry this many context joints (partner, robot)
            after the full skeleton's joints; fed to forecasters that take context (see :meth:`split`).
        input_groups: node-group datasets: the target group, then the context groups.
        blocks: the time blocks the windows were restricted to (:meth:`in_blocks`), in ``block_layout``.
    """

    dataset: str
    protocol: str
    subjects: tuple[str, ...]
    input_frames: int
    output_frames: int
    fps: float
    eval_joints: EvalJoints
    starts: dict[str, list[tuple[Motion, np.ndarray]]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    missing_files: list[str] = field(default_factory=list)
    skipped: str = ""
    context_joints: int = 0
    input_groups: tuple[str, ...] = ()
    blocks: BlockPart = "all"
    block_layout: BlockLayout = DEFAULT_BLOCK_LAYOUT

    def windows(self, action: str) -> np.ndarray:
        """``(W, N + T, J_full + context_joints, 3)`` float32 windows of ``action``, mm, protocol order."""
        length = self.input_frames + self.output_frames
        parts = [gather_windows(m.positions, s, length) for m, s in self.starts.get(action, [])]
        if not parts:
            joints = self.eval_joints.skeleton.num_joints + self.context_joints
            return np.zeros((0, length, joints, 3), np.float32)
        return np.concatenate(parts)

    def split(self, chunk: np.ndarray, context_joints: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """What a forecaster sees and what it is scored against.

        Args:
            chunk: ``(B, N + T, J_full + self.context_joints, 3)`` windows (from :meth:`windows`).
            context_joints: the forecaster's context joints: 0 (it sees the predicted joints only) or
                ``self.context_joints`` (the context joints follow the predicted ones).
        Returns:
            ``observed`` ``(B, N, J_pred [+ context_joints], 3)`` and ``future`` ``(B, T, J_full, 3)``, mm.
        """
        if context_joints not in (0, self.context_joints):
            raise ValueError(
                f"the forecaster takes {context_joints} context joints; these windows carry "
                f"{self.context_joints} (groups {'+'.join(self.input_groups) or 'none'}): evaluate with "
                "the groups it was trained on"
            )
        n, j = self.input_frames, self.eval_joints.skeleton.num_joints
        observed = chunk[:, :n, list(self.eval_joints.predicted)]
        if context_joints:
            observed = np.concatenate([observed, chunk[:, :n, j:]], axis=2)
        return observed, chunk[:, n:, :j]

    def folds(self, action: str) -> np.ndarray:
        """``(W,)`` 0/1 fold of each window of ``action``: parity of its recording's sub-sequence."""
        parts = [
            np.full(len(s), int(m.meta.get("fold", m.meta.get("subsequence", 0))) % 2)
            for m, s in self.starts.get(action, [])
        ]
        return np.concatenate(parts) if parts else np.zeros(0, int)

    def counts(self) -> dict[str, int]:
        return {a: int(sum(len(s) for _, s in v)) for a, v in self.starts.items()}

    def in_blocks(self, part: BlockPart, layout: BlockLayout = DEFAULT_BLOCK_LAYOUT) -> EvalWindows:
        """These windows restricted to ``part``'s time blocks in ``layout``
        (:data:`~detgn.data.blocks.BLOCK_LAYOUTS`); actions left with no window are dropped. ``all``:
        unchanged."""
        if part == "all":
            return self
        length, blocks = self.input_frames + self.output_frames, BLOCK_LAYOUTS[layout]
        kept: dict[str, list[tuple[Motion, np.ndarray]]] = {}
        for action, pairs in self.starts.items():
            chosen = [(m, blocks.select(s, length, part, m.meta.get("source"))) for m, s in pairs]
            if chosen := [(m, s) for m, s in chosen if len(s)]:
                kept[action] = chosen
        return replace(self, starts=kept, blocks=part, block_layout=layout)


def motion_windows(
    motion: Motion,
    eval_joints: EvalJoints,
    input_frames: int,
    output_frames: int,
    label: str,
    *,
    context_joints: int = 0,
    input_groups: tuple[str, ...] = (),
) -> EvalWindows:
    """Every window (stride 1, protocol ``all``) of one recording, as :class:`EvalWindows` of one
    action ``label``; the "subject" is the file's name without extensions (e.g. ``walking_5``).

    Args:
        motion: ``(frames, J_full + context_joints, 3)`` mm: the target's full skeleton, then (node-group
            recordings, :meth:`detgn.data.groups.GroupedMotion.stacked`) the context groups' joints.
        context_joints: how many context joints follow the target's (:attr:`EvalWindows.context_joints`).
        input_groups: the target group, then the context groups (:attr:`EvalWindows.input_groups`).
    """
    where = motion.meta.get("source", label)
    if motion.units != "mm":
        raise ValueError(f"{where}: positions in {motion.units}; expected mm")
    expected = eval_joints.skeleton.num_joints + context_joints
    if motion.skeleton.num_joints != expected:
        context = f" and {context_joints} context joints" if context_joints else ""
        raise ValueError(
            f"{where}: {motion.skeleton.num_joints} joints, the model's data has "
            f"{eval_joints.skeleton.num_joints} ({eval_joints.skeleton.name}){context}"
        )
    starts = cmu_protocol_starts("all", motion.num_frames, input_frames, output_frames)
    if not len(starts):
        raise ValueError(
            f"{where}: {motion.num_frames} frames, a window needs {input_frames + output_frames}"
        )
    tw = EvalWindows(
        dataset=str(motion.meta.get("dataset", "file")), protocol="all", subjects=(_stem(motion, label),),
        input_frames=input_frames, output_frames=output_frames, fps=motion.fps, eval_joints=eval_joints,
        context_joints=context_joints, input_groups=input_groups,
    )  # fmt: skip
    tw.starts[label] = [(motion, starts)]
    return tw


def _stem(motion: Motion, default: str) -> str:
    source = motion.meta.get("source")
    return Path(str(source)).name.split(".")[0] if source else default


def thin_windows(tw: EvalWindows, max_windows: int) -> EvalWindows:
    """At most ``max_windows`` windows in all, evenly spaced within each recording (all if fewer)."""
    total = sum(len(s) for v in tw.starts.values() for _, s in v)
    if total <= max_windows:
        return tw
    keep = max_windows / total
    starts = {
        a: [(m, s[np.unique(np.linspace(0, len(s) - 1, max(1, round(len(s) * keep))).round().astype(int))])
            for m, s in v]
        for a, v in tw.starts.items()
    }  # fmt: skip
    return replace(tw, starts=starts)


def moving_window(tw: EvalWindows, action: str) -> int:
    """The window ``detgn viz`` draws by default: the index into ``tw.windows(action)`` of the window whose
    forecast horizon moves most, by the mean path length (mm) of the predicted joints from the last
    observed frame to the last forecast frame (the first of equals). A recording's first window is often
    a person standing still (Human3.6M's T-pose), which shows nothing of the forecast."""
    n, t = tw.input_frames, tw.output_frames
    pred = list(tw.eval_joints.predicted)
    scores = []
    for motion, starts in tw.starts.get(action, []):
        x = motion.positions[:, pred].astype(np.float64)
        step = np.linalg.norm(np.diff(x, axis=0), axis=-1).mean(axis=1)  # (frames - 1,) mm per frame
        path = np.concatenate([[0.0], np.cumsum(step)])  # path[f]: mm travelled from frame 0 to frame f
        scores.append(path[starts + n + t - 1] - path[starts + n - 1])
    if not scores or not sum(len(s) for s in scores):
        raise ValueError(f"no {action} windows to draw")
    return int(np.argmax(np.concatenate(scores)))
