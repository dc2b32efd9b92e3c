"""Recipe files: the safe YAML loader, the example recipes and the JSON Schema file."""

from __future__ import annotations

from server.recipes.files import RECIPES_DIR, SCHEMA_FILE, example_recipes, schema_text
from server.recipes.loader import (
    MAX_DEPTH,
    MAX_NODES,
    MAX_RECIPE_BYTES,
    LoadedRecipe,
    load_recipe,
    load_recipe_file,
    load_recipe_located,
    parse_yaml,
    read_recipe_text,
)

__all__ = [
    "MAX_DEPTH",
    "MAX_NODES",
    "MAX_RECIPE_BYTES",
    "RECIPES_DIR",
    "SCHEMA_FILE",
    "LoadedRecipe",
    "example_recipes",
    "load_recipe",
    "load_recipe_file",
    "load_recipe_located",
    "parse_yaml",
    "read_recipe_text",
    "schema_text",
]
