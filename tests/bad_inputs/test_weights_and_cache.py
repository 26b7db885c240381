"""Issue 18 ("Nothing lost, nothing silently wrong"), items 5 and 6.

5. Broken weights: non-finite or wrongly typed tensors are a CheckpointError naming the file and the
   tensor; result JSON is always valid JSON (null for NaN/inf); every saved checkpoint gets a SHA-256
   sidecar, checked on load (runs without one still load).
6. Stale or wrong cache entries: an entry without ``positions``, of another shape or with NaN is
   rebuilt; a source edited in place with its size and mtime restored is converted again.
"""

import gzip
import json
import os
import time

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from detgn import fileio
from detgn.data.cache import cache_dir, cached_arrays
from detgn.data.cmu import load_cmu_file
from detgn.data.h36m import load_h36m_file
from detgn.model import shipped
from detgn.model.ensemble import EnsembleForecaster
from detgn.model.io import CheckpointError, atomic_save, load_ensemble, read_safetensors, save_ensemble
from detgn.model.tgn import TGN, preset


def _model() -> TGN:
    torch.manual_seed(0)
    cfg = preset("cpu", tcn_width=16, gat_heads=2, gat_attention_features=8, members=2, human_nodes=12)
    return TGN(cfg).eval()


def _strict_json(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


# ---- item 5: broken weights ---------------------------------------------------------------------
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_weight_is_refused_naming_file_and_tensor(tmp_path, bad):
    model = _model()
    state = {k: v.clone() for k, v in model.state_dict().items()}
    name = next(iter(state))
    state[name].view(-1)[3] = bad
    path = tmp_path / "run" / "best.safetensors"
    save_ensemble(model, path, {"joints": ["a"] * 4}, state=state)
    with pytest.raises(CheckpointError, match=rf"best\.safetensors: tensor '{name}' holds 1 non-finite"):
        load_ensemble(path)
    with pytest.raises(CheckpointError, match="non-finite"):
        EnsembleForecaster.from_path(path.parent)  # what `detgn eval --model RUN` loads


@pytest.mark.parametrize(
    ("dtype", "stored", "ok"),
    [
        (torch.int8, None, False),
        (torch.float64, None, False),
        (torch.float16, None, False),  # half weights without the shipped models' stored_dtype
        (torch.float16, "float16", True),
        (torch.bfloat16, "bfloat16", True),
        (torch.float32, "float16", False),
        (torch.float32, "int8", False),
    ],
    ids=["int8", "float64", "float16-unsaid", "float16", "bfloat16", "float32-said-float16", "said-int8"],
)
def test_weights_dtype_must_be_the_stored_one(tmp_path, dtype, stored, ok):
    model = _model()
    state = {k: v.to(dtype) for k, v in model.state_dict().items()}
    path = tmp_path / "m.safetensors"
    save_ensemble(model, path, {} if stored is None else {"stored_dtype": stored}, state=state)
    if ok:
        loaded, _ = load_ensemble(path)
        x = torch.randn(2, 10, 12)
        torch.testing.assert_close(loaded(x), model(x), atol=0.05, rtol=0.05)
        return
    with pytest.raises(CheckpointError, match=r"m\.safetensors: (tensor '.+' is|stored_dtype)"):
        load_ensemble(path)


def test_write_json_turns_non_finite_into_null(tmp_path):
    payload = {
        "mpjpe_mm": {"average": [1.5, float("nan"), float("inf")]},
        "apd": np.float32("nan"),
        "levels": (0.5, 0.95),
        "n": np.int64(3),
        "table": np.array([[1.0, -np.inf]]),
        "ok": True,
        "name": None,
    }
    path = fileio.write_json(tmp_path / "out" / "eval.json", payload)
    got = _strict_json(path.read_text())
    assert got == {
        "mpjpe_mm": {"average": [1.5, None, None]},
        "apd": None,
        "levels": [0.5, 0.95],
        "n": 3,
        "table": [[1.0, None]],
        "ok": True,
        "name": None,
    }
    assert not list(path.parent.glob("*.tmp")) and not list(path.parent.glob(".*.tmp"))
    # valid payloads are written exactly as before
    finite = {"a": [1.25, 2], "b": {"c": "x"}}
    assert fileio.dumps_json(finite) == json.dumps(finite, indent=2)


def test_cli_result_json_is_strict(tmp_path, monkeypatch):
    import detgn.bench
    from detgn.cli import main

    monkeypatch.setattr(detgn.bench, "benchmark", lambda *a, **k: [{"p99_ms": float("nan")}])
    main(["bench", "--json", str(tmp_path / "bench.json")])
    assert _strict_json((tmp_path / "bench.json").read_text())["rows"] == [{"p99_ms": None}]


def test_saved_checkpoint_has_a_sha256_sidecar(tmp_path):
    model = _model()
    path = tmp_path / "run" / "best.safetensors"
    save_ensemble(model, path)
    atomic_save({"x": torch.zeros(3)}, tmp_path / "run" / "last.safetensors", {"state": "{}"})
    for name in ("best.safetensors", "last.safetensors"):
        sums = tmp_path / "run" / f"{name}.sha256"
        assert sums.read_text() == f"{fileio.sha256(tmp_path / 'run' / name)}  {name}\n"
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        "best.safetensors",
        "best.safetensors.sha256",
        "last.safetensors",
        "last.safetensors.sha256",
    ]
    read_safetensors(tmp_path / "run" / "last.safetensors")
    load_ensemble(path)


