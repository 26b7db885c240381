"""A scene as a rerun recording (:mod:`detgn.viz.rerun_rrd`) reads back."""

from __future__ import annotations

import numpy as np
import pytest

from detgn.viz.scene import boundaries
from viz.conftest import N, T


def test_rerun_recording_reads_back(scene, tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from detgn.viz.rerun_rrd import write_rrd

    bounds = boundaries(scene, 0.95)
    path = write_rrd(scene, bounds, tmp_path / "f.rrd")
    chunks = RrdReader(path).stream().collect().stream().to_chunks()
    by_entity: dict[str, list] = {}
    for c in chunks:
        by_entity.setdefault(c.entity_path, []).append(c.to_record_batch())
    for entity in ("/world/ground_truth/bones", "/world/forecast/mean/bones", "/world/forecast/samples",
                   "/world/uncertainty/joints", "/world/uncertainty/segments", "/world/ground"):  # fmt: skip
        assert entity in by_entity, entity
    rows = {}
    for batch in by_entity["/world/uncertainty/joints"]:
        frames = batch.column("frame").to_pylist()
        half = batch.column("Ellipsoids3D:half_sizes").to_pylist()
        quats = batch.column("Ellipsoids3D:quaternions").to_pylist()
        rows.update({f - N: (np.array(h), np.array(q)) for f, h, q in zip(frames, half, quats, strict=True)})
    assert sorted(rows) == list(range(T))  # one ellipsoid set per future frame
    half, quat = rows[T - 1]
    np.testing.assert_allclose(half, bounds.ellipsoids.half_axes[T - 1] / 1000.0, rtol=1e-5)
    np.testing.assert_allclose(quat, bounds.ellipsoids.quaternion_xyzw[T - 1], atol=1e-6)
    gt_frames = sum(b.num_rows for b in by_entity["/world/ground_truth/bones"])
    assert gt_frames == N + T
