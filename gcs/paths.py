"""Where the configuration lives: ``configs/`` beside the packages, or $FORMATION_GCS_CONFIGS."""

import os
from pathlib import Path

CONFIG_DIR = Path(os.environ.get("FORMATION_GCS_CONFIGS") or Path(__file__).resolve().parents[1] / "configs")
VEHICLES_DIR = CONFIG_DIR / "vehicles"
PAPER_SCENARIO = CONFIG_DIR / "scenarios" / "paper.yaml"
GUSTY_WIND = CONFIG_DIR / "wind" / "gusty.yaml"
