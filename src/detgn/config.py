"""Configuration dataclasses that need no torch: what ``detgn train``, ``convert`` and ``ros2`` and the
streaming predictor are given, and the settings other verbs share. detgn.cli builds its ``--help`` from
them without importing torch; detgn.train and detgn.realtime.predictor re-export them
(``from detgn.train import TrainConfig`` keeps working).

Every config that runs the network takes its ``device`` from DeviceOption, and
resolve_device is the one place that turns it into a torch device (the rest of the code reads
the device from the tensors)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import tyro

from detgn.data.blocks import BlockPart
from detgn.data.datasets import BUILTIN, GroupTask, get_dataset, task_for_model

if TYPE_CHECKING:
    from detgn.data.defaults import DataSelection, Role

DatasetName = Literal[tuple(BUILTIN)]  # the registry's built-in names, tyro's --dataset choices
"""A ``--dataset`` value: a dataset of detgn.data.datasets.BUILTIN."""

Backend = Literal["auto", "torch", "torch-bf16", "torch-compile", "torch-compile-bf16", "onnx"]
"""A detgn.realtime.predictor.Predictor backend (see PredictorConfig.backend)."""
BACKENDS: tuple[str, ...] = ("auto", "torch", "torch-bf16", "torch-compile", "torch-compile-bf16", "onnx")

ONLINE_STEP = 0.05
"""The default step of the online calibration's log factors (detgn.uncertainty.online), chosen on
validation data (docs/UNCERTAINTY.md, "Online calibration")."""

Device = Literal["auto", "cpu", "cuda"]
"""A ``--device`` value (DeviceOption); resolve_device also takes ``cuda:N``."""

ProtocolName = Literal["srnn8", "mao256", "all"]
"""A test protocol of detgn.data.windows: srnn8 (8 windows per action, LTD), mao256 (256 per action,
HisRepItself) or all (every window)."""


def resolve_device(name: str) -> str:
    """The torch device that ``name`` (a Device, or ``cuda:N``) stands for: ``auto`` is ``cuda``
    when torch finds a CUDA device, else ``cpu``; the others are returned as given once checked.

    Raises:
        ValueError: an unknown name, or CUDA asked for where torch finds none (the message names
            ``--device``).
    """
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
    """The ``device`` setting, shared by the configs of what runs the network (``detgn train``, ``eval``,
    ``calibrate``, ``viz``, ``bench``, ``demo``; PredictorConfig). Keyword-only, so a config
    that inherits it may still have required fields."""

    device: Device = field(default="auto", kw_only=True)
    """Where the network runs: auto (CUDA when torch finds a CUDA device, else the CPU), cpu or cuda (an
    error where torch finds none). bf16 autocast and torch.compile run on it; results come back to the
    CPU as numpy."""


@dataclass(frozen=True)
class DataConfig:
    """The recordings a verb reads (``detgn eval``, ``detgn calibrate``): each setting left at None takes the
    dataset's default for what the subjects are for (select)."""

    dataset: DatasetName = "h36m"
    """Dataset format of --root (handover, icl, npz: node-group datasets, see detgn.data.hrc; --subjects
    then names split parts: train, val, test)."""
    root: Path | None = None
    """Dataset folder (Human3.6M: holds S1, S5, ...; CMU: holds train/, test/); default: the dataset's
    subfolder (h36m, cmu, handover, icl_assembly) of $DETGN_DATA, else of ./data (docs/DATA.md); npz:
    required."""
    subjects: tuple[str, ...] | None = None
    """Human3.6M subjects (S11 is validation; S5 is the test subject), CMU split folders or split parts;
    default: Human3.6M S11, CMU test, node-group datasets test for eval and val for calibrate (fit on
    validation data, never on the test subject)."""
    protocol: ProtocolName | None = None
    """srnn8: 8 windows per action (LTD); mao256: 256 per action (HisRepItself); all: every window;
    default: Human3.6M mao256, CMU srnn8 (mao256 is not defined for CMU), node-group datasets all."""
    actions: tuple[str, ...] = ()
    """Only these actions (default: all of the dataset's)."""
    blocks: BlockPart = "all"
    """Only the windows inside these time blocks of every recording (detgn.data.blocks.TimeBlocks: 16 s
    blocks, one in ten for the heads, one in ten for calibration): e.g. calibration, to calibrate on
    held-out parts of the training subjects that neither the means nor the heads trained on."""

    def select(self, role: Role) -> DataSelection:
        """The folder, subjects and protocol, the dataset's defaults for ``role`` in place of those left at
        None, checked (detgn.data.defaults.select_data: ``ValueError`` naming ``--root`` or
        ``--subjects``)."""
        from detgn.data.defaults import select_data

        return select_data(self.dataset, self.root, self.subjects, self.protocol, role)


