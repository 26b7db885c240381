"""Every verb's configuration, as torch-free dataclasses from which detgn.cli builds each ``--help``;
TrainConfig is resolved once into the ResolvedTrainConfig that detgn.train takes."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, cast

import tyro

from detgn.data.blocks import DEFAULT_BLOCK_LAYOUT, BlockLayout, BlockPart
from detgn.data.datasets import GroupTask, get_dataset, task_for_model
from detgn.viz.options import VizOptions

if TYPE_CHECKING:
    from detgn.data.defaults import DataSelection, Role

# written out: a type checker reads no computed Literal (tests/data/test_datasets.py checks it is BUILTIN's)
DatasetName = Literal["h36m", "cmu", "handover", "icl", "npz"]
"""A ``--dataset`` value: a dataset of detgn.data.datasets.BUILTIN, in its order."""

Backend = Literal["auto", "torch", "torch-bf16", "torch-compile", "torch-compile-bf16", "onnx"]
"""A Predictor backend (PredictorConfig.backend)."""
BACKENDS: tuple[str, ...] = ("auto", "torch", "torch-bf16", "torch-compile", "torch-compile-bf16", "onnx")

ONLINE_STEP = 0.05
"""The default step of the online calibration's log factors, chosen on validation data."""

Device = Literal["auto", "cpu", "cuda"]
"""A ``--device`` value; resolve_device also takes ``cuda:N``."""

ProtocolName = Literal["srnn8", "mao256", "all"]
"""A test protocol: srnn8 (8 windows per action, LTD), mao256 (256 per action, HisRepItself) or all."""


def resolve_device(name: str) -> str:
    """The torch device ``name`` (a Device, or ``cuda:N``) stands for: ``auto`` is ``cuda`` when torch
    finds one, else ``cpu``. ``ValueError`` naming ``--device``: an unknown name, or CUDA where there is
    none."""
    import torch  # on call: the configs stay torch-free

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    kind, colon, index = name.partition(":")
    if kind not in ("cpu", "cuda") or (colon and not (kind == "cuda" and index.isdigit())):
        raise ValueError(f"--device {name}: not a device (auto, cpu, cuda or cuda:N)")
    if kind == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {name}: torch finds no CUDA device here; use --device cpu or auto")
    if colon and int(index) >= torch.cuda.device_count():
        raise ValueError(f"--device {name}: torch finds {torch.cuda.device_count()} CUDA device(s)")
    return name


@dataclass(frozen=True)
class DeviceOption:
    """The ``device`` of every config that runs the network (keyword-only: it may precede required fields)."""

    device: Device = field(default="auto", kw_only=True)
    """Where the network runs: auto (CUDA when torch finds it, else the CPU), cpu or cuda."""


@dataclass(frozen=True)
class DataConfig:
    """The recordings a verb reads: each setting left at None takes the dataset's default for the role."""

    dataset: DatasetName = "h36m"
    """Dataset format of --root (handover, icl, npz: node-group datasets; --subjects: split parts)."""
    root: Path | None = None
    """Dataset folder (default: the dataset's subfolder, e.g. h36m or icl_assembly, of $DETGN_DATA, else of
    ./data; npz: required)."""
    subjects: tuple[str, ...] | None = None
    """Subjects, CMU split folders or split parts (default: Human3.6M S11, CMU test, node-group datasets
    test for eval and val for calibrate)."""
    protocol: ProtocolName | None = None
    """srnn8: 8 windows per action; mao256: 256 per action; all: every window (default: Human3.6M mao256,
    CMU srnn8, node-group datasets all)."""
    actions: tuple[str, ...] = ()  # Only these actions (default: all of the dataset's).
    blocks: BlockPart = "all"
    """Only the windows in these 16 s time blocks (1 in 10 held out for heads, 1 in 10 for calibration)."""
    block_layout: BlockLayout = DEFAULT_BLOCK_LAYOUT
    """The time blocks' layout, the one the model was trained with (1in20: 1 in 20 held out for each)."""

    def select(self, role: Role) -> DataSelection:
        """The folder, subjects and protocol, the defaults for ``role`` filled in, checked (``ValueError``
        naming ``--root`` or ``--subjects``)."""
        from detgn.data.defaults import select_data

        return select_data(self.dataset, self.root, self.subjects, self.protocol, role)


