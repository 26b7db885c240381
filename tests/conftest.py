"""Shared fixtures: the real data folder (tests needing it skip with a reason when it is absent) and
an isolated conversion cache per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def shared(subdir: str) -> Path:
    """``../shared/data/<subdir>``, or skip the test with the reason."""
    path = SHARED_DATA / subdir
    if not path.is_dir():
        pytest.skip(f"real data not available: {path} is absent (it is present in CI)")
    return path


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    import os

    os.environ["DETGN_CACHE_DIR"] = str(tmp_path_factory.mktemp("detgn-cache"))