def test_changed_checkpoint_is_a_one_line_checksum_error(tmp_path):
    model = _model()
    path = tmp_path / "best.safetensors"
    save_ensemble(model, path)
    data = bytearray(path.read_bytes())
    data[-5] ^= 0x01  # one weight bit: the file still parses and would load
    path.write_bytes(bytes(data))
    mismatch = r"best\.safetensors: SHA-256 [0-9a-f]{64} does not match"
    with pytest.raises(CheckpointError, match=mismatch) as err:
        load_ensemble(path)
    assert "\n" not in str(err.value) and "best.safetensors.sha256" in str(err.value)
    with pytest.raises(CheckpointError, match="does not match"):
        read_safetensors(path)  # also what `detgn train --resume` reads last.safetensors with
    # a run written before sidecars (or copied without its sidecar) loads unchecked
    path.with_name("best.safetensors.sha256").unlink()
    load_ensemble(path)


def test_run_written_without_sidecar_loads(tmp_path):
    model = _model()
    path = tmp_path / "best.safetensors"
    save_ensemble(model, path)
    tensors, metadata = read_safetensors(path)
    path.with_name("best.safetensors.sha256").unlink(missing_ok=True)
    save_file(tensors, str(path), metadata=metadata)  # as the code before this change wrote it
    loaded, _ = load_ensemble(path)
    x = torch.randn(2, 10, 12)
    torch.testing.assert_close(loaded(x), model(x))


def test_killed_between_renames_leaves_no_stale_sum(tmp_path, monkeypatch):
    """Weights renamed, then killed before the sidecar rename: the new weights load (unchecked),
    never beside the old sum."""
    model = _model()
    path = tmp_path / "best.safetensors"
    save_ensemble(model, path)
    real_replace, calls = os.replace, []

    class Killed(Exception):
        pass

    def replace_then_die(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise Killed
        real_replace(src, dst)

    monkeypatch.setattr(fileio.os, "replace", replace_then_die)
    state = {k: v + 0.5 for k, v in model.state_dict().items()}
    with pytest.raises(Killed):
        save_ensemble(model, path, state=state)
    monkeypatch.undo()
    assert not path.with_name("best.safetensors.sha256").exists()
    loaded, _ = load_ensemble(path)
    torch.testing.assert_close(loaded.state_dict(), state)


def test_ship_writes_the_sidecar_through_atomic_save(tmp_path, monkeypatch):
    model = _model()
    save_ensemble(model, tmp_path / "run" / "best.safetensors")
    monkeypatch.setattr(shipped, "models_dir", lambda: tmp_path / "models")
    dest = shipped.ship(tmp_path / "run", "tiny")
    shipped.verify(dest, tmp_path / "models" / "tiny.safetensors.sha256")
    loaded, info = load_ensemble(dest)
    assert info["stored_dtype"] == "float16" and loaded.fc_w.dtype == torch.float32


# ---- item 6: stale or wrong cache entries -------------------------------------------------------
def _expmap_file(path, frames=6, columns=99, seed=0):
    """An exp-map file of fixed-width numbers (the same size for every seed), gzipped if ``.gz``."""
    rows = np.random.default_rng(seed).normal(scale=0.3, size=(frames, columns))
    text = ("\n".join(",".join(f"{v:+.6f}" for v in r) for r in rows) + "\n").encode()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gzip.compress(text) if path.suffix == ".gz" else text)
    return path


LOADERS = {
    "h36m": (load_h36m_file, ("S1", "walking_1.txt.gz"), 99),
    "cmu": (load_cmu_file, ("train", "walking", "walking_1.txt.gz"), 117),
}