@dataclass(frozen=True)
class TaskConfig:
    """Node-group datasets: the groups a model's windows hold and how the recordings are prepared."""

    target: str = ""
    """Node-group datasets: the forecast group (default: the model's, else the dataset's, e.g. human)."""
    context: tuple[str, ...] | None = None
    """Node-group datasets: groups observed as extra input nodes, e.g. giver robot (default: the model's)."""
    fps: float | None = None
    """Node-group datasets: resample to this rate, linear in time (default: the model's, else 25; 0: keep)."""
    split_seed: int | None = None
    """Node-group datasets: seed of the train/val/test split (default: the model's, else 0)."""

    def flags(self) -> dict[str, object]:
        """``{flag: value}`` of the fields, for detgn.checks.group_flags."""
        return {"--target": self.target, "--context": self.context, "--fps": self.fps,
                "--split-seed": self.split_seed}  # fmt: skip

    def for_model(self, info: dict | None) -> GroupTask:
        """The task of a model with weights-file ``info`` (None: a baseline or a model to train), the given
        fields overriding its own."""
        return task_for_model(info, self.target, self.context, self.fps, self.split_seed)


@dataclass(frozen=True)
class TrainDataConfig:
    """The recordings ``detgn train`` trains and validates on (None: the dataset's default)."""

    dataset: DatasetName = "h36m"  # Dataset format of --root (handover, icl, npz: node-group datasets).
    root: Path | None = None
    """Dataset folder (default: the dataset's subfolder of $DETGN_DATA, else of ./data; npz: required)."""
    train_subjects: tuple[str, ...] | None = None
    """Training subjects (default: Human3.6M S1 S6 S7 S8 S9, CMU train, node-group split part train)."""
    val_subjects: tuple[str, ...] | None = None
    """Validation subjects for early stopping and model selection, never the test subject (default:
    Human3.6M S11, CMU test, node-group split part val)."""
    val_protocol: ProtocolName | None = None
    """Validation windows (default: Human3.6M mao256, CMU srnn8; node-group datasets: all)."""
    actions: tuple[str, ...] = ()  # Train and validate on these actions only (default: all of the dataset's).
    blocks: BlockPart = "all"
    """Train on these time blocks: train (for the means), heads (for --heads-from: errors the means did not
    train on) or all. Validation windows are never cut."""
    stride: int = 1  # Frame step between training windows.
    val_stride: int = 1  # Node-group datasets: step between validation windows (1: every window).
    balance: Literal["windows", "actions"] = "windows"  # Draw every window equally often, or every action.
    block_layout: BlockLayout = DEFAULT_BLOCK_LAYOUT
    """The time blocks' layout (1in20: 1 in 20 held out for the heads and 1 in 20 for the calibration, means
    windows across the edges of train blocks kept); a model's means, heads and calibration use one."""

    def training(self) -> DataConfig:
        """The training recordings as a DataConfig (subjects: ``train_subjects``)."""
        return DataConfig(self.dataset, self.root, self.train_subjects, self.val_protocol, self.actions,
                          self.blocks, self.block_layout)  # fmt: skip

    def validation(self) -> DataConfig:
        """The validation recordings as a DataConfig (subjects: ``val_subjects``; every block)."""
        return DataConfig(self.dataset, self.root, self.val_subjects, self.val_protocol, self.actions)


@dataclass(frozen=True)
class ResolvedTrainData:
    """TrainDataConfig's settings, in its order, the dataset's defaults filled in."""

    dataset: DatasetName
    root: Path
    train_subjects: tuple[str, ...]
    val_subjects: tuple[str, ...]
    val_protocol: ProtocolName
    actions: tuple[str, ...]
    blocks: BlockPart
    stride: int
    val_stride: int
    balance: Literal["windows", "actions"] = "windows"
    block_layout: BlockLayout = DEFAULT_BLOCK_LAYOUT


