"""The CLI's seams (:mod:`detgn.cli`): importing it (and ``detgn``) and every verb's ``--help`` load no
torch; ``detgn --version``; ``--json -`` writes the JSON alone to stdout; data settings left unset stay
unset for the dataset to fill; the viz flags fill its options; ``detgn demo``'s tables of the baselines
on the shipped clip."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest
import tyro

import detgn
from detgn.cli import VERBS, CalibrateConfig, DemoConfig, EvalConfig, VizConfig, main, plain_help, run_demo
from detgn.config import DataConfig
from detgn.model.shipped import assets
from detgn.viz.options import VizOptions


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_cli_and_package_import_without_torch():
    done = _python("import detgn.cli, sys; assert 'torch' not in sys.modules")
    assert done.returncode == 0, done.stderr
    done = _python(
        "import detgn, detgn.config, sys; assert 'torch' not in sys.modules and 'numpy' not in sys.modules"
    )
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("args", [["--help"], *([verb, "--help"] for verb in VERBS)])
def test_help_loads_no_torch(args):
    code = f"""
import sys
from detgn.cli import main
try:
    main({args!r})
except SystemExit as e:
    assert e.code == 0, e.code
assert "torch" not in sys.modules, "torch imported"
"""
    done = _python(code)
    assert done.returncode == 0, done.stderr
    assert "usage: detgn" in done.stdout


MARKUP = re.compile(r"``|:(?:py:)?[a-z]+:`")
"""Sphinx markup a user must not see in --help: double backticks and roles."""


def test_plain_help_converts_roles_and_drops_double_backticks():
    text = "See :attr:`detgn.config.PredictorConfig.p`, :func:`~detgn.cpu.choose_backend` and ``torch``."
    assert plain_help(text) == "See detgn.config.PredictorConfig.p, choose_backend and torch."
    assert plain_help(":class:`the config <detgn.config.TrainConfig>`") == "the config"


@pytest.mark.parametrize("args", [["--help"], *([verb, "--help"] for verb in VERBS)])
def test_help_shows_no_markup_and_names_the_default_distribution(args, capsys):
    with pytest.raises(SystemExit) as done:
        main(args)
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "usage: detgn" in out
    assert not MARKUP.search(out), MARKUP.search(out).group(0)
    prose = " ".join(out.replace("│", " ").split())  # the help's box borders and line breaks out
    for claim in ("from its Gaussian", "its Gaussians carry", "with the Gaussian NLL"):
        assert claim not in prose  # the heads' default distribution is the Student-t


def test_version_is_the_package_s_and_loads_no_torch():
    assert detgn.__version__ == version("detgn")  # the source and the installed metadata agree
    done = _python(
        "import sys; from detgn.cli import main; main(['--version']); assert 'torch' not in sys.modules"
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout == f"detgn {detgn.__version__}\n" and done.stderr == ""
    script = subprocess.run([sys.executable, "-m", "detgn.cli", "--version"], capture_output=True, text=True)
    assert script.stdout == done.stdout


def test_a_reader_that_leaves_ends_the_cli_quietly():
    """``detgn ... | head``: stdout closed before the help is written ends with SIGPIPE's status 141 and
    nothing on stderr, not a one-line "Broken pipe" error."""
    proc = subprocess.Popen(
        [sys.executable, "-c", "from detgn.cli import main; main(['eval', '--help'])"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    proc.stdout.close()  # the reader is gone before the child writes anything
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == 141, err
    assert err == ""


def test_eval_json_dash_writes_the_json_alone_to_stdout():
    root = str(assets() / "cmu")  # the shipped held-out walking clip: no dataset needed
    data = "--dataset cmu --subjects val --protocol srnn8 --actions walking".split()
    args = [sys.executable, "-m", "detgn.cli", "eval", "--model", "zero-velocity", "--root", root, *data]
    done = subprocess.run([*args, "--json", "-"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)  # the whole of stdout is one JSON document
    assert result["model"] == "zero-velocity" and result["windows"] == {"walking": 8}
    assert "average" in done.stderr and "wrote" not in done.stderr  # the table went to stderr
    table = subprocess.run(args, capture_output=True, text=True, timeout=300)  # without --json: stdout
    assert table.returncode == 0 and "average" in table.stdout


@pytest.mark.parametrize("config", [EvalConfig, CalibrateConfig])
def test_cli_leaves_data_settings_to_the_dataset(config):
    extra = ["--model", "run"] if config is CalibrateConfig else []
    data = tyro.cli(config, args=["--dataset", "cmu", *extra]).data
    assert (data.dataset, data.root, data.subjects, data.protocol) == ("cmu", None, None, None)
    args = ["--root", "r", "--subjects", "S5", "S11", "--protocol", "srnn8", "--actions", "walking"]
    data = tyro.cli(config, args=[*args, *extra]).data
    assert data == DataConfig("h36m", Path("r"), ("S5", "S11"), "srnn8", ("walking",))
    viz = tyro.cli(VizConfig, args=["--model", "run", "--dataset", "cmu"])
    assert viz.data == DataConfig("cmu") and viz.window is None  # the drawn window: the one moving most


def test_viz_takes_every_registered_dataset_and_the_task_flags():
    from detgn.config import TaskConfig
    from detgn.data.datasets import dataset_names

    for name in dataset_names():
        assert tyro.cli(VizConfig, args=["--model", "run", "--dataset", name]).data.dataset == name
    args = "--model run --dataset handover --target receiver --context giver --fps 0".split()
    viz = tyro.cli(VizConfig, args=[*args, "--split-seed", "3", "--subjects", "val", "--actions", "handover"])
    assert viz.task == TaskConfig("receiver", ("giver",), 0.0, 3)
    assert viz.data == DataConfig("handover", None, ("val",), None, ("handover",))


def test_viz_flags_fill_its_viz_options():
    args = ["--model", "run", "--p", "0.9", "--no-gif", "--samples", "4", "--elev", "30"]
    viz = tyro.cli(VizConfig, args=args)
    assert viz.draw == VizOptions(p=0.9, gif=False, samples=4, elev=30.0)


@pytest.mark.slow  # torch.compile, several processes or a whole demo: minutes on some CPUs
def test_demo_on_the_shipped_clip(tmp_path, capsys):
    out = run_demo(DemoConfig(out=tmp_path, samples=4, gif=False))
    printed = capsys.readouterr().out
    assert "Why the recalibrated rows miss p" in printed
    online = next(line for line in printed.splitlines() if line.startswith("p = 0.95  online (Predictor)"))
    assert all(0.9 <= float(v) <= 1.0 for v in online.split(")")[-1].split())
    zv = json.loads((out / "zero-velocity.json").read_text())
    cv = json.loads((out / "constant-velocity.json").read_text())
    assert zv["dataset"] == "cmu" and set(zv["mpjpe_mm"]) == {"25", "38"} and zv["windows"]["walking"] > 100
    assert zv["mpjpe_mm"]["25"]["walking"][0] > cv["mpjpe_mm"]["25"]["walking"][0]  # CV wins at 80 ms
