"""Write the seed library of demonstration objects and grasps (deterministic).

Usage::

    python seed_data/generate.py [OUT_DIR]        # default: seed_data/library
    python seed_data/generate.py --new mug --seed 7 new_mug.ply   # one object not in it

For every family in :data:`graspcore.datasets.families.CATEGORIES` it generates ``PER_CATEGORY``
members with shape parameters drawn from the family's ranges (``family_instances(category, n,
seed=SEED)``) and writes ``OUT_DIR/<category>/<name>.ply`` (binary PLY, float32 vertices, metres, z
up) and ``OUT_DIR/<category>/<name>.grasp.json`` (a JSON list of grasps in the grasp JSON format:
the force-closure grasps of :func:`graspcore.datasets.families.demo_grasps`, with contact positions
rounded to the file's float32 vertices so that they sit exactly on them). The shape parameters of
every object go to ``OUT_DIR/../manifest.json``-style output only when ``--manifest PATH`` is
given, so the library folder holds nothing but the demo files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from graspcore.datasets.families import (  # noqa: E402
    CATEGORIES,
    demo_grasps,
    family_instances,
    generate,
)
from graspcore.grasp import Grasp  # noqa: E402
from graspcore.mesh_io import export_mesh, load_mesh  # noqa: E402
from graspcore.quality import evaluate_grasp  # noqa: E402

SEED = 2007
PER_CATEGORY = 3
RESOLUTION = 1.0


def build(out_dir: Path, manifest: Path | None = None) -> list[dict]:
    """Write the library into ``out_dir`` and return one summary row per object."""
    rows = []
    for category in CATEGORIES:
        folder = out_dir / category
        folder.mkdir(parents=True, exist_ok=True)
        for obj in family_instances(category, PER_CATEGORY, seed=SEED, resolution=RESOLUTION):
            data = export_mesh(obj.mesh(), "ply")
            grasps = []
            for g in demo_grasps(obj):
                p32 = g.positions.astype(np.float32).astype(np.float64)
                grasps.append(Grasp(p32, g.normals, g.label))
            # check what a reader of the files gets, not what we generated
            loaded = load_mesh(data, "ply")
            eps = [evaluate_grasp(loaded, g.positions, g.normals, linf=False).epsilon_l1
                   for g in grasps]
            if not grasps or min(eps) <= 0.01:
                raise RuntimeError(f"{obj.name}: a grasp is not force closure on the file: {eps}")
            (folder / f"{obj.name}.ply").write_bytes(data)
            text = json.dumps([g.to_json() for g in grasps], indent=1)
            (folder / f"{obj.name}.grasp.json").write_text(text + "\n")
            rows.append({
                "category": category, "name": obj.name, "vertices": len(obj.vertices),
                "faces": len(obj.faces), "params": obj.params,
                "grasps": [{"label": g.label, "contacts": g.n_contacts, "epsilon_l1": e}
                           for g, e in zip(grasps, eps, strict=True)],
            })
    if manifest is not None:
        manifest.write_text(json.dumps({"seed": SEED, "resolution": RESOLUTION,
                                        "objects": rows}, indent=1) + "\n")
    return rows


def write_new(category: str, seed: int, out: Path) -> None:
    """Write one generated member of ``category`` (parameters drawn with ``seed``) to ``out``.

    The library's members come from :func:`family_instances` with :data:`SEED`; a member drawn by
    :func:`~graspcore.datasets.families.generate` with another seed is a mesh the library has
    never seen (the README's ``new_mug.ply``). The format is the file's suffix.
    """
    obj = generate(category, seed=seed, resolution=RESOLUTION, name=out.stem)
    out.write_bytes(export_mesh(obj.mesh(), out.suffix.lstrip(".") or "ply"))
    print(f"{out}: a {category} ({len(obj.vertices)} vertices, {len(obj.faces)} faces), "
          f"seed {seed}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", nargs="?", default=None,
                    help="library folder (default seed_data/library); with --new, the mesh file")
    ap.add_argument("--manifest", default=None, help="also write the parameters as JSON here")
    ap.add_argument("--new", metavar="CATEGORY", choices=CATEGORIES, default=None,
                    help="write one new object of this category to OUT (stl, ply, obj, off, glb)")
    ap.add_argument("--seed", type=int, default=7, help="shape parameters' seed for --new")
    args = ap.parse_args(argv)
    if args.new is not None:
        if args.out_dir is None:
            ap.error("--new needs an output file, e.g. new_mug.ply")
        write_new(args.new, args.seed, Path(args.out_dir))
        return 0
    args.out_dir = args.out_dir or str(ROOT / "seed_data" / "library")
    out = Path(args.out_dir)
    rows = build(out, Path(args.manifest) if args.manifest else None)
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"{'category':12s} {'name':22s} {'V':>5s} {'F':>5s}  grasps (label: epsilon_l1)")
    for r in rows:
        gs = ", ".join(f"{g['label']}: {g['epsilon_l1']:.3f}" for g in r["grasps"])
        print(f"{r['category']:12s} {r['name']:22s} {r['vertices']:5d} {r['faces']:5d}  {gs}")
    print(f"{len(rows)} objects in {len({r['category'] for r in rows})} categories, "
          f"{sum(len(r['grasps']) for r in rows)} grasps, {size / 1e6:.2f} MB in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