@dataclass(frozen=True)
class ModelOptions:
    """The ensemble ``detgn train`` builds: its shape, architecture and uncertainty."""

    input_frames: int = 10  # N, observed frames (25 fps).
    output_frames: int = 25  # T, forecast frames (25 fps).
    preset: Literal["paper", "cpu", "realtime", "mlp"] = "cpu"
    """Architecture: paper, cpu and realtime are TGNs; mlp is the siMLPe-style backbone."""
    width: int = 0  # Override the preset's trunk width (TCN channels; mlp features; 0: the preset's).
    mlp_blocks: int = 0  # mlp preset: override its number of temporal blocks (0: the preset's).
    velocity_input: bool = False  # Feed the trunk frame-to-frame velocities beside the positions.
    short_branch: int = 0  # A linear short-term branch: the last K observed frames to the future (0: none).
    members: int = 3  # M, ensemble members trained together.
    member: int | None = None
    """Train only member k (an independent job); assemble members with `detgn assemble`."""
    uncertainty: Literal["heads", "paper"] = "heads"
    """heads: every member also predicts its error covariance (per frame and joint, correlated over time),
    trained by the NLL (--tails); paper: DE-TGN as published, MPJPE only, uncertainty from the members' and
    MC-dropout spread."""
    tails: Literal["gaussian", "student"] = "student"
    """heads: each member's error distribution: Student-t (learned degrees of freedom) or Gaussian."""
    heads_from: str = ""
    """Fit covariance heads onto this paper-mode ensemble (run folder, weights file or shipped name): only
    the heads train; its architecture and members are used (--preset, --members ignored)."""
    dropout: float | None = None  # Override the preset's GAT and TCN dropout rates.


@dataclass(frozen=True)
class OptimConfig:
    """What ``detgn train`` minimises, and how: losses, the Adam schedule, batches, augmentation, epochs."""

    nll_weight: float = 1.0  # heads: weight of the NLL (nats per joint and frame) against the MPJPE (metres).
    dof_lr_scale: float = 30.0
    """Student-t heads: learning rate of the degrees of freedom, times --lr (at --lr Adam would barely move
    them from 6)."""
    nll_mean_gradient: bool = False
    """heads: let the NLL's gradient reach the mean and the shared network (off: MPJPE alone)."""
    batch_size: int = 32  # Windows per member per step (paper: 32).
    epochs: int = 100  # Maximum epochs (paper: up to 400, or convergence).
    samples_per_epoch: int = 0  # Windows per member per epoch, a random subset of all (0: every window).
    lr: float = 1e-3  # Adam learning rate.
    lr_decay: float = 0.96  # Learning-rate factor after every epoch (schedule exponential).
    schedule: Literal["exponential", "cosine"] = "exponential"
    """After the warm-up: exponential (times lr_decay every epoch) or cosine from lr to 0 over the run (a
    resume that changes --epochs changes it)."""
    warmup_steps: int = 0
    """Raise the learning rate linearly from lr / warmup_steps to lr over the first steps."""
    velocity_weight: float = 0.0
    """Weight of the velocity loss (L2 error of each joint's step per frame, m) against the MPJPE."""
    horizon_decay: float = 0.5
    """Weight future frame t = 1..T of the losses by t^-horizon_decay, to mean 1 (0: all alike)."""
    augment: tuple[Literal["mirror", "reverse", "rotate"], ...] = ()
    """Random per-window transforms: mirror (left/right swapped, p 1/2), reverse (played backwards, p 1/2),
    rotate (about the vertical axis, uniform)."""
    patience: int = 10  # Stop after this many epochs without a validation improvement of any member.


@dataclass(frozen=True)
class RunConfig(DeviceOption):
    """Where and how a ``detgn train`` run executes: its folder, device, processes, seed and budgets."""

    bf16: bool = False
    """bf16 autocast on the --device (CPU: AMX where it has it; CUDA); weights and optimiser stay fp32."""
    compile: bool = False
    """torch.compile the forward pass and loss: minutes to compile at every (resumed) start, then faster
    steps (its dropout masks differ from the eager run's)."""
    seed: int = 0  # Seed of initialisation, data order and dropout.
    threads: int = 0
    """torch threads (0: torch's default; several CPU processes: each its share of the cores)."""
    nproc: int = 1
    """Data-parallel processes on this machine (gloo on the CPU, NCCL one GPU each), splitting every batch:
    the run computes what one process would."""
    max_steps: int = 0  # Stop after this many optimiser steps in total (0: no limit); for smoke tests.
    max_minutes: float = 0.0
    """Stop after the epoch at which training time, summed over resumes and validation excluded, reaches
    this (0: no limit)."""
    out: Path | None = None
    """Run folder: config.json, metrics.csv, last and best.safetensors (default: runs/DATASET-N-T)."""
    resume: bool = False  # Continue from out/last.safetensors (and complete the outputs of its last epoch).
    overwrite: bool = False  # Train into --out even if it holds a run (its files are replaced).


