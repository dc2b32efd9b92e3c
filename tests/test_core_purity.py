"""agebot_core stays a pure library: no transport, GUI, YAML, SQL or server imports."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ("viser", "zenoh", "yaml", "sqlite3", "server")


def test_no_forbidden_import_statement() -> None:
    offenders = []
    for path in (ROOT / "agebot_core").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert offenders == []


def test_importing_the_core_loads_no_forbidden_module() -> None:
    # (without PyYAML: numba, which compiles the feed's cycle, reads an optional config file
    # with it when it is there; the core itself needs none of it and must import without it)
    code = ("import sys; sys.modules['yaml'] = None\n"
            "import json, pkgutil, importlib, agebot_core\n"
            "for m in pkgutil.walk_packages(agebot_core.__path__, 'agebot_core.'):\n"
            "    importlib.import_module(m.name)\n"
            "print(json.dumps(sorted(k for k, v in sys.modules.items() if v is not None)))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         check=True)
    loaded = json.loads(out.stdout)
    bad = [m for m in loaded if m.split(".")[0] in FORBIDDEN]
    assert bad == []
