"""``python -m detgn``: the ``detgn`` command (:func:`detgn.cli.main`), for launchers that start a module,
e.g. ``torchrun --nproc_per_node 4 -m detgn train ...`` (docs/TRAINING.md, data-parallel training)."""

from detgn.cli import main

if __name__ == "__main__":
    main()
