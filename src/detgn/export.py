"""ONNX export of the whole ensemble's predictive distribution (one graph), and loading it in onnxruntime.

The exported graph is :class:`detgn.model.sampling.SamplingGraph` for a fixed ``S`` (MC-dropout passes
per member) and ``draws`` (trajectories per component, covariance-heads models), over a dynamic batch of
``B`` windows (axis ``batch``), every output batch first:

- input ``observed_mm``: ``(B, N, C)`` float32, observed windows at the model's rate, oldest first, mm
  (``C = C_x + C_y``: human joints flattened ``x, y, z`` per joint in the info's joint order, then the
  context nodes);
- outputs ``mean_mm`` ``(B, T, J, 3)`` (ensemble, dropout off), ``center_mm`` ``(B, T, J, 3)`` and
  ``covariance_mm2`` ``(B, T, J, 3, 3)`` (the predictive distribution's moments, mm and mm^2) and
  ``samples_mm`` ``(B, K, T, J, 3)`` (trajectories, component major), mm.

Dropout masks are ``RandomUniformLike`` nodes and the heads' draws ``RandomNormalLike`` nodes of the
batch's shape, so every ``run`` draws new samples, and every window its own. Student-t heads: ONNX has no
gamma sampler, so the trajectories' scale mixing is the Wilson-Hilferty approximation
(:func:`detgn.model.predictive.mixing`; the moments are exact). The file's metadata (``metadata_props``)
holds ``format``, ``config`` (the :class:`TGNConfig` as JSON), ``samples``, ``draws``, ``info`` (the
run's info: joints, dataset, ...), ``fps``, ``io`` (JSON: the input's and outputs' names, shapes, dtypes
and units, the joint order and the number of context joints; :func:`graph_io`) and, for Student-t heads,
``dof`` (JSON list: the degrees of freedom of the levels per frame). For users outside Python:
docs/REALTIME.md, section "The ONNX graph".
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
from torch import nn

from detgn.fileio import atomic_named_path
from detgn.model.sampling import SamplingGraph
from detgn.model.tgn import TGN, TGNConfig

if TYPE_CHECKING:
    import onnx

FORMAT = "detgn-onnx-sampling"
INPUT_NAME = "observed_mm"
OUTPUT_NAMES = ("mean_mm", "center_mm", "covariance_mm2", "samples_mm")

BATCH = "batch"
"""The name of the graph's dynamic batch axis (axis 0 of the input and of every output)."""

Exporter = Literal["dynamo", "legacy"]


class BatchFirst(nn.Module):
    """The export's form of a :class:`SamplingGraph`: ``(B, N, C)`` windows in, every output batch first
    (the graph's samples come out ``(K, B, T, J, 3)``; here ``(B, K, T, J, 3)``)."""

    def __init__(self, graph: SamplingGraph) -> None:
        super().__init__()
        self.sampling = graph  # not `graph`: the dynamo exporter's GraphModule has an attribute of that name

    def forward(self, observed_mm: torch.Tensor) -> tuple[torch.Tensor, ...]:
        mean, center, cov, samples = self.sampling(observed_mm)
        return mean, center, cov, samples.transpose(0, 1)


