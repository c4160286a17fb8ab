"""Loading a library folder (``DIR/<category>/<name>.<ext>`` + ``<name>.grasp.json``) as demos.

Seeding is idempotent: a mesh already stored (same content hash) is skipped, so running it twice,
or on a folder that overlaps the database, adds each demo once. A fresh service seeds itself once
from ``settings.seed_dir`` and records that in ``service_state`` so that demos deleted later do
not come back on the next start.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from graspcore.mesh_io import ACCEPTED_FORMATS
from service.problems import Problem
from service.storage import repository as repo
from service.storage.db import Database

log = logging.getLogger("graspdb.service")
SEEDED_KEY = "seeded"


@dataclass(frozen=True)
class LibraryItem:
    category: str
    name: str
    mesh: Path
    grasps: Path


@dataclass
class SeedReport:
    added: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[tuple[str, str]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"added": self.added, "skipped": self.skipped,
                "failed": [{"item": i, "error": e} for i, e in self.failed]}


def scan_library(root: Path) -> list[LibraryItem]:
    """Every ``<category>/<name>.<mesh ext>`` with a ``<name>.grasp.json`` beside it, sorted."""
    items = []
    for category in sorted(p for p in root.iterdir() if p.is_dir()):
        for mesh in sorted(category.iterdir()):
            ext = mesh.suffix.lower().lstrip(".")
            if ext not in ACCEPTED_FORMATS or not mesh.is_file():
                continue
            grasps = mesh.with_name(mesh.stem + ".grasp.json")
            if grasps.exists():
                items.append(LibraryItem(category.name, mesh.stem, mesh, grasps))
    return items


Prepare = Callable[..., dict[str, Any]]
"""``prepare(data=, fmt=, grasps=)``: the prepared demo row
(:func:`service.jobs.compute.prepare_demo` with the caller's limits and sampling, run in this
process or in the worker pool)."""


def _prepare(item: LibraryItem, prepare: Prepare) -> tuple[bytes, str, dict[str, Any]]:
    data = item.mesh.read_bytes()
    fmt = item.mesh.suffix.lower().lstrip(".")
    raw = json.loads(item.grasps.read_text())
    items = [raw] if isinstance(raw, dict) else list(raw)
    return data, fmt, prepare(data=data, fmt=fmt, grasps=items)


def seed_library(
    db: Database, root: Path, *, prepare: Prepare, workers: int = 1,
    on_item: Callable[[LibraryItem, str], None] | None = None,
    on_added: Callable[[int, bytes | None, str], None] | None = None,
) -> SeedReport:
    """Add every item of the library at ``root`` that is not stored yet."""
    report = SeedReport()
    items = scan_library(root)

    def work(item: LibraryItem) -> tuple[LibraryItem, Any]:
        try:
            return item, _prepare(item, prepare)
        except Exception as exc:  # one bad file does not stop the others
            return item, exc

    def results() -> Iterator[tuple[LibraryItem, Any]]:
        with ThreadPoolExecutor(max(1, workers)) as ex:
            yield from ex.map(work, items)

    for item, out in results():
        key = f"{item.category}/{item.name}"
        if isinstance(out, Exception):
            msg = out.detail if isinstance(out, Problem) else str(out)
            report.failed.append((key, msg))
            log.warning("seed: %s failed: %s", key, msg)
            outcome = "failed"
        else:
            data, fmt, prepared = out
            with db.write_session() as s:
                if repo.get_demo_by_hash(s, content_hash=prepared["content_hash"]) is not None:
                    report.skipped.append(key)
                    outcome = "skipped"
                else:
                    demo = repo.create_demo(s, name=item.name, category=item.category,
                                            mesh_format=fmt, mesh_bytes=data, prepared=prepared)
                    demo_id = demo.id
                    report.added.append(key)
                    outcome = "added"
            if outcome == "added" and on_added is not None:
                on_added(demo_id, prepared["descriptor"], item.category)
        if on_item is not None:
            on_item(item, outcome)
    return report


def already_seeded(db: Database) -> bool:
    """Whether this database was seeded before (by :func:`seed_once`)."""
    with db.read_session() as s:
        return repo.get_state(s, key=SEEDED_KEY) is not None


def seed_once(db: Database, root: Path, **kwargs: Any) -> SeedReport | None:
    """Seed from ``root`` unless this database was seeded before; None when it was."""
    if already_seeded(db):
        return None
    report = seed_library(db, root, **kwargs)
    with db.write_session() as s:
        repo.set_state(s, key=SEEDED_KEY, value=json.dumps(
            {"at": datetime.now(UTC).isoformat(), "from": str(root), "added": len(report.added)}))
    return report
