"""Every verb's configuration, as dataclasses that need no torch: detgn.cli builds each verb's
``--help`` from them (VERBS) without importing torch; detgn.train and detgn.realtime.predictor
re-export theirs (``from detgn.train import TrainConfig`` keeps working).

Configs nest the settings they share, flattened into the verb's flags (tyro.conf.OmitArgPrefixes):
DataConfig (the recordings), TaskConfig (node-group datasets' groups, rate and split) and, for
``detgn train``, TrainConfig's groups data, task, model, optim and run. TrainConfig is resolved once, at
the entry, into a ResolvedTrainConfig (the dataset's defaults, the run folder and the device filled in),
which is what detgn.train takes.

Every config that runs the network takes its ``device`` from DeviceOption, and
resolve_device is the one place that turns it into a torch device (the rest of the code reads
the device from the tensors)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, cast

import tyro

from detgn.data.blocks import BlockPart
from detgn.data.datasets import GroupTask, get_dataset, task_for_model
from detgn.viz.options import VizOptions

if TYPE_CHECKING:
    from detgn.data.defaults import DataSelection, Role

# written out: a type checker reads no computed Literal (tests/data/test_datasets.py checks it is BUILTIN's)
DatasetName = Literal["h36m", "cmu", "handover", "icl", "npz"]
"""A ``--dataset`` value (tyro's choices): a dataset of detgn.data.datasets.BUILTIN, in its order."""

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
class TaskConfig:
    """Node-group datasets: which groups a model's windows hold and how the recordings are prepared
    (detgn.data.datasets.GroupTask). Each left unset takes the model's (``detgn eval``, ``viz``), else
    the default (``detgn train``: no context, 25 fps, split seed 0)."""

    target: str = ""
    """Node-group datasets: the forecast group (default: the model's, else the dataset's: receiver for
    handover, human for icl and npz)."""
    context: tuple[str, ...] | None = None
    """Node-group datasets: context groups, observed as extra input nodes and not forecast, e.g. giver,
    robot (default: the model's, else none)."""
    fps: float | None = None
    """Node-group datasets: resample the recordings to this rate, linear interpolation on time (default:
    the model's, else 25; 0: keep)."""
    split_seed: int | None = None
    """Node-group datasets: seed of the train/val/test split (default: the model's, else 0)."""

    def flags(self) -> dict[str, object]:
        """``{flag: value}`` of the fields, for detgn.checks.group_flags."""
        return {"--target": self.target, "--context": self.context, "--fps": self.fps,
                "--split-seed": self.split_seed}  # fmt: skip

    def for_model(self, info: dict | None) -> GroupTask:
        """The task of a model with weights-file ``info`` (None: a baseline, or a model to train), the
        given fields overriding its stored one (detgn.data.datasets.task_for_model)."""
        return task_for_model(info, self.target, self.context, self.fps, self.split_seed)


@dataclass(frozen=True)
class TrainDataConfig:
    """The recordings ``detgn train`` trains and validates on: each setting left at None takes the
    dataset's default (detgn.data.defaults.resolve_data)."""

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
    stride: int = 1
    """Frame step between training windows."""
    val_stride: int = 1
    """Node-group datasets: step between validation windows (1: every window)."""

    def training(self) -> DataConfig:
        """The training recordings as a DataConfig (subjects: ``train_subjects``)."""
        return DataConfig(self.dataset, self.root, self.train_subjects, self.val_protocol, self.actions,
                          self.blocks)  # fmt: skip

    def validation(self) -> DataConfig:
        """The validation recordings as a DataConfig (subjects: ``val_subjects``; every block)."""
        return DataConfig(self.dataset, self.root, self.val_subjects, self.val_protocol, self.actions)


@dataclass(frozen=True)
class ResolvedTrainData:
    """TrainDataConfig resolved (TrainConfig.resolve): the same settings, in the same order, with the
    dataset's defaults in place of those left at None."""

    dataset: DatasetName
    root: Path
    """The dataset folder."""
    train_subjects: tuple[str, ...]
    """Training subjects (CMU: split folders; node-group datasets: split parts)."""
    val_subjects: tuple[str, ...]
    """Validation subjects (or split folders, split parts)."""
    val_protocol: ProtocolName
    """The validation windows' protocol."""
    actions: tuple[str, ...]
    blocks: BlockPart
    stride: int
    val_stride: int


@dataclass(frozen=True)
class ModelOptions:
    """The ensemble ``detgn train`` builds: its shape, architecture and uncertainty."""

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
    tails: Literal["gaussian", "student"] = "student"
    """heads: each member's error distribution: Student-t with learned degrees of freedom (heavy tails,
    TGNConfig.student_t; it met the calibration targets, docs/results/covariance-heads.md), or
    Gaussian."""
    heads_from: str = ""
    """Fit covariance heads onto this trained paper-mode ensemble (run folder, weights file or shipped
    model name): its members' means and network stay as they are, only the heads train (each member
    keeps its epoch of best validation NLL). The architecture, input scale and members come from it
    (--preset and --members are ignored; --member k fits member k alone)."""
    dropout: float | None = None
    """Override the preset's GAT and TCN dropout rates."""


@dataclass(frozen=True)
class OptimConfig:
    """What ``detgn train`` minimises, and how: losses, the Adam schedule, batches, augmentation, epochs."""

    nll_weight: float = 1.0
    """heads: weight of the NLL (nats per joint and frame) against the MPJPE (metres)."""
    dof_lr_scale: float = 30.0
    """Student-t heads: the learning rate of the degrees of freedom, as a multiple of --lr. Adam moves a
    parameter by about its learning rate per step whatever its gradient, so at --lr itself they could
    travel about 1 per 1,000 steps from their initial 6."""
    nll_mean_gradient: bool = False
    """heads: let the NLL's gradient reach the mean forecast and the network the heads share with it
    (False: the mean and the shared network train by the MPJPE alone, as in the paper's mode, and the
    heads learn its errors from the network's features)."""
    batch_size: int = 32
    """Windows per member per step (paper: 32)."""
    epochs: int = 100
    """Maximum epochs (paper: up to 400, or convergence)."""
    samples_per_epoch: int = 0
    """Windows per member per epoch, a random subset of all (0: every window)."""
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


@dataclass(frozen=True)
class RunConfig(DeviceOption):
    """Where and how a ``detgn train`` run executes: its folder, device, processes, seed and budgets."""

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


_TRAIN_GROUPS = ("data", "task", "model", "optim", "run")
"""TrainConfig's groups."""


@dataclass(frozen=True)
class TrainConfig:
    """Train a DE-TGN ensemble."""

    data: Annotated[TrainDataConfig, tyro.conf.OmitArgPrefixes] = TrainDataConfig()
    """The training and validation recordings."""
    task: Annotated[TaskConfig, tyro.conf.OmitArgPrefixes] = TaskConfig()
    """Node-group datasets: the groups, rate and split of the windows."""
    model: Annotated[ModelOptions, tyro.conf.OmitArgPrefixes] = ModelOptions()
    """The ensemble to train."""
    optim: Annotated[OptimConfig, tyro.conf.OmitArgPrefixes] = OptimConfig()
    """Losses, optimiser and epochs."""
    run: Annotated[RunConfig, tyro.conf.OmitArgPrefixes] = RunConfig()
    """The run folder, device, processes and budgets."""

    @classmethod
    def from_flat(cls, **settings: object) -> TrainConfig:
        """The config of flat settings named as the flags are (``lr=1e-3``, ``train_subjects=("S1",)``):
        how config.json's ``train`` object and the checkpoint's settings read back. ``ValueError`` names
        a setting no group has."""
        groups: dict[str, dict[str, object]] = {name: {} for name in _TRAIN_GROUPS}
        owner = {f.name: g for g in _TRAIN_GROUPS for f in fields(_group_type(g))}
        for key, value in settings.items():
            if key not in owner:
                raise ValueError(f"{key}: not a detgn train setting")
            groups[owner[key]][key] = tuple(value) if isinstance(value, list) else value
        root = groups["data"].get("root")
        if root is not None:
            groups["data"]["root"] = Path(str(root))
        if groups["run"].get("out") is not None:
            groups["run"]["out"] = Path(str(groups["run"]["out"]))
        return cls(**{g: _group_type(g)(**kw) for g, kw in groups.items()})

    def resolve(self) -> ResolvedTrainConfig:
        """This config with the defaults for the settings left at None, once, at ``detgn train``'s entry:
        the dataset's (detgn.data.defaults.resolve_data) for ``root``, ``train_subjects``,
        ``val_subjects`` and ``val_protocol``, ``runs/DATASET-N-T`` for ``out``, the task's defaults
        (detgn.data.datasets.GroupTask) and ``device`` (resolve_device: ``auto`` becomes ``cuda`` or
        ``cpu``). Given values are kept."""
        from detgn.data.defaults import resolve_data

        d, m = self.data, self.model
        train = resolve_data(d.dataset, d.root, d.train_subjects, d.val_protocol, "train")
        val = resolve_data(d.dataset, train.root, d.val_subjects, d.val_protocol, "val")
        data = ResolvedTrainData(
            dataset=d.dataset, root=train.root, train_subjects=train.subjects, val_subjects=val.subjects,
            val_protocol=cast(ProtocolName, val.protocol), actions=d.actions, blocks=d.blocks,
            stride=d.stride, val_stride=d.val_stride,
        )  # fmt: skip
        out = self.run.out or Path(f"runs/{d.dataset}-{m.input_frames}-{m.output_frames}")
        run = replace(self.run, out=out, device=cast(Device, resolve_device(self.run.device)))
        requested = self.task.for_model(None)
        return ResolvedTrainConfig(
            data, get_dataset(d.dataset).task(requested), requested, m, self.optim, run
        )


def _group_type(name: str) -> type:
    """The dataclass of TrainConfig's group ``name``."""
    return {"data": TrainDataConfig, "task": TaskConfig, "model": ModelOptions, "optim": OptimConfig,
            "run": RunConfig}[name]  # fmt: skip


@dataclass(frozen=True)
class ResolvedTrainConfig:
    """A TrainConfig resolved (TrainConfig.resolve): every data setting, ``out`` and ``device`` set, the
    task the dataset prepares. What detgn.train takes; config.json and the checkpoint store its flat
    settings (to_json)."""

    data: ResolvedTrainData
    """The recordings, ``root``, both subject lists and ``val_protocol`` set."""
    task: GroupTask
    """The task the dataset's recordings are prepared for (detgn.data.datasets.Dataset.task; one-group
    datasets: their fixed task)."""
    requested_task: GroupTask
    """The task as asked, its unset fields at their defaults (what config.json records)."""
    model: ModelOptions
    optim: OptimConfig
    run: RunConfig
    """``out`` and ``device`` set."""

    @property
    def grouped(self) -> bool:
        """Whether the dataset is a node-group dataset (detgn.data.datasets.Dataset.grouped)."""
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
        """The flat settings as config.json's ``train`` object holds them (paths as strings, tuples as
        lists; the task as asked): the keys the flat config of earlier runs wrote."""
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


@dataclass(frozen=True)
class EvalConfig(DeviceOption):
    """Evaluate a forecaster under one of the field's test protocols."""

    model: str = "zero-velocity"
    """Forecaster: a baseline (zero-velocity, constant-velocity), a trained run folder / .safetensors or a
    shipped model name (e.g. cmu-demo-10-25)."""
    data: Annotated[DataConfig, tyro.conf.OmitArgPrefixes] = DataConfig()
    """The windows to evaluate on."""
    input_frames: int = 10
    """N, observed frames at 25 fps."""
    output_frames: int = 25
    """T, forecast frames at 25 fps (25 = 1000 ms, 50 = 2000 ms)."""
    samples: int = 0
    """MC-dropout samples per member (paper: 32; covariance-heads models need none)."""
    draws: int = 16
    """Covariance-heads models: trajectories drawn per member (and MC-dropout pass) from its
    predictive distribution (Student-t or Gaussian),
    for the energy score, APD and tubes (the ellipsoids come from the covariance itself)."""
    uncertainty: bool = False
    """Also report coverage, recalibrated coverage, sharpness, NLL and energy score (paper-mode models
    need --samples)."""
    json: Path | None = None
    """Also write the results as JSON to this file (-: to stdout, every other message to stderr)."""
    task: Annotated[TaskConfig, tyro.conf.OmitArgPrefixes] = TaskConfig()
    """Node-group datasets: the groups, rate and split of the windows (default: the model's)."""
    stride: int = 1
    """Node-group datasets: step between windows (1: every window, protocol all)."""
    online: bool = False
    """Also replay every recording of the subjects (or split parts) frame by frame, one stream per subject
    or part, through the online calibration of the streaming Predictor; JSON key online (model and
    isotropic ball, docs/UNCERTAINTY.md). --protocol still selects the offline windows."""
    online_step: float | None = None
    """--online: the update's step of the log factor per scored forecast (default: the step stored with the
    model's calibration, else detgn.config.ONLINE_STEP)."""
    volume: bool = False
    """Also report the human's occupied volume over the horizon at p = 0.95 and 0.99 (the union of the
    joints' ellipsoids, m^3) beside ISO 13855's separation distance K T + C (JSON key occupied_volume;
    docs/UNCERTAINTY.md)."""
    volume_every: int = 16
    """--volume: every k-th window of each action."""


@dataclass(frozen=True)
class AssembleConfig:
    """Assemble members trained as separate jobs (`detgn train --member k`) into one ensemble."""

    runs: tuple[Path, ...]
    """Run folders (or best.safetensors files, or shipped model names) of the members, in member order."""
    out: Path = Path("runs/assembled")
    """Folder for the assembled ensemble's best.safetensors."""
    overwrite: bool = False
    """Replace an ensemble already in --out (its best.safetensors; a calibration.json there is removed:
    it belongs to the weights replaced)."""


@dataclass(frozen=True)
class CalibrateConfig(DeviceOption):
    """Fit the split-conformal recalibration and the isotropic baseline on validation windows and
    store them with the model (run folder / calibration.json), for evaluation on other subjects."""

    model: Path
    """Trained run folder (or its .safetensors: calibration.json is written beside it); not a shipped
    model."""
    data: Annotated[DataConfig, tyro.conf.OmitArgPrefixes] = DataConfig()
    """Validation windows to fit on, never the test subject's (node-group datasets: the groups, fps and
    split seed are the run's)."""
    samples: int | None = None
    """MC-dropout samples per member (default: 0 with covariance heads, the paper's 32 without)."""
    draws: int = 16
    """Covariance-heads models: trajectories drawn per member (and MC-dropout pass) from its
    predictive distribution (Student-t or Gaussian),
    for the energy score, APD and tubes (the ellipsoids come from the covariance itself)."""
    online_step: float | None = None
    """Also store this step of the online calibration (chosen on validation data with
    experiments/online_step.py); the Predictor, serve and eval --online then use it by default."""


@dataclass(frozen=True)
class DemoConfig(DeviceOption):
    """Forecast a held-out CMU walking clip with the pretrained ensemble shipped with detgn (no dataset
    needed): MPJPE and coverage next to the baselines, and the pictures of ``detgn viz``."""

    out: Path = Path("detgn-demo")
    """Output folder (its files are listed when written)."""
    samples: int | None = None
    """MC-dropout samples per member (default: 0 with covariance heads, the paper's 32 without)."""
    window: int = 60
    """Which of the clip's windows the grid and the animation show."""
    gif: bool = True
    """Also write the animation (forecast.gif)."""
    seed: int = 0
    """Seed of the MC-dropout masks."""


@dataclass(frozen=True)
class VizConfig(DeviceOption):
    """Draw a trained ensemble's forecast of one window and its uncertainty (headless): forecast_grid.png,
    forecast.gif, error_vs_horizon.png, reliability.png, JSON, and optionally forecast.rrd / forecast_bag/.
    Node-group datasets draw the target group's forecast, and the model's context groups (partner, robot)
    as observed, in green."""

    model: Path
    """Trained run folder (or .safetensors, or a shipped model name); its calibration.json, if any,
    recalibrates the ellipsoids (else they are cross-fitted over two folds of the windows)."""
    data: Annotated[DataConfig, tyro.conf.OmitArgPrefixes] = DataConfig()
    """The windows: the numbers and plots are over those of --actions (default: every action), and the
    drawn window is one of the first of --actions (default: the first action with windows)."""
    task: Annotated[TaskConfig, tyro.conf.OmitArgPrefixes] = TaskConfig()
    """Node-group datasets: the groups, rate and split of the windows (default: the model's)."""
    window: int | None = None
    """Index of the drawn window among the windows of its action (default: the window whose forecast
    horizon moves most, by the mean path length of the predicted joints from the last observed frame to
    the last forecast frame; the first of equals)."""
    file: Path | None = None
    """A recording in the --dataset format instead (every window at stride 1; its action: the first of
    --actions, else the recording's); --root, --subjects and --protocol do not apply."""
    out: Path = Path("viz")
    """Output folder."""
    draw: Annotated[VizOptions, tyro.conf.OmitArgPrefixes] = VizOptions()
    """What to draw and write (detgn.viz.options.VizOptions)."""
    calibrated: bool = True
    """Use the run's calibration.json (if fitted on other subjects) for the numbers and the drawn ellipsoids
    and tubes (else: factors cross-fitted over two folds of the windows)."""
    seed: int = 0
    """Seed of the MC-dropout masks."""


@dataclass(frozen=True)
class ExportConfig:
    """Export a trained ensemble's sampling graph as one ONNX graph (onnxruntime draws new samples on
    every run). Input ``observed_mm`` (B, N, C) mm, B a dynamic batch of windows; outputs ``mean_mm``
    (B, T, J, 3), ``center_mm`` (B, T, J, 3), ``covariance_mm2`` (B, T, J, 3, 3) and ``samples_mm``
    (B, K, T, J, 3) (docs/REALTIME.md, The ONNX graph)."""

    model: Path
    """Trained run folder (its best.safetensors), a .safetensors ensemble or a shipped model name."""
    onnx: Path = Path("model.onnx")
    """The .onnx file to write."""
    samples: int | None = None
    """S, MC-dropout samples per member, fixed in the graph (default: 0 with covariance heads, else 32)."""
    draws: int = 16
    """Covariance-heads models: trajectories drawn per member (and MC-dropout pass) from its
    predictive distribution (Student-t or Gaussian),
    for the energy score, APD and tubes (the ellipsoids come from the covariance itself)."""
    opset: int = 18
    """ONNX opset (>= 17)."""
    exporter: Literal["dynamo", "legacy"] = "legacy"
    """torch.onnx exporter: legacy (TorchScript tracing, fast to export) or dynamo (torch.export)."""


@dataclass(frozen=True)
class BenchConfig(DeviceOption):
    """Latency of the streaming predictor's step (forward pass + ellipsoids) per backend and (M, S)."""

    presets: tuple[str, ...] = ("paper", "cpu", "realtime")
    """Model presets to time (random weights: speed does not depend on them)."""
    runs: tuple[Path, ...] = ()
    """Also time these trained run folders (or shipped model names)."""
    backends: tuple[Backend, ...] = ("torch", "torch-bf16", "torch-compile", "torch-compile-bf16", "onnx")
    """Predictor backends."""
    ensembles: tuple[str, ...] = ("1x1", "3x1", "3x32")
    """(M members) x (S samples per member) cases."""
    heads: bool = False
    """Time the presets with covariance heads (their ellipsoids need no MC samples: try S = 0)."""
    draws: int = 8
    """Covariance heads: trajectories drawn per member and pass for the Forecast's samples."""
    steps: int = 500
    """Timed steps per case (after the window is full and the warm-up)."""
    warmup: int = 50
    """Untimed steps per case."""
    threads: int = 0
    """Network threads (0: library default)."""
    json: Path | None = Path("bench_predictor.json")
    """Write the rows and the machine to this file (-: to stdout, every other message to stderr)."""


@dataclass(frozen=True)
class DataCheckConfig:
    """Check a data folder: per dataset what is present and missing, and the files' sizes and SHA-256
    against the manifest shipped with detgn (docs/DATA.md). Exit code 1 when an expected file is
    missing, a checksum differs or a dataset asked for is absent."""

    command: tyro.conf.Positional[Literal["check"]]
    """What to do: check."""
    root: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="ROOT")]
    """The data folder (one subfolder per dataset, as DETGN_DATA names it) or one dataset's folder."""
    datasets: tuple[str, ...] = ()
    """Only these datasets (h36m, cmu, handover, icl, npz), each then required (default: every one
    found)."""
    json: bool = False
    """Print the report as JSON on stdout instead of lines."""
