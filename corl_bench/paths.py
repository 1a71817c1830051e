"""Where the harness keeps files: one home for every on-disk location."""

from __future__ import annotations

import os
from pathlib import Path

# The repository root holds the cards (methods/) and the dataset specs (datasets/).
PROJECT_ROOT = Path(os.environ.get("CORL_BENCH_HOME", Path(__file__).resolve().parent.parent))
CARDS_DIR = PROJECT_ROOT / "methods"
DATASETS_SPEC_DIR = PROJECT_ROOT / "datasets"
# pre-trained backbones shipped with the repository, found when the cache lacks them
SHIPPED_BACKBONES_DIR = DATASETS_SPEC_DIR / "backbones"
MINARI_NAMESPACE = "corl_bench"


def minari_root() -> Path:
    """Minari's own root, so that Minari's tools see our datasets."""
    return Path(os.environ.get("MINARI_DATASETS_PATH", Path.home() / ".minari" / "datasets"))


def cache_root() -> Path:
    """Every other cache (checkpoints, backbones) lives under CORL_BENCH_DATA."""
    return Path(os.environ.get("CORL_BENCH_DATA", Path.home() / ".cache" / "corl-bench"))