_TRAIN_GROUPS: dict[str, type] = {
    "data": TrainDataConfig, "task": TaskConfig, "model": ModelOptions, "optim": OptimConfig, "run": RunConfig
}  # fmt: skip
"""TrainConfig's groups and their dataclasses."""


@dataclass(frozen=True)
class TrainConfig:
    """Train a DE-TGN ensemble."""

    data: Annotated[TrainDataConfig, tyro.conf.OmitArgPrefixes] = TrainDataConfig()
    """The training and validation recordings."""
    task: Annotated[TaskConfig, tyro.conf.OmitArgPrefixes] = TaskConfig()
    """Node-group datasets: the groups, rate and split of the windows."""
    model: Annotated[ModelOptions, tyro.conf.OmitArgPrefixes] = ModelOptions()  # The ensemble to train.
    optim: Annotated[OptimConfig, tyro.conf.OmitArgPrefixes] = OptimConfig()  # Losses, optimiser and epochs.
    run: Annotated[RunConfig, tyro.conf.OmitArgPrefixes] = RunConfig()
    """The run folder, device, processes and budgets."""

    @classmethod
    def from_flat(cls, **settings: object) -> TrainConfig:
        """The config of flat settings named as the flags are (config.json's ``train`` object, the
        checkpoint's); ``ValueError`` names a setting no group has."""
        groups: dict[str, dict[str, object]] = {name: {} for name in _TRAIN_GROUPS}
        owner = {f.name: g for g, kind in _TRAIN_GROUPS.items() for f in fields(kind)}
        for key, value in settings.items():
            if key not in owner:
                raise ValueError(f"{key}: not a detgn train setting")
            groups[owner[key]][key] = tuple(value) if isinstance(value, list) else value
        for group, key in (("data", "root"), ("run", "out")):
            if groups[group].get(key) is not None:
                groups[group][key] = Path(str(groups[group][key]))
        return cls(**{g: _TRAIN_GROUPS[g](**kw) for g, kw in groups.items()})

    def resolve(self) -> ResolvedTrainConfig:
        """This config with every setting left at None filled in (the dataset's data, ``runs/DATASET-N-T``,
        the task's defaults, the torch ``device``), once, at ``detgn train``'s entry."""
        from detgn.data.defaults import resolve_data

        d, m = self.data, self.model
        train = resolve_data(d.dataset, d.root, d.train_subjects, d.val_protocol, "train")
        val = resolve_data(d.dataset, train.root, d.val_subjects, d.val_protocol, "val")
        data = ResolvedTrainData(
            dataset=d.dataset, root=train.root, train_subjects=train.subjects, val_subjects=val.subjects,
            val_protocol=cast(ProtocolName, val.protocol), actions=d.actions, blocks=d.blocks,
            stride=d.stride, val_stride=d.val_stride, balance=d.balance, block_layout=d.block_layout,
        )  # fmt: skip
        out = self.run.out or Path(f"runs/{d.dataset}-{m.input_frames}-{m.output_frames}")
        run = replace(self.run, out=out, device=cast(Device, resolve_device(self.run.device)))
        asked = self.task.for_model(None)
        return ResolvedTrainConfig(data, get_dataset(d.dataset).task(asked), asked, m, self.optim, run)


