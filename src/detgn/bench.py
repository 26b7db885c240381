"""Latency of :meth:`detgn.realtime.predictor.Predictor.step` per backend and ensemble size
(``detgn bench``).

``D`` in the table: trajectories drawn per member and pass of a covariance-heads model ("-": the
paper's mode, no heads).

Each configuration (preset or run, backend, ``M``, ``S``) runs in its own spawned process, so its
peak resident memory (``ru_maxrss``, which includes the Python and library runtime) and its thread
settings are its own; it is set up as a serving process is (torch's threads before the predictor is
made, the collector frozen after: :func:`~detgn.realtime.predictor.set_torch_threads`,
:func:`~detgn.realtime.predictor.freeze_gc`). A configuration feeds a synthetic 25 fps stream (a
rest pose plus a slow random walk, mm) until the window is full, runs ``warmup`` steps, then times
``steps`` calls of ``step``, each including the forward pass and the level-``p`` joint ellipsoids.
Latencies are wall-clock milliseconds per step (p50, p99, max) and the process CPU time per step
(p50, p99), which leaves out time spent waiting for a core: a wall p99 well above the CPU p99 is
time the step spent off the CPU (on a virtual machine: hypervisor steal). The model weights are random
unless a run folder is given: the cost does not depend on their values.

On a virtual machine the hypervisor may run other guests on "our" cores: the share of the machine's
CPU time stolen that way while a case ran (``steal``, from ``/proc/stat``) is reported with it, as
is the share other processes of this machine used (``busy_other``): latencies measured with either
well above zero are upper bounds.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import platform
import resource
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from detgn.cpu import cpu_description  # re-exported: benchmarks name the CPU through detgn.bench

if TYPE_CHECKING:
    from detgn.config import Backend, Device

ENSEMBLES: tuple[tuple[int, int], ...] = ((1, 1), (3, 1), (3, 32))
"""(M, S) pairs of the benchmark: one model, the ensemble, the ensemble with paper-size MC sampling."""


@dataclass(frozen=True)
class BenchCase:
    """One benchmarked configuration."""

    model: str
    """A preset name (``paper``, ``cpu``; random weights), a run folder or a shipped model name."""
    backend: Backend
    """Predictor backend (``auto``, ``torch``, ``torch-bf16``, ``onnx``, ...)."""
    members: int
    """M (a run folder's ensemble must have at least M members; the first M are used)."""
    samples: int
    """S, MC-dropout samples per member."""
    heads: bool = False
    """Presets: with covariance heads (the ellipsoids then come from the predicted covariances)."""
    draws: int = 8
    """Covariance heads: trajectories drawn per member and pass (PredictorConfig.draws)."""
    steps: int = 500
    """Timed steps."""
    warmup: int = 50
    """Untimed steps after the window is full."""
    threads: int = 0
    """Network threads (0: library default)."""
    p: float = 0.95
    """Ellipsoid level."""
    seed: int = 0
    """Seed of the weights (presets) and of the synthetic stream."""
    device: Device = "auto"
    """Where the torch backends run (:attr:`detgn.config.PredictorConfig.device`; onnx: the CPU)."""


def _model(case: BenchCase):
    import torch

    from detgn.model.io import load_ensemble, member_state
    from detgn.model.shipped import resolve_model
    from detgn.model.tgn import PRESETS, TGN, preset

    if case.model in PRESETS:
        torch.manual_seed(case.seed)
        model = TGN(preset(case.model, members=case.members, covariance_heads=case.heads))
        with torch.no_grad():  # an untrained head forecasts zero velocity; give the samples a spread
            model.fc_w.normal_(0.0, 0.02)
            if case.heads:
                model.fc_cov_w.normal_(0.0, 0.02)
        return model.eval(), {}
    model, info = load_ensemble(resolve_model(case.model)[0])
    # the synthetic poses are not this person's: the stream's bone checks would refuse every frame, and
    # the cost of a step does not depend on them
    info = {k: v for k, v in info.items() if k not in ("segments", "bone_range_mm")}
    if model.cfg.members < case.members:
        raise ValueError(f"{case.model}: {model.cfg.members} members, the case needs {case.members}")
    first = list(range(case.members))
    small = TGN(model.cfg.subset(first))
    small.load_state_dict(member_state(model, first))
    return small.eval(), info


def run_case(case: BenchCase) -> dict:
    """Time one configuration in this process; returns the result row (ms, MiB)."""
    from detgn.config import resolve_device
    from detgn.realtime.predictor import Predictor, PredictorConfig, freeze_gc, set_torch_threads

    model, info = _model(case)
    session_threads = (case.threads or None) if case.backend == "onnx" else None
    cfg = PredictorConfig(backend=case.backend, samples=case.samples, draws=case.draws, p=case.p,
                          threads=session_threads, device=case.device)  # fmt: skip
    # the two process-wide steps of a serving process, timed with it: torch's threads (every backend,
    # as a serving process would set them), and the collector frozen once the predictor is made
    set_torch_threads(case.threads)
    predictor = Predictor(model, info, cfg)
    freeze_gc()
    rng = np.random.default_rng(case.seed)
    joints, ctx = predictor.joints, predictor.context_joints
    pose = rng.normal(0.0, 300.0, (joints, 3))
    context = rng.normal(0.0, 300.0, (ctx, 3)) if ctx else None
    walk = rng.normal(0.0, 2.0, (case.warmup + case.steps + model.cfg.input_frames, joints, 3)).cumsum(0)
    wall, cpu = np.empty(case.steps), np.empty(case.steps)
    i = 0
    for i in range(model.cfg.input_frames + case.warmup):
        predictor.step(pose + walk[i], i / predictor.fps, context)
    ok = 0
    for k in range(case.steps):
        i += 1
        c0, t0 = time.process_time(), time.perf_counter()
        result = predictor.step(pose + walk[i], i / predictor.fps, context)
        wall[k], cpu[k] = time.perf_counter() - t0, time.process_time() - c0
        ok += result.ok
    wall, cpu = wall * 1e3, cpu * 1e3
    params = sum(p.numel() for p in model.parameters()) // model.cfg.members
    return {
        **asdict(case),
        "backend": predictor.config.backend,  # "auto" resolved
        "device": "onnxruntime CPU" if predictor.config.backend == "onnx" else resolve_device(case.device),
        "heads": model.cfg.covariance_heads,
        "params_per_member": params,
        "joints": joints,
        "output_frames": model.cfg.output_frames,
        "input_frames": model.cfg.input_frames,
        "forecasts": ok,
        "p50_ms": float(np.percentile(wall, 50)),
        "p99_ms": float(np.percentile(wall, 99)),
        "max_ms": float(wall.max()),
        "cpu_p50_ms": float(np.percentile(cpu, 50)),
        "cpu_p99_ms": float(np.percentile(cpu, 99)),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


CpuTimes = tuple[float, float, float]
"""``(total, steal, busy)`` machine-wide CPU seconds so far, all cores (:func:`cpu_times`)."""


def cpu_times() -> CpuTimes | None:
    """Machine-wide CPU time so far (all cores, s): ``(total, steal, busy)``; None without /proc/stat."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    except OSError:
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (float(v) for v in fields[:8])
    tick = os.sysconf("SC_CLK_TCK")
    total = user + nice + system + idle + iowait + irq + softirq + steal
    return total / tick, steal / tick, (user + nice + system + irq + softirq) / tick


def load_shares(before: CpuTimes | None, after: CpuTimes | None, own_cpu_s: float) -> dict:
    """Steal and other processes' share of the machine between two :func:`cpu_times` readings."""
    if before is None or after is None or after[0] <= before[0]:
        return {"steal": None, "busy_other": None}
    total = after[0] - before[0]
    other = max(after[2] - before[2] - own_cpu_s, 0.0)
    return {"steal": (after[1] - before[1]) / total, "busy_other": other / total}


def _child(case: BenchCase, queue) -> None:
    try:
        queue.put(run_case(case))
    except Exception as err:  # reported by the parent with the case
        queue.put({"error": f"{type(err).__name__}: {err}"})


def run_isolated(case: BenchCase) -> dict:
    """:func:`run_case` in a fresh spawned process (own peak memory, own threads)."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(case, queue))
    before, c0 = cpu_times(), resource.getrusage(resource.RUSAGE_CHILDREN)
    proc.start()
    row = queue.get()
    proc.join()
    after, c1 = cpu_times(), resource.getrusage(resource.RUSAGE_CHILDREN)
    if "error" in row:
        raise RuntimeError(f"bench case {case}: {row['error']}")
    own = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    return {**row, **load_shares(before, after, own)}


def machine() -> dict:
    """What the numbers were measured on."""
    import torch

    try:
        import onnxruntime

        ort = onnxruntime.__version__
    except ImportError:
        ort = None
    return {
        **cpu_description(),
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "onnxruntime": ort,
        "torch_threads_default": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
    }


def results(rows: list[dict]) -> dict:
    """The JSON document of a benchmark (``detgn bench --json``): ``machine`` (:func:`machine`) and the
    ``rows`` of :func:`benchmark`."""
    return {"machine": machine(), "rows": rows}


def _share(v: float | None) -> str:
    return "-" if v is None else f"{100.0 * v:.0f}%"


def format_rows(rows: list[dict]) -> str:
    """The result table, one row per configuration."""
    head = (
        f"{'model':<10} {'params/M':>9} {'backend':<11} {'M':>2} {'S':>3} {'D':>3} {'p50 ms':>8} "
        f"{'p99 ms':>8} {'max ms':>8} {'cpu p50':>8} {'cpu p99':>8} {'peak MiB':>9} {'steal':>6} {'other':>6}"
    )
    lines = [head]
    for r in rows:
        lines.append(
            f"{Path(r['model']).name:<10} {r['params_per_member'] / 1e6:>8.2f}M {r['backend']:<11} "
            f"{r['members']:>2} {r['samples']:>3} {r['draws'] if r['heads'] else '-':>3} "
            f"{r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} "
            f"{r['max_ms']:>8.2f} {r['cpu_p50_ms']:>8.2f} {r['cpu_p99_ms']:>8.2f} "
            f"{r['peak_rss_mib']:>9.0f} {_share(r.get('steal')):>6} {_share(r.get('busy_other')):>6}"
        )
    return "\n".join(lines)


def benchmark(
    models: tuple[str, ...],
    backends: tuple[Backend, ...],
    ensembles: tuple[tuple[int, int], ...] = ENSEMBLES,
    isolate: bool = True,
    **case: Any,  # BenchCase's other fields, of their types
) -> list[dict]:
    """Every ``model x backend x (M, S)`` case (:class:`BenchCase` fields in ``case``), printed as it
    finishes; returns the rows. A backend that cannot run on ``case["device"]`` is refused before any
    case runs (``ValueError``: onnx on CUDA)."""
    from detgn.config import PredictorConfig

    for backend in backends:
        PredictorConfig(backend=backend, device=case.get("device", "auto"))  # checks the pair
    rows = []
    print(format_rows([]))
    for model in models:
        for backend in backends:
            for m, s in ensembles:
                c = BenchCase(model=model, backend=backend, members=m, samples=s, **case)
                row = run_isolated(c) if isolate else run_case(c)
                rows.append(row)
                print(format_rows([row]).splitlines()[1], flush=True)
    print(recommendation(rows, str(case.get("device", "auto"))))
    return rows


def recommendation(rows: list[dict], device: str = "auto") -> str:
    """One line: the backend ``auto`` picks on this machine and why (:func:`detgn.cpu.choose_backend`),
    and the backend with the lowest p99 among ``rows`` where they time more than one."""
    from detgn.config import resolve_device
    from detgn.cpu import choose_backend

    line = f"recommended: {choose_backend(resolve_device(device)).line()}"
    timed = [r for r in rows if r.get("forecasts")]
    if len({r["backend"] for r in timed}) > 1:
        best = min(timed, key=lambda r: r["p99_ms"])
        line += (
            f"; lowest p99 measured here: {best['backend']} ({best['p99_ms']:.2f} ms, "
            f"{Path(best['model']).name}, M={best['members']}, S={best['samples']})"
        )
    return line