@dataclass(frozen=True)
class TaskOptions:
    """Node-group datasets: which groups a trained model's windows hold and how the recordings are
    prepared (detgn.data.datasets.GroupTask); each left unset takes the model's (``detgn viz``)."""

    target: str = ""
    """Node-group datasets: the forecast group (default: the model's, else the dataset's)."""
    context: tuple[str, ...] | None = None
    """Node-group datasets: context groups fed to the model (default: the model's, else none)."""
    fps: float | None = None
    """Node-group datasets: resample to this rate (default: the model's, else 25; 0: keep)."""
    split_seed: int | None = None
    """Node-group datasets: seed of the split (default: the model's, else 0)."""

    def flags(self) -> dict[str, object]:
        """``{flag: value}`` of the fields, for detgn.checks.group_flags."""
        return {"--target": self.target, "--context": self.context, "--fps": self.fps,
                "--split-seed": self.split_seed}  # fmt: skip

    def for_model(self, info: dict | None) -> GroupTask:
        """The task of a model with weights-file ``info`` (None: a baseline), the given fields overriding
        its stored one (detgn.data.datasets.task_for_model)."""
        return task_for_model(info, self.target, self.context, self.fps, self.split_seed)


@dataclass(frozen=True)
class TrainConfig(DeviceOption):
    """Train a DE-TGN ensemble."""

    dataset: DatasetName = "h36m"
    """Dataset format of --root (handover, icl, npz: node-group datasets, see detgn.data.hrc)."""
    root: Path | None = None
    """Dataset folder (default: the dataset's subfolder, h36m, cmu, handover or icl_assembly, of
    $DETGN_DATA, else of ./data: detgn.data.defaults, docs/DATA.md; npz: required)."""
    train_subjects: tuple[str, ...] | None = None
    """Training subjects (default: Human3.6M S1 S6 S7 S8 S9; CMU: split folders, default train; node-group
    datasets: split parts, default train; e.g. val to fit heads onto frozen means on errors the means did
    not train on)."""
    val_subjects: tuple[str, ...] | None = None
    """Validation subjects for early stopping and model selection, never the test subject (default:
    Human3.6M S11; CMU test, the release's only other split; node-group datasets: split parts, default
    val)."""
    val_protocol: ProtocolName | None = None
    """Validation windows (default: Human3.6M mao256, CMU srnn8; CMU: srnn8 or all; node-group datasets:
    always all)."""
    actions: tuple[str, ...] = ()
    """Train and validate on these actions only (default: all of the dataset's)."""
    blocks: BlockPart = "all"
    """Train on these time blocks of every training recording (detgn.data.blocks.TimeBlocks): train (the
    means, without the held-out blocks), heads (--heads-from: fit the heads on errors the means did not
    train on) or all. Validation windows are never cut."""
    input_frames: int = 10
    """N, observed frames (25 fps)."""
    output_frames: int = 25
    """T, forecast frames (25 fps)."""
    preset: Literal["paper", "cpu", "realtime", "mlp"] = "cpu"
    """Architecture preset (see detgn.model.tgn.PRESETS): paper, cpu and realtime are TGNs; mlp is the
    siMLPe-style backbone."""
    width: int = 0
    """Override the preset's trunk width (TCN channels; mlp features; 0: the preset's)."""
    mlp_blocks: int = 0
    """mlp preset: override its number of temporal blocks (0: the preset's)."""
    velocity_input: bool = False
    """Feed the trunk frame-to-frame velocities beside the positions (TGNConfig.velocity_input)."""
    members: int = 3
    """M, ensemble members trained together."""
    member: int | None = None
    """Train only member k (an independent job); assemble members with `detgn assemble`."""
    uncertainty: Literal["heads", "paper"] = "heads"
    """heads: every member also predicts its error covariance (per frame and joint, correlated over
    time), trained with the NLL of its error distribution (--tails: Student-t by default, or Gaussian);
    the predictive distribution is the mixture of the members'.
    paper: DE-TGN as published, MPJPE only; uncertainty from the members' and MC-dropout spread."""
    nll_weight: float = 1.0
    """heads: weight of the NLL (nats per joint and frame) against the MPJPE (metres)."""
    tails: Literal["gaussian", "student"] = "student"
    """heads: each member's error distribution: Student-t with learned degrees of freedom (heavy tails,
    TGNConfig.student_t; it met the calibration targets, docs/results/covariance-heads.md), or
    Gaussian."""
    dof_lr_scale: float = 30.0
    """Student-t heads: the learning rate of the degrees of freedom, as a multiple of --lr. Adam moves a
    parameter by about its learning rate per step whatever its gradient, so at --lr itself they could
    travel about 1 per 1,000 steps from their initial 6."""
    heads_from: str = ""
    """Fit covariance heads onto this trained paper-mode ensemble (run folder, weights file or shipped
    model name): its members' means and network stay as they are, only the heads train (each member
    keeps its epoch of best validation NLL). The architecture, input scale and members come from it
    (--preset and --members are ignored; --member k fits member k alone)."""
    nll_mean_gradient: bool = False
    """heads: let the NLL's gradient reach the mean forecast and the network the heads share with it
    (False: the mean and the shared network train by the MPJPE alone, as in the paper's mode, and the
    heads learn its errors from the network's features)."""
    dropout: float | None = None
    """Override the preset's GAT and TCN dropout rates."""
    batch_size: int = 32
    """Windows per member per step (paper: 32)."""
    epochs: int = 100
    """Maximum epochs (paper: up to 400, or convergence)."""
    samples_per_epoch: int = 0
    """Windows per member per epoch, a random subset of all (0: every window)."""
    stride: int = 1
    """Frame step between training windows."""
    lr: float = 1e-3
    """Adam learning rate."""
    lr_decay: float = 0.96
    """Learning-rate factor after every epoch (schedule exponential)."""
    schedule: Literal["exponential", "cosine"] = "exponential"
    """Learning rate after the warm-up: exponential (times lr_decay after every epoch, LTD's) or cosine
    from lr to 0 over the run's epochs x steps per epoch (a resumed run that changes --epochs changes
    the schedule)."""
    warmup_steps: int = 0
    """Raise the learning rate linearly from lr / warmup_steps to lr over the first steps."""
    velocity_weight: float = 0.0
    """Weight of the velocity loss against the MPJPE: the mean L2 error of each joint's frame-to-frame
    displacement (metres per frame; the step from the last observed frame included)."""
    horizon_decay: float = 0.5
    """Weight future frame t = 1..T of the MPJPE and velocity losses by t^-horizon_decay, normalised
    to mean 1 (0: every frame alike; 1: the first frame counts T times the last; docs/TRAINING.md)."""
    augment: tuple[Literal["mirror", "reverse", "rotate"], ...] = ()
    """Random training-window transforms, drawn per window: mirror (reflection through a vertical plane
    with the left/right joints swapped, probability 1/2), reverse (the window played backwards,
    probability 1/2), rotate (about the vertical axis through the origin, uniform angle)."""
    patience: int = 10
    """Stop after this many epochs without a validation improvement of any member."""
    bf16: bool = False
    """bf16 autocast on the --device (CPU: AMX where it has it; CUDA); weights and optimiser stay fp32."""
    compile: bool = False
    """torch.compile the forward pass and loss (inductor): minutes to compile at the start of every
    (resumed) run, then faster steps (docs/TRAINING.md). Its dropout masks come from a
    counter hash (detgn.model.layers.hash_bits), a different random stream from the eager run's."""
    seed: int = 0
    """Seed of initialisation, data order and dropout."""
    threads: int = 0
    """torch threads (0: leave torch's default; with several processes on the CPU, each its share of the
    cores, or torchrun's OMP_NUM_THREADS)."""
    nproc: int = 1
    """Data-parallel processes to start on this machine (torch.distributed: gloo on the CPU, NCCL with one
    CUDA device each); each takes --batch-size / nproc windows of every batch, so the run computes what
    one process would (docs/TRAINING.md; several machines: torchrun). config.json records the processes
    the run had on all machines."""
    max_steps: int = 0
    """Stop after this many optimiser steps in total (0: no limit); for smoke tests."""
    max_minutes: float = 0.0
    """Stop after the epoch at which the run's training time reaches this many minutes (the epochs'
    own seconds summed over resumes, validation excluded; 0: no limit): a wall-clock budget. A resume
    with a larger value trains on."""
    out: Path | None = None
    """Run folder: config.json, metrics.csv, last.safetensors (resume), best.safetensors (model); default:
    runs/DATASET-N-T (--dataset, --input-frames, --output-frames), e.g. runs/h36m-10-25."""
    resume: bool = False
    """Continue from out/last.safetensors (and complete the outputs of its last epoch)."""
    overwrite: bool = False
    """Train into --out even if it holds a run (its files are replaced)."""
    target: str = ""
    """Node-group datasets: the group to forecast ("": receiver for handover, human for icl and npz)."""
    context: tuple[str, ...] = ()
    """Node-group datasets: groups observed as extra input nodes, not forecast (e.g. giver, robot)."""
    fps: float = 25.0
    """Node-group datasets: resample the recordings to this rate, linear interpolation on time (0: keep)."""
    split_seed: int = 0
    """Node-group datasets: seed of the train/val/test split."""
    val_stride: int = 1
    """Node-group datasets: step between validation windows (1: every window)."""

    @property
    def grouped(self) -> bool:
        """Whether ``dataset`` is a node-group dataset (detgn.data.datasets.Dataset.grouped)."""
        return get_dataset(self.dataset).grouped

    @property
    def task(self) -> GroupTask:
        """Target, context, fps and split seed, with the dataset's default target
        (detgn.data.datasets.Dataset.task; one-group datasets: their fixed task)."""
        return get_dataset(self.dataset).task(GroupTask(self.target, self.context, self.fps, self.split_seed))

    def resolved(self) -> TrainConfig:
        """This config with the defaults for the settings left at None: the dataset's
        (detgn.data.defaults.resolve_data) for ``root``, ``train_subjects``, ``val_subjects`` and
        ``val_protocol``, ``runs/DATASET-N-T`` for ``out``; and ``device`` resolved
        (resolve_device: ``auto`` becomes ``cuda`` or ``cpu``). Given values are kept; resolving
        twice changes nothing."""
        from detgn.data.defaults import resolve_data

        train = resolve_data(self.dataset, self.root, self.train_subjects, self.val_protocol, "train")
        val = resolve_data(self.dataset, train.root, self.val_subjects, self.val_protocol, "val")
        out = self.out or Path(f"runs/{self.dataset}-{self.input_frames}-{self.output_frames}")
        return replace(
            self,
            root=train.root,
            train_subjects=train.subjects,
            val_subjects=val.subjects,
            val_protocol=val.protocol,
            out=out,
            device=resolve_device(self.device),
        )


