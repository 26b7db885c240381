"""What a dataset's folder, subjects and test protocol default to, resolved in one place.

``detgn eval``, ``train``, ``calibrate`` and ``viz`` (:class:`detgn.config.DataConfig`,
:class:`detgn.config.TrainConfig`) leave ``root``, the subjects and the protocol at ``None``, meaning "the
dataset's default"; :func:`resolve_data` fills them from the registered dataset's
:attr:`~detgn.data.datasets.Dataset.defaults` (each dataset's class says what they are, e.g.
:class:`detgn.data.h36m.Human36M`), and :func:`select_data` also checks them. Given values are kept as
they are.

Relative folders are relative to the working directory, as ``--root`` is.
"""

from __future__ import annotations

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
        ValueError: an unknown dataset, or no ``root`` for a dataset without a default folder (``npz``).
    """
    d = dataset_defaults(dataset)
    if root is None and d.root is None:
        raise ValueError(f"--root: the {dataset} dataset has no default folder; give one")
    if isinstance(subjects, str):
        subjects = (subjects,)
    return DataSelection(
        Path(d.root if root is None else root),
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
