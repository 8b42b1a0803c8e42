"""Where configuration and trained models live: ``configs/`` and ``models/`` beside the packages,
or $FORMATION_GCS_CONFIGS and $FORMATION_GCS_MODELS."""

import os
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = Path(os.environ.get("FORMATION_GCS_CONFIGS") or _ROOT / "configs")
MODELS_DIR = Path(os.environ.get("FORMATION_GCS_MODELS") or _ROOT / "models")
VEHICLES_DIR = CONFIG_DIR / "vehicles"
PAPER_SCENARIO = CONFIG_DIR / "scenarios" / "paper.yaml"
GUSTY_WIND = CONFIG_DIR / "wind" / "gusty.yaml"