@dataclass(frozen=True)
class PredictorConfig(DeviceOption):
    """How a detgn.realtime.predictor.Predictor runs and how it treats faulty input."""

    backend: Backend = "auto"
    """``auto`` (the fastest expected on this machine, chosen by detgn.cpu.choose_backend and printed:
    fp32 ``torch`` on every CPU so far: docs/BENCHMARKS.md, "Which backend"),
    ``torch`` (fp32), ``torch-bf16`` (bf16 autocast: AMX on CPUs that have it), ``onnx``
    (onnxruntime on the exported sampling graph, detgn.export), or ``torch-compile`` and
    ``torch-compile-bf16``: the torch backends with the graph compiled by ``torch.compile``
    (inductor fuses the attention's element-wise work; needs a C++ compiler, and compiles when the
    predictor is made: docs/REALTIME.md). The torch backends run on ``device``; ``onnx`` runs on the
    CPU (onnxruntime's CPU execution provider) and refuses a cuda ``device``."""
    samples: int | None = None
    """S, MC-dropout samples per member (paper: 32). None: 0 for a covariance-heads model (its
    predicted distributions, Student-t by default, carry the uncertainty), 32 for a paper-mode one. 0
    on a paper-mode model: mean only, no ellipsoids."""
    draws: int = 8
    """Covariance-heads models: trajectories drawn per member (and MC-dropout pass) for
    detgn.realtime.predictor.Forecast.samples and the proximity tubes (0: none; the ellipsoids
    need none)."""
    p: float = 0.95
    """Level of the joint ellipsoids (probability mass inside); with a stored recalibration it must
    be one of its levels (0.5, 0.9, 0.95, 0.99, 0.995)."""
    recalibrate: bool = True
    """Scale the covariances by the stored split-conformal factors (``RUN/calibration.json`` from
    ``detgn calibrate``) when there are any; detgn.realtime.predictor.Forecast.recalibrated
    says whether they were."""
    online: bool = True
    """Adapt the factors to the stream: each horizon's truth, once it arrives, moves its factor by an
    adaptive conformal update, starting from the stored ones (detgn.uncertainty.online); off: the
    factors stay the stored ones (the coverage is still counted)."""
    online_step: float | None = None
    """The online update's step of the log factor per scored forecast (None: the step stored with the
    model's calibration, chosen on its validation data, else ONLINE_STEP; 0: frozen as well)."""
    max_hold_frames: int = 2
    """k: a missing joint's last good value is held for up to this many consecutive input frames."""
    max_gap_s: float = 0.12
    """Longest time between two frames bridged by interpolation (s); a longer gap resets the window."""
    max_jump_s: float = 2.0
    """A frame more than this after the last accepted one (s) is held until the next frame confirms its
    clock (a pause) or shows it wild (dropped): detgn.realtime.stream, Status.TIMESTAMP_JUMP."""
    threads: int | None = None
    """``onnx`` backend: the session's intra-op CPU threads (None: onnxruntime's default). The torch
    backends run on torch's process-wide thread pool, set only by the explicit
    detgn.realtime.predictor.set_torch_threads."""
    onnx_path: Path | None = None
    """``onnx`` backend: an exported graph to load (its S must equal ``samples``); None: export the
    model into a temporary file when the predictor is made."""
    fps: float | None = None
    """The model's frame rate; None: the run's ``info["fps"]``, else 25."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "onnx" and self.device.startswith("cuda"):
            raise ValueError(
                f"--device {self.device}: the onnx backend runs on the CPU (onnxruntime's CPU execution "
                "provider); the torch backends run on CUDA"
            )
        if self.samples is not None and self.samples < 0:
            raise ValueError(f"samples must be >= 0, got {self.samples}")
        if self.draws < 0:
            raise ValueError(f"draws must be >= 0, got {self.draws}")
        if not 0.0 < self.p < 1.0:
            raise ValueError(f"p must be in (0, 1), got {self.p}")
        if self.max_hold_frames < 0:
            raise ValueError(f"max_hold_frames must be >= 0, got {self.max_hold_frames}")
        if self.online_step is not None and not 0.0 <= self.online_step <= 1.0:
            raise ValueError(f"online_step must be in [0, 1], got {self.online_step}")
        if not self.max_gap_s > 0.0:
            raise ValueError(f"max_gap_s must be > 0, got {self.max_gap_s}")
        if not self.max_jump_s > self.max_gap_s:
            raise ValueError(f"max_jump_s must be > max_gap_s={self.max_gap_s}, got {self.max_jump_s}")
        if self.fps is not None and not self.fps > 0.0:
            raise ValueError(f"fps must be > 0, got {self.fps}")
        if self.threads and self.backend != "onnx":
            raise ValueError(
                f"threads={self.threads} sets the onnx session's threads; the {self.backend} backend runs "
                "on torch's process-wide pool: call detgn.realtime.predictor.set_torch_threads first"
            )


@dataclass(frozen=True)
class ConvertConfig:
    """Convert a Vicon C3D file, a generic CSV, or a detgn-motion file into detgn's recording format."""

    input: tyro.conf.Positional[Path]
    """Source file: .c3d (Vicon), .csv (generic, or detgn-motion if it starts with '# detgn-motion'), .npz."""
    out: Path
    """Output file, detgn-motion v1: .npz or .csv."""
    fps: float | None = None
    """Generic CSV: frame rate (default: from --time-column). C3D: taken from the file."""
    units: Literal["m", "mm"] | None = None
    """Generic CSV: unit of the values (required). C3D: taken from the file."""
    group: str = "human"
    """Group of the points without a 'group/' (CSV) or 'Subject:' (C3D) prefix."""
    rename: tuple[str, ...] = ()
    """C3D: rename subjects to groups, e.g. P1=human UR5=robot."""
    links: str = ""
    """Links per group, JSON ('{"human": [["RShoulder", "RElbow"]]}') or the path of a JSON file."""
    frame: str = ""
    """The coordinate frame, stored in the file (default: 'Vicon world (lab), z up' for C3D, else
    'unspecified')."""
    time_column: str | None = None
    """Generic CSV: column of timestamps in seconds (gives fps when --fps is not set)."""
    drop_gappy: bool = False
    """C3D: leave out markers with gaps instead of stopping with an error."""