@dataclass(frozen=True)
class ResolvedTrainConfig:
    """A resolved TrainConfig: what detgn.train takes; config.json stores its flat settings."""

    data: ResolvedTrainData
    task: GroupTask
    """The task the dataset's recordings are prepared for (one-group datasets: their fixed task)."""
    requested_task: GroupTask
    """The task as asked, its unset fields at their defaults (what config.json records)."""
    model: ModelOptions
    optim: OptimConfig
    run: RunConfig  # ``out`` and ``device`` set.

    @property
    def grouped(self) -> bool:
        """Whether the dataset is a node-group dataset."""
        return get_dataset(self.data.dataset).grouped

    @property
    def out(self) -> Path:
        """The run folder."""
        assert self.run.out is not None  # set by TrainConfig.resolve
        return self.run.out

    @property
    def device(self) -> str:
        """The torch device the run trains on."""
        return self.run.device

    def replace_run(self, **changes: Any) -> ResolvedTrainConfig:
        """This config with ``changes`` to its run settings (e.g. a process's device)."""
        return replace(self, run=replace(self.run, **changes))

    def to_json(self) -> dict[str, object]:
        """The flat settings as config.json's ``train`` object holds them (JSON types; the task as asked)."""
        t = self.requested_task
        task = {"target": t.target, "context": list(t.context), "fps": t.fps, "split_seed": t.split_seed}
        flat: dict[str, object] = {}
        for group in (self.run, self.data, task, self.model, self.optim):
            flat.update(group if isinstance(group, dict) else asdict(group))
        return json.loads(json.dumps({k: str(v) if isinstance(v, Path) else v for k, v in flat.items()}))


@dataclass(frozen=True)
class PredictorConfig(DeviceOption):
    """How a detgn.realtime.predictor.Predictor runs and how it treats faulty input."""

    backend: Backend = "auto"
    """auto (chosen for this machine and printed), torch (fp32), torch-bf16 (bf16 autocast), onnx
    (onnxruntime on the exported graph; CPU only), torch-compile, torch-compile-bf16 (torch.compile'd when
    made; needs a C++ compiler)."""
    samples: int | None = None
    """S, MC-dropout samples per member (default: 0 for covariance heads, 32 for a paper-mode model, whose
    0 gives the mean only)."""
    draws: int = 8
    """Covariance heads: trajectories drawn per member and pass, for the samples and tubes (0: none)."""
    p: float = 0.95
    """Level of the joint ellipsoids; with a stored recalibration one of 0.5, 0.9, 0.95, 0.99, 0.995."""
    recalibrate: bool = True
    """Scale the covariances by the stored split-conformal factors (RUN/calibration.json), if any."""
    online: bool = True
    """Adapt the factors to the stream by an adaptive conformal update as each truth arrives (off: they
    stay the stored ones)."""
    online_step: float | None = None
    """Step of the log factor per scored forecast (default: the calibration's, else 0.05; 0: frozen)."""
    max_hold_frames: int = 2
    """k: a missing joint's last good value is held for up to this many consecutive input frames."""
    max_gap_s: float = 0.12
    """Longest time between two frames bridged by interpolation (s); a longer gap resets the window."""
    max_jump_s: float = 2.0
    """A frame more than this after the last (s) waits for the next to confirm a pause or drop it as wild."""
    threads: int | None = None
    """onnx backend only: the session's intra-op CPU threads (default: onnxruntime's)."""
    onnx_path: Path | None = None
    """onnx backend: an exported graph to load, its S equal to --samples (default: export one when made)."""
    fps: float | None = None  # The model's frame rate (default: the run's, else 25).

    def __post_init__(self) -> None:
        checks = (
            (self.backend not in BACKENDS, f"backend must be one of {BACKENDS}, got {self.backend!r}"),
            (self.backend == "onnx" and self.device.startswith("cuda"),
             f"--device {self.device}: the onnx backend runs on the CPU (onnxruntime's CPU execution "
             "provider); the torch backends run on CUDA"),
            (self.samples is not None and self.samples < 0, f"samples must be >= 0, got {self.samples}"),
            (self.draws < 0, f"draws must be >= 0, got {self.draws}"),
            (not 0.0 < self.p < 1.0, f"p must be in (0, 1), got {self.p}"),
            (self.max_hold_frames < 0, f"max_hold_frames must be >= 0, got {self.max_hold_frames}"),
            (self.online_step is not None and not 0.0 <= self.online_step <= 1.0,
             f"online_step must be in [0, 1], got {self.online_step}"),
            (not self.max_gap_s > 0.0, f"max_gap_s must be > 0, got {self.max_gap_s}"),
            (not self.max_jump_s > self.max_gap_s,
             f"max_jump_s must be > max_gap_s={self.max_gap_s}, got {self.max_jump_s}"),
            (self.fps is not None and not self.fps > 0.0, f"fps must be > 0, got {self.fps}"),
            (bool(self.threads) and self.backend != "onnx", f"threads={self.threads} sets the onnx session's "
             f"threads; the {self.backend} backend runs on torch's process-wide pool: call "
             "detgn.realtime.predictor.set_torch_threads first"),
        )  # fmt: skip
        for failed, message in checks:  # the first that fails is reported
            if failed:
                raise ValueError(message)


