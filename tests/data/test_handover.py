"""The handover loader (:mod:`detgn.data.handover`, .npz): real shared files and small malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED_DATA

from data.conftest import need
from detgn.data.handover import load_handover, load_handover_file
from detgn.data.motion import DataError

HANDOVER = SHARED_DATA / "handover"


def test_handover_first_file() -> None:
    need(HANDOVER)
    rec = load_handover_file(HANDOVER / "motion_normal_0.npz")
    T = rec.num_frames
    assert T > 0
    for person in (rec.giver, rec.receiver):
        assert person.positions.shape == (T, 34, 3)
        assert person.positions.dtype == np.float32
        assert person.units == "m"
        assert person.fps == 30.0
        assert person.skeleton.name == "zed34"
    assert rec.object_position.shape == (T, 3)
    assert rec.object_quaternion.shape == (T, 4)
    np.testing.assert_allclose(np.linalg.norm(rec.object_quaternion, axis=1), 1.0, atol=1e-5)
    assert rec.meta["motion_index"] == 0
    assert rec.meta["source"].endswith("motion_normal_0.npz")
    # Metres: upper arm (LeftShoulder-LeftElbow) of an adult.
    skel = rec.giver.skeleton
    sh, el = skel.index(["LeftShoulder", "LeftElbow"])
    upper = np.linalg.norm(rec.giver.positions[:, sh] - rec.giver.positions[:, el], axis=-1)
    assert 0.15 < np.median(upper) < 0.45


def test_handover_all_files_sorted() -> None:
    need(HANDOVER)
    recordings, missing = load_handover(HANDOVER)
    indices = [r.meta["motion_index"] for r in recordings]
    assert indices == sorted(indices)
    assert len(recordings) == len(list(HANDOVER.glob("motion_normal_*.npz")))
    assert missing == [
        HANDOVER / f"motion_normal_{i}.npz" for i in range(indices[-1]) if i not in set(indices)
    ]
    assert {r.fps for r in recordings} == {30.0}


def test_handover_requested_missing_is_listed() -> None:
    need(HANDOVER)
    recordings, missing = load_handover(HANDOVER, indices=[2, 1, 999_999])
    assert [r.meta["motion_index"] for r in recordings] == [1, 2]
    assert missing == [HANDOVER / "motion_normal_999999.npz"]


def _fields(T: int = 6) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    quat = rng.normal(size=(T, 4))
    return {
        "pose_giver": (rng.normal(size=(T, 34, 3)) + 1.0).astype(np.float32),
        "pose_receiver": (rng.normal(size=(T, 34, 3)) + 1.0).astype(np.float32),
        "pose_object": (rng.normal(size=(T, 3)) + 1.0).astype(np.float32),
        "quat_object": (quat / np.linalg.norm(quat, axis=1, keepdims=True)).astype(np.float32),
        "fps": np.array(30, dtype=np.int32),
    }


def _write(tmp_path: Path, fields: dict[str, np.ndarray], index: int = 7) -> Path:
    path = tmp_path / f"motion_normal_{index}.npz"
    np.savez(path, **fields)
    return path


def test_handover_synthetic_valid(tmp_path: Path) -> None:
    rec = load_handover_file(_write(tmp_path, _fields()))
    assert rec.num_frames == 6
    assert rec.meta["motion_index"] == 7
    assert rec.giver.meta["role"] == "giver"


def test_handover_missing_field(tmp_path: Path) -> None:
    fields = _fields()
    del fields["quat_object"]
    with pytest.raises(DataError, match=r"motion_normal_7\.npz.*quat_object"):
        load_handover_file(_write(tmp_path, fields))


def test_handover_wrong_shape(tmp_path: Path) -> None:
    fields = _fields()
    fields["pose_giver"] = fields["pose_giver"][:, :25]
    with pytest.raises(DataError, match=r"motion_normal_7\.npz: field pose_giver: shape \(6, 25, 3\)"):
        load_handover_file(_write(tmp_path, fields))


def test_handover_mismatched_frame_counts(tmp_path: Path) -> None:
    fields = _fields()
    fields["pose_object"] = fields["pose_object"][:-1]
    with pytest.raises(DataError, match=r"different frame counts.*pose_object 5"):
        load_handover_file(_write(tmp_path, fields))


def test_handover_nan_names_field_and_frame(tmp_path: Path) -> None:
    fields = _fields()
    fields["pose_receiver"][3, 10, 1] = np.nan
    with pytest.raises(DataError) as err:
        load_handover_file(_write(tmp_path, fields))
    message = str(err.value)
    assert "motion_normal_7.npz" in message
    assert "pose_receiver" in message
    assert "frame 3" in message


def test_handover_truncated_npz(tmp_path: Path) -> None:
    path = _write(tmp_path, _fields())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match=r"motion_normal_7\.npz.*truncated or corrupt"):
        load_handover_file(path)


def test_handover_point_at_origin_and_bad_quaternion(tmp_path: Path) -> None:
    fields = _fields()
    fields["pose_giver"][2, 5] = 0.0
    with pytest.raises(DataError, match=r"pose_giver: frame 2, joint 5 \(LeftShoulder\).*\(0, 0, 0\)"):
        load_handover_file(_write(tmp_path, fields))
    fields = _fields()
    fields["quat_object"][4] = 0.0
    with pytest.raises(DataError, match="quat_object: frame 4"):
        load_handover_file(_write(tmp_path, fields))


def test_load_handover_skip_invalid(tmp_path: Path) -> None:
    _write(tmp_path, _fields(), index=0)
    broken = _fields()
    broken["pose_giver"][1, 0, 0] = np.inf
    bad = _write(tmp_path, broken, index=2)
    with pytest.raises(DataError, match="pose_giver: frame 1"):
        load_handover(tmp_path)
    with pytest.warns(UserWarning, match="motion_normal_2"):
        recordings, skipped = load_handover(tmp_path, skip_invalid=True)
    assert [r.meta["motion_index"] for r in recordings] == [0]
    assert skipped == [tmp_path / "motion_normal_1.npz", bad]  # gap in the numbering, then invalid


def _converter():
    """``experiments/handover_pickles_to_npz.py``, the one-off conversion of the authors' pickles."""
    import importlib.util

    path = Path(__file__).parents[2] / "experiments" / "handover_pickles_to_npz.py"
    spec = importlib.util.spec_from_file_location("handover_pickles_to_npz", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_authors_pickles_convert_to_the_npz_detgn_reads(tmp_path) -> None:
    import pickle

    need(HANDOVER)
    with np.load(HANDOVER / "motion_normal_0.npz") as f:
        fields = {
            k: f[k].astype(np.float64) for k in ("pose_giver", "pose_receiver", "pose_object", "quat_object")
        }
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "motion_normal_0.pkl").write_bytes(pickle.dumps(fields))  # as the authors publish it
    (tmp_path / "src" / "motion_normal_1.pkl").write_bytes(pickle.dumps({"pose_giver": Path("x")}))
    converter = _converter()
    assert converter.main([str(tmp_path / "src"), str(tmp_path / "out")]) == 1  # one refused
    with (
        np.load(tmp_path / "out" / "motion_normal_0.npz") as out,
        np.load(HANDOVER / "motion_normal_0.npz") as ref,
    ):
        assert sorted(out.files) == sorted(ref.files) and float(out["fps"]) == 30.0
        for key in ref.files:
            np.testing.assert_array_equal(out[key], ref[key])  # the shared copy is this conversion's
    assert not (tmp_path / "out" / "motion_normal_1.npz").exists()
    with pytest.raises(pickle.UnpicklingError, match="refusing to construct pathlib"):
        converter.convert(tmp_path / "src" / "motion_normal_1.pkl", tmp_path / "out" / "x.npz")