@dataclass(frozen=True)
class Ros2Config:
    """Forecast a ROS 2 skeleton topic (geometry_msgs/PoseArray) as a native ROS 2 node and publish the
    forecasts, a status and RViz markers (docs/REALTIME.md, "ROS 2"). The flags set the node's parameters'
    defaults; --ros-args -p NAME:=VALUE (or a launch file's parameters) overrides them."""

    model: str = "cmu-demo-10-25"
    """Parameter model: trained run folder (its calibration.json, if any, recalibrates the ellipsoids),
    .safetensors ensemble or shipped model name."""
    predictor: Annotated[PredictorConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=PredictorConfig)
    """How the predictor runs and treats faulty input (detgn.config.PredictorConfig; --p is the default of
    parameter level)."""
    joints: tuple[str, ...] = ()
    """Parameter joints: the model joint name of each pose of the PoseArray, in order (_ for a pose the model
    does not use); empty: the poses are the model's joints in its order."""
    units: Literal["m", "mm"] = "m"
    """Parameter units: of the pose positions."""
    frame_id: str = ""
    """Parameter frame_id: of the outputs; empty: each input message's header.frame_id."""
    input_topic: str = "detgn/pose"
    """Parameter input_topic: the geometry_msgs/PoseArray skeleton, one pose per joint."""
    forecast_topic: str = "detgn/forecast_array"
    """Parameter forecast_topic: std_msgs/Float32MultiArray, one per forecast."""
    status_topic: str = "detgn/status"
    """Parameter status_topic: std_msgs/String, a JSON status per input frame."""
    markers_topic: str = "detgn/markers"
    """Parameter markers_topic: visualization_msgs/MarkerArray for RViz 2."""
    deadline_ms: float = 0.0
    """Parameter deadline_ms: a forecast ready later than this after its frame's receipt is late (0: one
    model frame, 1000 / fps)."""
    draw_hz: float = 10.0
    """Parameter draw_hz: markers at most this often (0: every frame): they take CPU time the forecasts may
    need."""
    draw_step: int = 8
    """Parameter draw_step: the markers show the forecast's last frame and every draw_step-th one before
    it."""
    draw_samples: int = 8
    """Parameter draw_samples: trajectory samples drawn per shown frame (0: none)."""
    tubes: bool = True
    """Parameter tubes: draw the segment tubes (from the samples: needs a model with draws or MC samples)."""
    marker_lifetime_s: float = 0.5
    """Parameter marker_lifetime_s: how long a marker stays without a newer one."""
    node_name: str = "detgn"
    """The node's name (--ros-args -r __node:=NAME renames it as well)."""
    torch_threads: int = 0
    """torch's threads for this process (0: torch's default; detgn.realtime.predictor.set_torch_threads)."""
    ros_args: tyro.conf.Suppress[tuple[str, ...]] = ()
    """ROS 2's arguments, from --ros-args on (given after detgn ros2's own flags)."""