def graph_io(cfg: TGNConfig, sample_count: int, joints: list[str] | None, batch: bool = True) -> dict:
    """The exported graph's input and outputs (name, shape with ``"batch"`` for the dynamic axis, or 1
    for a one-window graph (``batch=False``), dtype, unit, meaning), ``joints`` (the ``J`` names in the
    order of the joint axes and of the input's first ``3 J`` channels; None if the info has none) and
    ``context_joints`` (``C_y / 3``): the ``io`` metadata."""
    n, t, j = cfg.input_frames, cfg.output_frames, cfg.human_nodes // 3
    lead = BATCH if batch else 1

    def tensor(name: str, shape: tuple, unit: str, meaning: str) -> dict:
        return {"name": name, "shape": [lead, *shape], "dtype": "float32", "unit": unit, "meaning": meaning}

    channels = "x, y, z per joint in `joints` order, then x, y, z per context joint"
    return {
        "inputs": [
            tensor(INPUT_NAME, (n, cfg.nodes), "mm", f"observed windows, oldest frame first; {channels}")
        ],
        "outputs": [
            tensor(OUTPUT_NAMES[0], (t, j, 3), "mm", "point forecast: all members, dropout off, averaged"),
            tensor(OUTPUT_NAMES[1], (t, j, 3), "mm", "mean of the predictive distribution"),
            tensor(OUTPUT_NAMES[2], (t, j, 3, 3), "mm^2", "covariance of the predictive distribution"),
            tensor(OUTPUT_NAMES[3], (sample_count, t, j, 3), "mm", "sampled trajectories, component major"),
        ],
        "joints": joints,
        "context_joints": cfg.context_nodes // 3,
    }


def _declare_shape(value: onnx.ValueInfoProto, shape: list) -> None:
    """Overwrite the declared shape of a graph input or output (the exporters name inferred dims)."""
    dims = value.type.tensor_type.shape.dim
    del dims[:]
    for d in shape:
        if isinstance(d, str):
            dims.add(dim_param=d)
        else:
            dims.add(dim_value=d)


def export_onnx(
    model: TGN,
    path: Path,
    samples: int,
    info: dict | None = None,
    fps: float = 25.0,
    opset: int = 18,
    exporter: Exporter = "legacy",
    draws: int = 0,
    batch: bool = True,
) -> Path:
    """Write ``model``'s sampling graph with ``samples`` (``S``) MC-dropout passes per member as one ONNX
    graph.

    Args:
        model: the ensemble (its ``M`` members all go into the graph).
        path: the ``.onnx`` file to write (folders are created).
        samples: ``S`` per member, fixed in the graph (0: the deterministic forecast only).
        info: stored as JSON in the metadata (joint names under ``"joints"``).
        fps: the model's frame rate, stored in the metadata.
        opset: ONNX opset (>= 17).
        exporter: ``"legacy"`` (TorchScript tracing, the default: faster to export, and
            onnxruntime runs both graphs equally fast after its optimisations) or ``"dynamo"``
            (``torch.export``; fewer nodes before optimisation; needs the ``onnxscript`` package, which
            the ``onnx`` extra does not install).
        draws: trajectories per component of a covariance-heads model (ignored without heads).
        batch: a dynamic batch axis ``B`` (the default); False: a graph of one window (``B = 1``), whose
            fixed shapes onnxruntime optimises further (the Predictor's; docs/REALTIME.md).
    Returns:
        ``path``.
    """
    import onnx  # noqa: F401  the optional ``onnx`` extra: missing, an ImportError before any work

    if opset < 17:
        raise ValueError(f"opset must be >= 17 (LayerNormalization), got {opset}")
    path = Path(path)
    graph = SamplingGraph(model, samples, draws, exact_mixing=False)  # ONNX has no gamma sampler
    cfg = model.cfg
    # batch: two windows, so SamplingGraph's batch path is traced (its one-window path broadcasts one row)
    example = torch.zeros(2 if batch else 1, cfg.input_frames, cfg.nodes)
    dynamic: dict[str, Any]  # the exporter's keyword: dynamic_shapes (dynamo) or dynamic_axes
    if not batch:
        dynamic = {}
    elif exporter == "dynamo":
        dynamic = {"dynamic_shapes": ({0: torch.export.Dim(BATCH)},)}
    else:
        dynamic = {"dynamic_axes": {name: {0: BATCH} for name in (INPUT_NAME, *OUTPUT_NAMES)}}
    # no_grad: the inference form of the graph (MemberConv1d picks its compiled-training form when
    # traced by the dynamo exporter with gradients on)
    with atomic_named_path(path) as tmp:  # a killed or failed export leaves the old file; a link is replaced
        _export(graph, example, tmp, opset, exporter, dynamic)
        _add_metadata(tmp, model, graph, info, samples, fps, batch)
    return path


