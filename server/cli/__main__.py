"""``python -m server.cli`` is the ``agebot`` command."""

from __future__ import annotations

from server.cli import main

raise SystemExit(main())