@dataclass(frozen=True)
class ConvertConfig:
    """Convert a Vicon C3D file, a generic CSV, or a detgn-motion file into detgn's recording format."""

    input: tyro.conf.Positional[Path]
    """Source file: .c3d (Vicon), .csv (generic, or detgn-motion if it starts with '# detgn-motion'), .npz."""
    out: Path  # Output file, detgn-motion v1: .npz or .csv.
    fps: float | None = None
    """Generic CSV: frame rate (default: from --time-column). C3D: taken from the file."""
    units: Literal["m", "mm"] | None = None
    """Generic CSV: unit of the values (required). C3D: taken from the file."""
    group: str = "human"  # Group of the points without a 'group/' (CSV) or 'Subject:' (C3D) prefix.
    rename: tuple[str, ...] = ()  # C3D: rename subjects to groups, e.g. P1=human UR5=robot.
    links: str = ""
    """Links per group, JSON ('{"human": [["RShoulder", "RElbow"]]}') or the path of a JSON file."""
    frame: str = ""
    """The coordinate frame stored (default: 'Vicon world (lab), z up' for C3D, else 'unspecified')."""
    time_column: str | None = None
    """Generic CSV: column of timestamps in seconds (gives fps when --fps is not set)."""
    drop_gappy: bool = False  # C3D: leave out markers with gaps instead of stopping with an error.


@dataclass(frozen=True)
class Ros2Config:
    """Forecast a ROS 2 PoseArray skeleton topic as a ROS 2 node, publishing forecasts, a status and RViz
    markers. The flags are parameter defaults (--ros-args -p NAME:=VALUE overrides them)."""

    model: str = "cmu-demo-10-25"
    """Parameter model: run folder (its calibration.json recalibrates), .safetensors or shipped name."""
    predictor: Annotated[PredictorConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=PredictorConfig)
    """How the predictor runs and treats faulty input (--p is the default of parameter level)."""
    joints: tuple[str, ...] = ()
    """Parameter joints: the model joint of each pose, in order (_: unused; empty: the model's order)."""
    units: Literal["m", "mm"] = "m"  # Parameter units: of the pose positions.
    frame_id: str = ""  # Parameter frame_id: of the outputs; empty: each input message's header.frame_id.
    input_topic: str = "detgn/pose"
    """Parameter input_topic: the geometry_msgs/PoseArray skeleton, one pose per joint."""
    forecast_topic: str = "detgn/forecast_array"
    """Parameter forecast_topic: std_msgs/Float32MultiArray, one per forecast."""
    status_topic: str = "detgn/status"
    """Parameter status_topic: std_msgs/String, a JSON status per input frame."""
    markers_topic: str = "detgn/markers"
    """Parameter markers_topic: visualization_msgs/MarkerArray for RViz 2."""
    deadline_ms: float = 0.0
    """Parameter deadline_ms: a forecast later than this after its frame's receipt is late (0: 1000 / fps)."""
    draw_hz: float = 10.0
    """Parameter draw_hz: markers at most this often (0: every frame); they take CPU time from forecasts."""
    draw_step: int = 8
    """Parameter draw_step: the markers show the forecast's last frame and every draw_step-th before it."""
    draw_samples: int = 8  # Parameter draw_samples: trajectory samples drawn per shown frame (0: none).
    tubes: bool = True
    """Parameter tubes: draw the segment tubes (from the samples: needs a model with draws or MC samples)."""
    marker_lifetime_s: float = 0.5
    """Parameter marker_lifetime_s: how long a marker stays without a newer one."""
    node_name: str = "detgn"  # The node's name (--ros-args -r __node:=NAME renames it as well).
    torch_threads: int = 0  # torch's threads for this process (0: torch's default).
    ros_args: tyro.conf.Suppress[tuple[str, ...]] = ()
    """ROS 2's arguments, from --ros-args on (given after detgn ros2's own flags)."""


