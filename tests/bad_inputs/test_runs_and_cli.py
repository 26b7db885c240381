"""Issue 18, items 1-3, 7 and 8: runs are never replaced or left stale, a local path beats a shipped
name, bad arguments and files reach the CLI user as one line (exit 2; ``--debug``: the traceback)
before any work starts."""

import shutil

import pytest
from conftest import shared, tiny_train_config

from detgn.cli import main
from detgn.model.shipped import resolve_model, shipped_names
from detgn.train import check_run_folder, train


def _one_line_error(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    return err


# item 1: an existing run is never replaced without a flag naming it


def test_training_into_a_finished_run_is_refused(tmp_path):
    (tmp_path / "best.safetensors").write_bytes(b"a finished run's weights")
    cfg = tiny_train_config(tmp_path, tmp_path).resolve()
    with pytest.raises(ValueError, match="--overwrite"):
        check_run_folder(cfg)
    with pytest.raises(ValueError, match=r"no last\.safetensors"):  # --resume with nothing to resume
        check_run_folder(tiny_train_config(tmp_path, tmp_path, resume=True).resolve())
    check_run_folder(tiny_train_config(tmp_path, tmp_path, overwrite=True).resolve())
    check_run_folder(tiny_train_config(tmp_path, tmp_path / "new").resolve())
    assert (tmp_path / "best.safetensors").read_bytes() == b"a finished run's weights"


def test_cli_refuses_an_existing_run_in_one_line(tmp_path, capsys):
    root = shared("h36m")
    (tmp_path / "metrics.csv").write_text("epoch\n")
    err = _one_line_error(capsys, ["train", "--root", str(root), "--out", str(tmp_path)])
    assert str(tmp_path) in err and "--resume" in err and "--overwrite" in err


# item 2: a kill between last.safetensors and best.safetensors / metrics.csv is completed by --resume


def test_resume_completes_the_outputs_of_the_last_epoch(tmp_path):
    from safetensors.torch import load_file

    root = shared("h36m")
    straight = train(tiny_train_config(root, tmp_path / "a"))
    killed = tmp_path / "b"
    train(tiny_train_config(root, killed))
    # as if killed after the last epoch's last.safetensors: best.safetensors and the metrics row lost,
    # and an atomic write's temporary file left behind
    shutil.copy(killed / "last.safetensors", killed / "best.safetensors")  # not the best weights
    rows = (killed / "metrics.csv").read_text().splitlines()
    (killed / "metrics.csv").write_text("\n".join(rows[:-1]) + "\n")
    (killed / ".best.safetensors.4242.tmp").write_bytes(b"half a file")
    resumed = train(tiny_train_config(root, killed, resume=True))
    a, b = load_file(str(straight)), load_file(str(resumed))
    assert a.keys() == b.keys() and all(bool((a[k] == b[k]).all()) for k in a)
    assert (killed / "metrics.csv").read_text().splitlines() == rows
    assert not (killed / ".best.safetensors.4242.tmp").exists()


def test_resume_with_changed_settings_names_the_setting_and_both_values(tmp_path):
    root = shared("h36m")
    train(tiny_train_config(root, tmp_path, max_steps=4))
    with pytest.raises(ValueError, match=r"lr = 0\.001, now 0\.002"):
        train(tiny_train_config(root, tmp_path, resume=True, lr=2e-3))


# item 3: a local folder is never shadowed by a shipped model's name


def test_an_existing_path_wins_over_a_shipped_name(tmp_path, monkeypatch):
    name = shipped_names()[0]
    (tmp_path / name).mkdir()
    monkeypatch.chdir(tmp_path)
    weights, calibration = resolve_model(name)
    assert weights.resolve() == (tmp_path / name / "best.safetensors").resolve()
    assert calibration.parent.resolve() == (tmp_path / name).resolve()


def test_calibrate_refuses_a_shipped_name_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written beside it either
    err = _one_line_error(capsys, ["calibrate", "--model", "cmu-demo-10-25", "--dataset", "cmu"])
    assert "--model cmu-demo-10-25: a shipped model; calibrate needs a run folder" in err
    assert not any(tmp_path.iterdir())
    (tmp_path / "cmu-demo-10-25").mkdir()  # a folder of that name is a run folder: checked as one
    err = _one_line_error(capsys, ["calibrate", "--model", "cmu-demo-10-25", "--root", str(tmp_path)])
    assert "shipped" not in err


# item 7: errors as one line, the traceback with --debug


def test_a_corrupt_checkpoint_is_one_line_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "run" / "best.safetensors"
    bad.parent.mkdir()
    bad.write_bytes(b"\x00" * 64)
    args = ["eval", "--model", str(bad.parent), "--root", str(tmp_path), "--subjects", "S11"]
    err = _one_line_error(capsys, args)
    assert str(bad) in err
    with pytest.raises(ValueError):
        main([*args, "--debug"])


# item 8: arguments are validated before work starts, each error naming its flag


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["eval", "--input-frames", "0"], "--input-frames 0"),
        (["eval", "--input-frames", "-3"], "--input-frames -3"),
        (["eval", "--output-frames", "0"], "--output-frames 0"),
        (["eval", "--samples", "-5"], "--samples -5"),
        (["eval", "--subjects", "S99"], "--subjects S99"),
        (["eval", "--root", "/no/such/dataset"], "--root /no/such/dataset: no such folder"),
        (["train", "--members", "0"], "--members 0"),
        (["train", "--batch-size", "0"], "--batch-size 0"),
        (["train", "--val-subjects", "S99"], "--val-subjects S99"),
        (["train", "--root", "/no/such/dataset"], "--root /no/such/dataset: no such folder"),
        (["calibrate", "--model", "x", "--samples", "-1"], "--samples -1"),
        (["eval", "--target", "giver"], "--target giver: applies to node-group datasets only"),
        (["eval", "--fps", "30"], "--fps 30.0: applies to node-group datasets only"),
        (["train", "--context", "robot"], "--context ('robot',): applies to node-group datasets only"),
        (["train", "--fps", "30"], "--fps 30.0: applies to node-group datasets only"),
    ],
)
def test_bad_arguments_are_one_line_naming_the_flag(argv, flag, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing is written: the checks run first
    root = ["--root", str(shared("h36m"))] if "--root" not in argv else []
    err = _one_line_error(capsys, [*argv, *root, *(["--out", "run"] if argv[0] == "train" else [])])
    assert flag in err
    assert not any(tmp_path.iterdir())


def test_a_second_training_into_the_same_run_folder_is_refused_naming_the_first(tmp_path):
    import os
    import subprocess
    import sys
    import textwrap

    from detgn.train.checkpoint import LOCK_FILE, run_lock

    out = tmp_path / "run"
    holder = textwrap.dedent(f"""
        import sys, time
        from detgn.train.checkpoint import run_lock
        with run_lock({str(out)!r}):
            print("locked", flush=True)
            time.sleep(30)
    """)
    first = subprocess.Popen([sys.executable, "-c", holder], stdout=subprocess.PIPE, text=True)
    try:
        assert first.stdout.readline().strip() == "locked"
        refused = rf"another training writes this run folder \(process {first.pid}\)"
        with pytest.raises(ValueError, match=refused), run_lock(out):
            pass
    finally:
        first.kill()
        first.wait()
        first.stdout.close()
    with run_lock(out):  # the kernel dropped the killed holder's lock
        assert (out / LOCK_FILE).read_text().strip() == str(os.getpid())


# ---- signals and a full disk: one line, a non-zero exit, resumable state ------------------------------

TRAIN_ARGS = (
    "train --train-subjects S1 --val-subjects S11 --actions walking --val-protocol srnn8 --input-frames 10 "
    "--output-frames 10 --members 2 --batch-size 8 --threads 1"
)


def test_ctrl_c_during_train_is_one_line_and_the_run_resumes(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    root, out = shared("h36m"), tmp_path / "run"
    args = f"{TRAIN_ARGS} --root {root} --samples-per-epoch 32 --epochs 1000 --out {out}".split()
    proc = subprocess.Popen([sys.executable, "-m", "detgn", *args], stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)  # fmt: skip
    deadline = time.monotonic() + 120
    while not (out / "last.safetensors").exists() and time.monotonic() < deadline:
        time.sleep(0.2)  # an epoch finished: there is something to keep
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-500:]
    last = [line for line in err.splitlines() if line.strip()][-1]
    assert last.startswith("detgn train: interrupted; every finished epoch is kept") and "--resume" in last
    assert "Traceback" not in err
    main([*f"{TRAIN_ARGS} --root {root} --samples-per-epoch 32 --epochs 3 --out {out} --resume".split()])


def test_a_full_disk_during_train_is_one_line_and_the_run_resumes(tmp_path, capsys):
    import subprocess

    root, disk = shared("h36m"), tmp_path / "disk"
    disk.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command to make a small tmpfs")
    mount = ["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(disk)]
    mounted = subprocess.run(mount, capture_output=True)
    if mounted.returncode:
        pytest.skip(f"cannot mount a small tmpfs here: {mounted.stderr.decode().strip()[:80]}")
    try:
        out = disk / "run"
        args = f"{TRAIN_ARGS} --root {root} --samples-per-epoch 32 --epochs 50 --out {out}".split()
        with pytest.raises(SystemExit) as exit_info:
            main(args)  # each epoch's checkpoint is about 300 kB: the disk fills within a few epochs
        assert exit_info.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith("detgn train: error: ") and "--resume" in err and "Traceback" not in err
        assert "disk full" in err or "No space left" in err
        shutil.copytree(out, tmp_path / "moved")  # room again: the kept state resumes elsewhere
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)
    moved = tmp_path / "moved"
    main([*f"{TRAIN_ARGS} --root {root} --samples-per-epoch 32 --epochs 2 --out {moved} --resume".split()])
    assert (moved / "best.safetensors").is_file()


def test_an_output_that_is_a_folder_is_refused_before_the_work(tmp_path, capsys):
    folder = tmp_path / "results"
    folder.mkdir()
    err = _one_line_error(capsys, ["eval", "--model", "zero-velocity", "--json", str(folder)])
    assert "--json" in err and "a folder; give a file name" in err
    take = tmp_path / "take.csv"
    take.write_text("t,a_x,a_y,a_z\n0,1,2,3\n0.01,1,2,3\n")
    err = _one_line_error(capsys, ["convert", str(take), "--out", str(folder), "--units", "mm"])
    assert "--out" in err and "a folder" in err
    assert list(folder.iterdir()) == [] and not list(tmp_path.glob(".*.tmp"))  # nothing left behind


def test_a_failed_rename_leaves_no_temporary_file(tmp_path):
    from detgn.fileio import write_json

    folder = tmp_path / "out.json"
    folder.mkdir()
    with pytest.raises(OSError):
        write_json(folder, {"a": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_ctrl_c_during_eval_is_one_line(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    args = ["eval", "--model", "h36m-10-25", "--root", str(shared("h36m")), "--subjects", "S11",
            "--protocol", "all", "--uncertainty"]  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "detgn", *args], stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)  # fmt: skip
    time.sleep(6)  # loading, then the windows' forecasts
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-500:]
    lines = [line.strip() for line in err.replace("\r", "\n").splitlines() if line.strip()]
    assert lines[-1] == "detgn eval: interrupted" and "Traceback" not in err


def _default_sigint() -> None:
    """In the child before exec: Ctrl-C's default disposition. A shell's background job (``cmd &``) starts
    with SIGINT ignored, and Python then installs no KeyboardInterrupt handler, so the test would send a
    signal the child never sees."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
