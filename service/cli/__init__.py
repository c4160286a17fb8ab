"""The ``graspdb`` command line (typer).

Every command has ``--json`` for machine-readable output on stdout. Bad input exits with status 2
and one line on stderr that says what is wrong; no traceback.

Commands live in one module per area (``service/cli/quality.py`` ...); each registers itself on
:data:`app` when imported below.
"""

from __future__ import annotations

from service.cli import (  # noqa: F401  register commands
    adapt,
    correspond,
    db,
    demo,
    gripper,
    quality,
    retrieval,
    seed,
    serve,
    simulate,
    worker,
)
from service.cli._app import app, main  # noqa: F401  (re-exported entry points)

__all__ = ["app", "main"]
