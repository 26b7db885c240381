"""Shared fixtures and helpers: the real data folder (tests needing it skip with a reason when it is
absent), an isolated conversion cache per test session, and the small models and inputs that tests of
several rooms build.

Layout: the tests mirror the package. ``tests/<room>/test_<module>.py`` tests ``detgn.<room>.<module>``
and ``tests/test_<module>.py`` a top-level module (``test_api.py``: ``detgn/__init__.py``); a test lives
with the module whose behaviour it checks, whichever entry point it goes through.
``tests/bad_inputs/`` is the exception: the cross-cutting bad-input contract of issue 18, kept whole.
Every test folder is a package (``__init__.py``), so basenames may repeat (``data/test_windows.py``,
``train/test_windows.py``). A helper used by several test files lives in the ``conftest.py`` of the
narrowest folder above them all: here (``from conftest import tiny_model``) or in a room's own
(``from viz.conftest import N, T``); test files never import from one another.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from detgn.data.groups import GroupedMotion, link_skeleton
from detgn.data.motion import Motion
from detgn.data.windows import EvalWindows
from detgn.model.tgn import TGN, TGNConfig, preset
from detgn.skeleton import H36M_EVAL

SHARED_DATA = Path(os.environ.get("DETGN_DATA") or Path(__file__).resolve().parents[2] / "shared" / "data")
"""The real data: ``$DETGN_DATA`` (CI sets it), else ``../shared/data`` beside the clone."""
os.environ.setdefault("DETGN_DATA", str(SHARED_DATA))  # the dataset defaults find it, from any folder


def shared(subdir: str) -> Path:
    """``<SHARED_DATA>/<subdir>``, or skip the test with the reason."""
    path = SHARED_DATA / subdir
    if not path.is_dir():
        pytest.skip(f"real data not available: {path} is absent (it is present in CI)")
    return path


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    import os

    os.environ["DETGN_CACHE_DIR"] = str(tmp_path_factory.mktemp("detgn-cache"))


def tiny_train_config(root: Path, out: Path, **over):
    """A :class:`detgn.train.TrainConfig` (from flat settings, named as the flags) that trains in seconds:
    S1 walking, 2 members, 10 -> 10 frames, 2 epochs of 4 steps of 8 windows, validated on S11 walking
    ``srnn8``."""
    from detgn.train import TrainConfig

    base = dict(
        root=root, train_subjects=("S1",), val_subjects=("S11",), actions=("walking",), val_protocol="srnn8",
        input_frames=10, output_frames=10, members=2, batch_size=8, samples_per_epoch=32, epochs=2, out=out,
    )  # fmt: skip
    return TrainConfig.from_flat(**{**base, **over})


# ---- TGN configs -------------------------------------------------------------------------------------


def tiny_config(**over) -> TGNConfig:
    """A config that runs in milliseconds: the ``cpu`` preset narrowed to a 16-wide TCN and 2 attention
    heads of 8 features, 2 members, 4 joints (12 nodes), 10 -> 25 frames."""
    base = dict(tcn_width=16, gat_heads=2, gat_attention_features=8, members=2, human_nodes=12)
    return preset("cpu", **{**base, **over})


def preset_config(name: str, **over) -> TGNConfig:
    """The registered preset ``name`` (:data:`detgn.model.tgn.PRESETS`) with its widths, heads and blocks,
    on a small problem: 2 members, 4 joints (12 nodes), 10 -> 10 frames (the ``paper`` preset's 3 M
    parameters per member then still run in a fraction of a second)."""
    base = dict(members=2, human_nodes=12, output_frames=10)
    return preset(name, **{**base, **over})


# ---- the streaming predictor's tiny model and its input (realtime, ONNX, covariance heads) -----------

N, T, J, FPS = 6, 5, 4, 25.0
NAMES = ("hip", "knee", "ankle", "toe")


def tiny_model(context_joints: int = 0, members: int = 2, seed: int = 0, backbone: str = "tgn") -> TGN:
    """A small random TGN whose head is not zero (an untrained head forecasts zero velocity); with the
    ``mlp`` backbone its blocks are not the identity either."""
    cfg = TGNConfig(
        input_frames=N, output_frames=T, human_nodes=3 * J, context_nodes=3 * context_joints, members=members,
        gat_heads=2, gat_attention_features=8, tcn_width=16, tcn_blocks=2, dropout=0.2, spatial_dropout=0.2,
        backbone=backbone, mlp_blocks=3,
    )  # fmt: skip
    torch.manual_seed(seed)
    model = TGN(cfg)
    with torch.no_grad():
        model.fc_w.normal_(0.0, 0.05)
        for block in model.mlp.blocks if backbone == "mlp" else ():
            block.weight.normal_(0.0, 0.2)
    return model.eval()


def heads_model(members: int = 2, seed: int = 0, student_t: bool = False, backbone: str = "tgn") -> TGN:
    """A small random covariance-heads TGN with non-zero mean and covariance heads."""
    base = tiny_model(members=members, seed=seed, backbone=backbone)
    torch.manual_seed(seed)
    model = TGN(replace(base.cfg, covariance_heads=True, student_t=student_t))
    model.load_state_dict(base.state_dict(), strict=False)
    with torch.no_grad():
        model.fc_cov_w.normal_(0.0, 0.05)
        model.time_tril.add_(0.2 * torch.randn_like(model.time_tril))
    return model.eval()


def pose(t: float) -> np.ndarray:
    """``(J, 3)`` mm, linear in time: interpolation reproduces it exactly."""
    base = np.arange(J * 3, dtype=np.float64).reshape(J, 3) * 50.0
    return base + t * np.array([100.0, -40.0, 20.0])


def grid(n: int, start: float = 0.0, fps: float = FPS) -> list[float]:
    return [start + i / fps for i in range(n)]


# ---- synthetic motion: a recording of node groups, motion to evaluate on ------------------------------


def recording(frames: int = 40, fps: float = 30.0, units: str = "mm") -> GroupedMotion:
    """A detgn recording of two node groups, ``human`` (3 joints) and ``robot`` (3 links), random poses of
    about 100 ``units``."""
    rng = np.random.default_rng(0)
    human = link_skeleton("human", ["RShoulder", "RElbow", "RWrist"], [(0, 1), (1, 2)])
    robot = link_skeleton("robot", ["base", "elbow", "tool"], [(0, 1), (1, 2)])
    groups = {
        "human": Motion(rng.normal(size=(frames, 3, 3)).astype(np.float32) * 100, fps, units, human),
        "robot": Motion(rng.normal(size=(frames, 3, 3)).astype(np.float32) * 100, fps, units, robot),
    }
    return GroupedMotion(groups, "world, z up", {"subject": "P1"})


def linear_motion(frames=400, speed=2.0):
    """Every joint moves along x at ``speed`` mm per frame."""
    rest = H36M_EVAL.skeleton.rest_positions_mm()
    t = np.arange(frames, dtype=np.float64)[:, None, None]
    pos = rest[None] + t * np.array([speed, 0.0, 0.0])
    return Motion(pos.astype(np.float32), 25.0, "mm", H36M_EVAL.skeleton, {"action": "walking"})


def eval_windows(motion, n=10, t=25):
    """:class:`EvalWindows` of ``motion`` as the action ``walking``: every 7th window."""
    tw = EvalWindows("h36m", "all", ("S0",), n, t, 25.0, H36M_EVAL)
    tw.starts["walking"] = [(motion, np.arange(0, motion.num_frames - n - t + 1, 7))]
    return tw


def write_arm_takes(folder: Path, csv_every_other: bool = False) -> None:
    """Ten synthetic takes in ``folder``: a 3-joint human arm and a 2-link robot moving together (60
    frames at 30 fps, metres), as detgn-motion ``.npz`` files (every other one ``.csv`` if asked)."""
    from detgn.data.fileformat import write_recording
    from detgn.data.groups import GroupedMotion, link_skeleton
    from detgn.data.motion import Motion

    rng = np.random.default_rng(0)
    human = link_skeleton("human", ["RShoulder", "RElbow", "RWrist"], [(0, 1), (1, 2)])
    robot = link_skeleton("robot", ["base", "tool"], [(0, 1)])
    for i in range(10):
        walk = np.cumsum(rng.normal(scale=0.01, size=(60, 1, 3)), axis=0)
        groups = {
            "human": Motion((walk + rng.normal(size=(1, 3, 3))).astype(np.float32), 30.0, "m", human),
            "robot": Motion(
                (walk[:, :, ::-1] + rng.normal(size=(1, 2, 3))).astype(np.float32), 30.0, "m", robot
            ),
        }
        suffix = ".csv" if csv_every_other and i % 2 else ".npz"
        write_recording(folder / f"take{i:02d}{suffix}", GroupedMotion(groups, "world"))
