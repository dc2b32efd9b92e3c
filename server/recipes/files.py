"""Where the shipped recipes and the recipe JSON Schema file live."""

from __future__ import annotations

import json
from pathlib import Path

import recipes as _recipes_pkg
from agebot_core.recipe import recipe_json_schema

RECIPES_DIR = Path(next(iter(_recipes_pkg.__path__))).resolve()
"""The folder of the example recipes (top level: working examples; ``broken/``: for tests)."""
SCHEMA_FILE = RECIPES_DIR / "schema.json"
"""The exported recipe JSON Schema (regenerate: ``python -m server.recipes.schema``)."""


def schema_text() -> str:
    """The JSON Schema exactly as ``recipes/schema.json`` must hold it."""
    return json.dumps(recipe_json_schema(), indent=2, ensure_ascii=False) + "\n"


def example_recipes() -> dict[str, Path]:
    """The working example recipes: file stem -> path, sorted by name."""
    return {p.stem: p for p in sorted(RECIPES_DIR.glob("*.yaml"))}