@pytest.mark.parametrize("dataset", sorted(LOADERS))
@pytest.mark.parametrize(
    "bad_entry",
    [
        {"other": np.zeros(3)},  # no positions
        {"positions": np.zeros((3, 5, 3), np.float32)},  # another joint count
        {"positions": np.zeros((3, 32 * 3), np.float32)},  # flattened
        "nan",
        {"positions": np.zeros((3, 32, 3), np.int64)},  # not floating point
    ],
    ids=["missing", "joints", "flat", "nan", "int"],
)
def test_wrong_cache_entry_is_rebuilt(tmp_path, dataset, bad_entry):
    load, parts, columns = LOADERS[dataset]
    path = _expmap_file(tmp_path.joinpath(dataset, *parts), columns=columns)
    want = load(path, use_cache=False).positions
    before = set(cache_dir().glob(f"{path.name}.*.npz"))
    load(path)
    (entry,) = set(cache_dir().glob(f"{path.name}.*.npz")) - before
    if bad_entry == "nan":
        bad = want.copy()
        bad[1, 2, 0] = np.nan
        bad_entry = {"positions": bad}
    np.savez(entry, **bad_entry)
    np.testing.assert_array_equal(load(path).positions, want)
    with np.load(entry) as data:  # and the entry is good again
        np.testing.assert_array_equal(data["positions"], want)


def test_source_edited_in_place_with_size_and_mtime_restored_is_reconverted(tmp_path):
    path = tmp_path / "source.bin"
    path.write_bytes(b"\x01" * 64)

    def build():
        return {"positions": np.frombuffer(path.read_bytes(), np.uint8).astype(np.float32).reshape(-1, 4, 4)}

    expect = {"positions": (None, 4, 4)}
    assert cached_arrays(path, "bytes", build, expect=expect)["positions"].max() == 1
    st = path.stat()
    time.sleep(0.05)  # past the kernel's coarse timestamp tick
    with open(path, "r+b") as f:  # in place: same inode, same size
        f.write(b"\x02")
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    now = path.stat()
    assert (now.st_size, now.st_mtime_ns, now.st_ino) == (st.st_size, st.st_mtime_ns, st.st_ino)
    assert cached_arrays(path, "bytes", build, expect=expect)["positions"].max() == 2


def test_h36m_edited_in_place_is_reconverted(tmp_path):
    path = _expmap_file(tmp_path / "S1" / "walking_1.txt", seed=0)
    first = load_h36m_file(path).positions
    st = path.stat()
    other = _expmap_file(tmp_path / "other" / "walking_1.txt", seed=1).read_bytes()
    assert len(other) == st.st_size
    time.sleep(0.05)  # past the kernel's coarse timestamp tick
    with open(path, "r+b") as f:
        f.write(other)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert (path.stat().st_size, path.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    got = load_h36m_file(path, use_cache=True).positions
    np.testing.assert_array_equal(got, load_h36m_file(path, use_cache=False).positions)
    assert not np.array_equal(got, first)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("members", -1, "field members: -1 is not an integer"),
        ("members", "1", "field members: '1' is not an integer"),
        ("output_frames", -5, "field output_frames: -5"),
        ("tcn_width", 10_000_000, "field tcn_width: 10000000"),
        ("input_scale", "abc", "field input_scale: 'abc'"),
        ("input_scale", 0, "field input_scale: 0 is not a positive"),
        ("input_scale", float("nan"), "field input_scale: nan"),
    ],
)
def test_bad_config_metadata_is_refused_before_the_model_is_built(tmp_path, field, value, match):
    import json

    path = tmp_path / "best.safetensors"
    save_ensemble(_model(), path)
    tensors, metadata = read_safetensors(path)
    config = json.loads(metadata["config"])
    config[field] = value
    save_file(tensors, str(path), metadata={**metadata, "config": json.dumps(config)})
    path.with_name("best.safetensors.sha256").unlink(missing_ok=True)
    with pytest.raises(CheckpointError, match=f"best.safetensors: bad config metadata: {match}"):
        load_ensemble(path)


@pytest.mark.parametrize("fps", [0, -25, "25", float("inf")])
def test_a_bad_frame_rate_in_the_metadata_is_refused(tmp_path, fps):
    import json

    path = tmp_path / "best.safetensors"
    save_ensemble(_model(), path)
    tensors, metadata = read_safetensors(path)
    info = {**json.loads(metadata.get("info", "{}")), "fps": fps}
    save_file(tensors, str(path), metadata={**metadata, "info": json.dumps(info)})
    path.with_name("best.safetensors.sha256").unlink(missing_ok=True)
    with pytest.raises(CheckpointError, match="info field fps"):
        load_ensemble(path)


def test_weights_are_read_into_memory_so_a_replaced_file_cannot_crash_the_process(tmp_path):
    """A memory-mapped checkpoint dies with SIGBUS (exit -7) when its file is truncated under it; read into
    memory, the tensors stay valid. In a child process, which a SIGBUS would kill."""
    import subprocess
    import sys
    import textwrap

    path = tmp_path / "best.safetensors"
    save_ensemble(_model(), path)
    child = textwrap.dedent(f"""
        import os
        from detgn.model.io import read_safetensors
        tensors, _ = read_safetensors({str(path)!r})
        os.truncate({str(path)!r}, 0)  # replaced in place while the tensors are alive
        print(sum(float(t.float().abs().sum()) for t in tensors.values()) > 0)
    """)
    done = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "True", (done.returncode, done.stderr[-300:])
