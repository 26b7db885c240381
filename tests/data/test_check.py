"""``detgn data check`` (:mod:`detgn.data.check`): presence, sizes, SHA-256 and folder digests against a
manifest; the parent layout and one dataset's folder; the JSON; the exit code."""

from __future__ import annotations

import json

import pytest
from conftest import recording, shared

from detgn.cli import main
from detgn.data.check import build_manifest, check_data, load_manifest, report_json
from detgn.data.fileformat import write_recording


@pytest.fixture
def tree(tmp_path):
    """A data folder with a small ``h36m`` (two subjects) and ``icl_assembly``, and its manifest."""
    home = tmp_path / "data"
    for rel, text in {
        "h36m/S1/walking_1.txt.gz": "a" * 10, "h36m/S1/walking_2.txt.gz": "b" * 20,
        "h36m/S11/walking_1.txt.gz": "c" * 30, "icl_assembly/Task1/Human1/trial1.txt": "1 2 3\n",
    }.items():  # fmt: skip
        (home / rel).parent.mkdir(parents=True, exist_ok=True)
        (home / rel).write_text(text)
    manifest = build_manifest({"h36m": home / "h36m", "icl": home / "icl_assembly"}, subset=1)
    return home, manifest


def test_a_complete_folder_is_ok_and_absent_datasets_are_listed(tree):
    home, manifest = tree
    reports = {r.dataset: r for r in check_data(home, manifest=manifest)}
    assert set(reports) == {"h36m", "cmu", "handover", "icl"}
    assert reports["h36m"].verdict == "ok" and (reports["h36m"].found, reports["h36m"].expected) == (3, 3)
    assert reports["cmu"].verdict == "absent" and not reports["cmu"].failed
    assert report_json(home, list(reports.values()))["ok"]


def test_missing_files_sizes_and_contents_are_found(tree):
    home, manifest = tree
    (home / "h36m/S1/walking_2.txt.gz").unlink()
    (home / "h36m/S11/walking_1.txt.gz").write_text("x" * 30)  # same size, other bytes
    (home / "h36m/S5").mkdir()
    (home / "h36m/S5/walking_1.txt.gz").write_text("test subject")  # not in the manifest: unchecked
    (home / "icl_assembly/Task1/Human1/trial1.txt").write_text("1 2 3 4\n")
    r = {r.dataset: r for r in check_data(home, manifest=manifest)}
    assert r["h36m"].missing == ["S1/walking_2.txt.gz"] and r["h36m"].verdict == "mismatch"
    assert r["h36m"].digest_mismatch == ["S11"] and r["h36m"].unchecked == ["S5/walking_1.txt.gz"]
    assert r["icl"].size_mismatch == ["Task1/Human1/trial1.txt"] and r["icl"].failed
    assert "missing: 1: S1/walking_2.txt.gz" in r["h36m"].format()


def test_one_dataset_folder_by_name_or_content_and_required_datasets(tree, tmp_path):
    home, manifest = tree
    (only,) = check_data(home / "h36m", manifest=manifest)
    assert only.dataset == "h36m" and only.verdict == "ok"
    renamed = home / "h36m"
    renamed.rename(tmp_path / "human36m")
    (only,) = check_data(tmp_path / "human36m", manifest=manifest)  # known by its files
    assert only.dataset == "h36m" and only.verdict == "ok"
    (asked,) = check_data(home, ("cmu",), manifest=manifest)
    assert asked.verdict == "absent" and asked.failed  # asked for: its absence fails the check


def test_own_recordings_are_read_and_handover_pickles_are_pointed_to_the_converter(tmp_path):
    write_recording(tmp_path / "takes" / "take01.npz", recording())
    (tmp_path / "takes" / "broken.npz").write_bytes(b"not a zip")
    (own,) = check_data(tmp_path / "takes", manifest={})
    assert own.dataset == "npz" and own.found == 2 and list(own.invalid) == ["broken.npz"] and own.failed
    (tmp_path / "handover").mkdir()
    (tmp_path / "handover" / "motion_normal_0.pkl").write_bytes(b"\x80")
    (hand,) = check_data(tmp_path / "handover", manifest={})
    assert hand.dataset == "handover" and "experiments/handover_pickles_to_npz.py" in hand.notes[0]


def test_the_cli_prints_lines_or_json_and_exits_1_on_a_problem(tree, monkeypatch, capsys):
    home, manifest = tree
    monkeypatch.setattr("detgn.data.check.load_manifest", lambda path=None: manifest)
    main(["data", "check", str(home)])
    out = capsys.readouterr().out
    assert "h36m      ok:" in out and "cmu       absent" in out and out.rstrip().endswith("data check: ok")
    (home / "h36m/S1/walking_1.txt.gz").unlink()
    with pytest.raises(SystemExit) as exit_:
        main(["data", "check", str(home), "--json"])
    assert exit_.value.code == 1
    result = json.loads(capsys.readouterr().out)  # stdout holds the JSON alone
    assert result["ok"] is False and result["datasets"]["h36m"]["missing"] == ["S1/walking_1.txt.gz"]


def test_the_shipped_manifest_matches_the_real_data():
    root = shared("h36m").parent
    manifest = load_manifest()
    assert set(manifest) == {"h36m", "cmu", "handover", "icl"}
    reports = check_data(root, manifest=manifest)
    assert all(r.verdict == "ok" for r in reports), [r.format() for r in reports if r.verdict != "ok"]
    assert sum(r.expected for r in reports) == 166 + 72 + 900 + 21