def _export(graph, example, path: Path, opset: int, exporter: str, dynamic: dict) -> None:
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer and exporter chatter about constant shapes
        torch.onnx.export(
            BatchFirst(graph),
            (example,),
            str(path),
            input_names=[INPUT_NAME],
            output_names=list(OUTPUT_NAMES),
            opset_version=opset,
            dynamo=exporter == "dynamo",
            external_data=False,
            verbose=False,
            **dynamic,
        )


def _add_metadata(path: Path, model, graph, info: dict | None, samples: int, fps: float, batch: bool) -> None:
    """Declare the graph's input and output shapes and store detgn's metadata in the ONNX file at ``path``."""
    import onnx

    cfg = model.cfg
    proto = onnx.load(str(path))
    io = graph_io(cfg, graph.sample_count, (info or {}).get("joints"), batch)
    values = {v.name: v for v in (*proto.graph.input, *proto.graph.output)}
    for tensor in (*io["inputs"], *io["outputs"]):
        _declare_shape(values[tensor["name"]], tensor["shape"])
    meta = {
        "format": FORMAT,
        "config": json.dumps(cfg.to_dict()),
        "samples": str(samples),
        "draws": str(graph.draws),
        **({"dof": json.dumps(model.level_dof())} if model.cfg.student_t else {}),
        "info": json.dumps(info or {}),
        "fps": repr(float(fps)),
        "io": json.dumps(io),
    }
    del proto.metadata_props[:]
    for key, value in meta.items():
        proto.metadata_props.add(key=key, value=value)
    onnx.save(proto, str(path))


class OnnxSampler:
    """An exported graph in onnxruntime: ``run(observed_mm)`` gives the graph's four outputs, mm, for one
    ``(N, C)`` window or a batch ``(B, N, C)``.

    Attributes:
        cfg: the stored :class:`TGNConfig`; samples: ``S``; draws; info: the stored info dict; fps.
    """

    def __init__(self, path: Path, threads: int | None = None) -> None:
        import onnxruntime as ort  # the optional ``onnx`` extra

        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        if threads:
            options.intra_op_num_threads = threads
            options.inter_op_num_threads = 1
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such ONNX graph (detgn export writes one)")
        try:
            providers = ["CPUExecutionProvider"]
            self.session = ort.InferenceSession(str(path), options, providers=providers)
        except Exception as err:  # onnxruntime's own types (InvalidProtobuf, Fail, ...) for a bad file
            why = str(err).strip().splitlines()[-1][:200] if str(err).strip() else type(err).__name__
            raise ValueError(f"{path}: not a readable ONNX graph: {why}") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("format") != FORMAT:
            raise ValueError(f"{path}: not a detgn sampling graph (format {meta.get('format')!r})")
        if len(self.session.get_inputs()[0].shape) != 3:
            raise ValueError(f"{path}: a one-window graph of an older detgn (input (N, C)); export it again")
        self.cfg = TGNConfig(**json.loads(meta["config"]))
        self.samples = int(meta["samples"])
        self.draws = int(meta.get("draws", 0))
        self.info = json.loads(meta.get("info", "{}"))
        self.fps = float(meta.get("fps", 25.0))

    def run(self, observed_mm: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(N, C)`` mm -> mean ``(T, J, 3)``, center ``(T, J, 3)``, covariance ``(T, J, 3, 3)`` (mm^2)
        and samples ``(K, T, J, 3)``, float32 mm (:class:`detgn.model.sampling.SamplingGraph`); ``(B, N, C)``
        -> the same with a leading ``B`` axis (samples ``(B, K, T, J, 3)``)."""
        x = np.ascontiguousarray(observed_mm, dtype=np.float32)
        single = x.ndim == 2
        out = self.session.run(list(OUTPUT_NAMES), {INPUT_NAME: x[None] if single else x})
        return tuple(o[0] for o in out) if single else tuple(out)
