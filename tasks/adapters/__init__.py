"""Dataset adapters: one module per source dataset, reading its real on-disk layout into candidate clips."""
from __future__ import annotations

import importlib

DATASETS = ("ego4d", "egoexo4d", "hdepic", "nymeria")


def list_candidates(dataset: str, root):
    """Candidate clips, their videos and the dropped candidates of one dataset root."""
    if dataset not in DATASETS:
        from egolake.errors import EgolakeError

        raise EgolakeError(f"unknown dataset '{dataset}'; known: {', '.join(DATASETS)}")
    return importlib.import_module(f"tasks.adapters.{dataset}").list_candidates(root)