@dataclass(frozen=True)
class EvalConfig(DeviceOption):
    """Evaluate a forecaster under one of the field's test protocols."""

    model: str = "zero-velocity"
    """A baseline (zero-velocity, constant-velocity), run folder, .safetensors or shipped model name."""
    data: Annotated[DataConfig, tyro.conf.OmitArgPrefixes] = DataConfig()  # The windows to evaluate on.
    input_frames: int | None = None  # N, observed frames at 25 fps (default: the model's; baselines 10).
    output_frames: int | None = None
    """T, forecast frames at 25 fps (25 = 1000 ms, 50 = 2000 ms; default: the model's; baselines 25)."""
    samples: int = 0  # MC-dropout samples per member (paper: 32; covariance-heads models need none).
    draws: int = 16
    """Covariance heads: trajectories drawn per member and pass for the energy score, APD and tubes."""
    uncertainty: bool = False
    """Also report coverage (raw, recalibrated), sharpness, NLL and energy score (paper mode: --samples)."""
    json: Path | None = None
    """Also write the results as JSON to this file (-: to stdout, every other message to stderr)."""
    task: Annotated[TaskConfig, tyro.conf.OmitArgPrefixes] = TaskConfig()
    """Node-group datasets: the groups, rate and split of the windows (default: the model's)."""
    stride: int = 1  # Node-group datasets: step between windows (1: every window, protocol all).
    online: bool = False
    """Also replay every recording frame by frame through the online calibration (JSON key online)."""
    online_step: float | None = None
    """--online: step of the log factor per scored forecast (default: the calibration's, else 0.05)."""
    volume: bool = False
    """Also report the occupied volume (union of the p = 0.95, 0.99 ellipsoids, m^3) beside ISO 13855's K T
    + C."""
    volume_every: int = 16  # --volume: every k-th window of each action.


@dataclass(frozen=True)
class AssembleConfig:
    """Assemble members trained as separate jobs (`detgn train --member k`) into one ensemble."""

    runs: tuple[Path, ...]
    """Run folders (or best.safetensors files, or shipped model names) of the members, in member order."""
    out: Path = Path("runs/assembled")  # Folder for the assembled ensemble's best.safetensors.
    overwrite: bool = False  # Replace an ensemble already in --out (and remove its calibration.json).


@dataclass(frozen=True)
class CalibrateConfig(DeviceOption):
    """Fit the split-conformal recalibration and isotropic baseline on validation windows; store them."""

    model: Path
    """Run folder or its .safetensors (calibration.json is written beside it); not a shipped model."""
    data: Annotated[DataConfig, tyro.conf.OmitArgPrefixes] = DataConfig()
    """Validation windows to fit on, never the test subject's."""
    samples: int | None = None
    """MC-dropout samples per member (default: 0 with covariance heads, the paper's 32 without)."""
    draws: int = 16
    """Covariance heads: trajectories drawn per member and pass for the energy score, APD and tubes."""
    online_step: float | None = None
    """Also store this online calibration step: the Predictor, serve and eval --online default to it."""
    online_margin: float = 0.0
    """Also store this margin of the online update: it aims at p + min(margin, (1 - p) / 2) (at most 0.01)."""


@dataclass(frozen=True)
class DemoConfig(DeviceOption):
    """Forecast a held-out CMU walking clip with the shipped ensemble (no dataset needed): MPJPE, coverage
    and the pictures of ``detgn viz``."""

    out: Path = Path("detgn-demo")  # Output folder (its files are listed when written).
    samples: int | None = None
    """MC-dropout samples per member (default: 0 with covariance heads, the paper's 32 without)."""
    window: int = 60  # Which of the clip's windows the grid and the animation show.
    gif: bool = True  # Also write the animation (forecast.gif).
    seed: int = 0  # Seed of the MC-dropout masks.


