"""Loading of the robot and cell config files (YAML, mm and deg) into the core's types."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from agebot_core.errors import ConfigError
from agebot_core.frames import Cell
from agebot_core.params import RobotParams

PACKAGE_DIR = Path(__file__).resolve().parent
DEFAULT_ROBOT_CONFIG = PACKAGE_DIR / "robot.yaml"
DEFAULT_CELL_CONFIG = PACKAGE_DIR / "cell.yaml"
MAX_CONFIG_BYTES = 1 << 20


def read_yaml(path: Path | str) -> dict[str, Any]:
    """Read a config file with ``yaml.safe_load``; errors name the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"config file {path}: {exc.strerror}") from exc
    if len(text) > MAX_CONFIG_BYTES:
        raise ConfigError(f"config file {path} is {len(text)} bytes, over {MAX_CONFIG_BYTES}")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping at the top level")
    return data


def load_robot_config(path: Path | str | None = None) -> tuple[RobotParams, dict[str, Any]]:
    """Robot parameters from the robot config file, and the raw mapping (for ``drives``)."""
    raw = read_yaml(path or DEFAULT_ROBOT_CONFIG)
    try:
        return RobotParams.from_config(raw), raw
    except ConfigError as exc:
        raise ConfigError(f"{path or DEFAULT_ROBOT_CONFIG}: {exc}") from exc


def load_cell_config(path: Path | str | None = None) -> Cell:
    """The cell (places and PCS frames) from the cell config file."""
    try:
        return Cell.from_config(read_yaml(path or DEFAULT_CELL_CONFIG))
    except ConfigError as exc:
        raise ConfigError(f"{path or DEFAULT_CELL_CONFIG}: {exc}") from exc

