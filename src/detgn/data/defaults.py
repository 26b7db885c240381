"""What a dataset's folder, subjects and test protocol default to, resolved in one place.

``detgn eval``, ``train``, ``calibrate`` and ``viz`` (:class:`detgn.config.DataConfig`,
:class:`detgn.config.TrainConfig`) leave ``root``, the subjects and the protocol at ``None``, meaning "the
dataset's default"; :func:`resolve_data` fills them from the registered dataset's
:attr:`~detgn.data.datasets.Dataset.defaults` (each dataset's class says what they are, e.g.
:class:`detgn.data.h36m.Human36M`), and :func:`select_data` also checks them. Given values are kept as
they are.

The default folder of a dataset is its subfolder (:attr:`~detgn.data.datasets.DatasetDefaults.folder`:
``h36m``, ``cmu``, ``handover``, ``icl_assembly``) of the data folder :func:`data_home`: the folder named
by the environment variable ``DETGN_DATA``, else ``./data`` in the working directory. With neither, a
verb that needs the default stops with one line naming ``DETGN_DATA`` and docs/DATA.md. Relative folders
(``--root``, ``DETGN_DATA``) are relative to the working directory.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from detgn import checks
from detgn.data.datasets import DatasetDefaults, get_dataset

Role = Literal["train", "val", "eval"]
"""What the subjects are for: training, validation (early stopping, calibration), evaluation."""


@dataclass(frozen=True)
class DataSelection:
    """Resolved data settings: ``root`` folder, ``subjects`` (or split folders / parts), ``protocol``."""

    root: Path
    subjects: tuple[str, ...]
    protocol: str


DATA_ENV = "DETGN_DATA"
"""The environment variable naming the data folder: one subfolder per dataset (``h36m``, ``cmu``, ...)."""

LOCAL_DATA = Path("data")
"""The data folder when ``DETGN_DATA`` is unset, relative to the working directory."""

DATA_DOC = "docs/DATA.md"
"""Where the user reads how to obtain each dataset and how to lay it out."""


def data_home() -> Path | None:
    """The data folder: ``$DETGN_DATA`` when set (whether or not it exists; ``~`` expanded), else
    ``./data`` when it is a folder, else None."""
    named = os.environ.get(DATA_ENV, "").strip()
    if named:
        return Path(named).expanduser()
    return LOCAL_DATA if LOCAL_DATA.is_dir() else None


def default_root(dataset: str) -> Path:
    """The default folder of ``dataset``: its subfolder of :func:`data_home`.

    Raises:
        ValueError: ``dataset`` has no default folder (``npz``), no data folder is found, or it lacks the
            dataset's subfolder (one line naming ``DETGN_DATA``, ``--root`` and docs/DATA.md).
    """
    folder = dataset_defaults(dataset).folder
    if folder is None:
        raise ValueError(f"--root: the {dataset} dataset has no default folder; give one")
    home = data_home()
    how = f"(or give --root); {DATA_DOC} says where to get each dataset and how to lay it out"
    if home is None:
        raise ValueError(
            f"--root: no {dataset} data found: {DATA_ENV} is not set and there is no ./{LOCAL_DATA} folder; "
            f"set {DATA_ENV} to the folder that holds {folder}/ {how}"
        )
    root = home / folder
    if not root.is_dir():
        source = f"{DATA_ENV}={home}" if os.environ.get(DATA_ENV, "").strip() else f"./{LOCAL_DATA}"
        raise ValueError(f"--root: no {dataset} data found: {source} has no {folder}/ folder {how}")
    return root


def dataset_defaults(dataset: str) -> DatasetDefaults:
    """The defaults of ``dataset`` (``ValueError`` for an unknown one)."""
    return get_dataset(dataset).defaults


def resolve_data(
    dataset: str,
    root: Path | str | None = None,
    subjects: tuple[str, ...] | str | None = None,
    protocol: str | None = None,
    role: Role = "eval",
) -> DataSelection:
    """``root``, ``subjects`` and ``protocol`` with each ``None`` replaced by ``dataset``'s default for
    ``role`` (a single subject string becomes a 1-tuple); given values are kept.

    Raises:
        ValueError: an unknown dataset, or no ``root`` and no default folder (:func:`default_root`).
    """
    d = dataset_defaults(dataset)
    if isinstance(subjects, str):
        subjects = (subjects,)
    return DataSelection(
        default_root(dataset) if root is None else Path(root),
        tuple(getattr(d, role) if subjects is None else subjects),
        d.protocol if protocol is None else protocol,
    )


def select_data(
    dataset: str,
    root: Path | str | None = None,
    subjects: tuple[str, ...] | str | None = None,
    protocol: str | None = None,
    role: Role = "eval",
    flag: str = "--subjects",
) -> DataSelection:
    """:func:`resolve_data`, then checked before any data is read: the folder must exist and every subject
    (split folder, split part) be one ``dataset`` has (:func:`detgn.checks.subjects`).

    Raises:
        ValueError: as :func:`resolve_data`, or a missing folder (naming ``--root``) or subject (naming
            ``flag``).
    """
    data = resolve_data(dataset, root, subjects, protocol, role)
    checks.dataset_root("--root", data.root)
    checks.subjects(flag, dataset, data.subjects, data.root)
    return data