@dataclass(frozen=True)
class VizConfig(DeviceOption):
    """Draw a model's forecast of one window and its uncertainty: forecast_grid.png, forecast.gif,
    error_vs_horizon.png, reliability.png, JSON (node-group datasets: context groups in green)."""

    model: Path
    """Run folder, .safetensors or shipped model name (its calibration.json recalibrates the ellipsoids)."""
    data: Annotated[DataConfig, tyro.conf.OmitArgPrefixes] = DataConfig()
    """The windows: numbers and plots over --actions (default: all); drawn: one of the first action with
    windows."""
    task: Annotated[TaskConfig, tyro.conf.OmitArgPrefixes] = TaskConfig()
    """Node-group datasets: the groups, rate and split of the windows (default: the model's)."""
    window: int | None = None
    """Index of the drawn window in its action (default: the one whose forecast moves most)."""
    file: Path | None = None
    """A recording in the --dataset format instead (--root, --subjects, --protocol do not apply)."""
    out: Path = Path("viz")  # Output folder.
    draw: Annotated[VizOptions, tyro.conf.OmitArgPrefixes] = VizOptions()  # What to draw and write.
    calibrated: bool = True
    """Use the run's calibration.json (else: factors cross-fitted over two folds of the windows)."""
    seed: int = 0  # Seed of the MC-dropout masks.


@dataclass(frozen=True)
class ExportConfig:
    """Export the sampling graph as ONNX: input ``observed_mm`` (B, N, C) mm; outputs ``mean_mm``,
    ``center_mm`` (B, T, J, 3), ``covariance_mm2`` (B, T, J, 3, 3), ``samples_mm`` (B, K, T, J, 3)."""

    model: Path  # Trained run folder (its best.safetensors), a .safetensors ensemble or a shipped model name.
    onnx: Path = Path("model.onnx")  # The .onnx file to write.
    samples: int | None = None
    """S, MC-dropout samples per member, fixed in the graph (default: 0 with covariance heads, else 32)."""
    draws: int = 16  # Covariance heads: trajectories drawn per member and pass, fixed in the graph.
    opset: int = 18  # ONNX opset (>= 17).
    exporter: Literal["dynamo", "legacy"] = "legacy"
    """torch.onnx exporter: legacy (TorchScript tracing, fast to export) or dynamo (torch.export)."""


@dataclass(frozen=True)
class BenchConfig(DeviceOption):
    """Latency of the streaming predictor's step (forward pass + ellipsoids) per backend and (M, S)."""

    presets: tuple[str, ...] = ("paper", "cpu", "realtime")
    """Model presets to time (random weights: speed does not depend on them)."""
    runs: tuple[Path, ...] = ()  # Also time these trained run folders (or shipped model names).
    backends: tuple[Backend, ...] = ("torch", "torch-bf16", "torch-compile", "torch-compile-bf16", "onnx")
    """Predictor backends."""
    ensembles: tuple[str, ...] = ("1x1", "3x1", "3x32")  # (M members) x (S samples per member) cases.
    heads: bool = False
    """Time the presets with covariance heads (their ellipsoids need no MC samples: try S = 0)."""
    draws: int = 8  # Covariance heads: trajectories drawn per member and pass for the Forecast's samples.
    steps: int = 500  # Timed steps per case (after the window is full and the warm-up).
    warmup: int = 50  # Untimed steps per case.
    threads: int = 0  # Network threads (0: library default).
    json: Path | None = Path("bench_predictor.json")
    """Write the rows and the machine to this file (-: to stdout, every other message to stderr)."""


@dataclass(frozen=True)
class DataCheckConfig:
    """Check a data folder against the manifest shipped with detgn (sizes, SHA-256); exit code 1 when a
    file is missing or differs."""

    command: tyro.conf.Positional[Literal["check"]]  # What to do: check.
    root: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="ROOT")]
    """The data folder (one subfolder per dataset, as DETGN_DATA names it) or one dataset's folder."""
    datasets: tuple[str, ...] = ()
    """Only these datasets (h36m, cmu, handover, icl, npz), each then required (default: every one found)."""
    json: bool = False  # Print the report as JSON on stdout instead of lines.
