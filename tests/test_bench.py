"""The benchmark (:mod:`detgn.bench`): rows time every step of a predictor."""

from __future__ import annotations

import pytest
from conftest import NAMES, tiny_model

from detgn.model.io import save_ensemble
from detgn.model.tgn import TGN


@pytest.fixture(scope="module")
def model() -> TGN:
    return tiny_model()


def test_bench_rows_time_every_step(model, tmp_path):
    from detgn.bench import benchmark, format_rows

    save_ensemble(model, tmp_path / "best.safetensors", {"joints": list(NAMES)})
    rows = benchmark((str(tmp_path),), ("torch",), ((1, 2),), isolate=False, steps=7, warmup=2)
    (row,) = rows
    assert row["forecasts"] == 7 and row["members"] == 1 and row["samples"] == 2
    assert 0.0 < row["p50_ms"] <= row["p99_ms"] <= row["max_ms"] and row["peak_rss_mib"] > 0.0
    assert 0.0 < row["cpu_p50_ms"] <= row["cpu_p99_ms"]
    assert row["params_per_member"] == sum(p.numel() for p in model.parameters()) // 2
    assert "torch" in format_rows(rows)
    # a preset with covariance heads and no MC dropout: ellipsoids from the predicted covariance
    (heads,) = benchmark(("realtime",), ("torch",), ((1, 0),), isolate=False, steps=3, warmup=1, heads=True)
    assert heads["heads"] and heads["forecasts"] == 3 and heads["samples"] == 0
    assert format_rows([heads]).splitlines()[1].split()[5] == "8"  # D: the default draws
