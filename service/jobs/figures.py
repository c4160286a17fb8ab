"""Figures the service draws in its worker processes (plain data in, HTML text or PNG bytes out).

The figures themselves are :mod:`graspcore.viz`'s; this module only loads the stored meshes and
grasps. Like :mod:`service.jobs.compute`, nothing here touches the database; the functions take
keyword arguments only.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from graspcore.constants import MeshLimits
from graspcore.grasp import parse_grasp
from graspcore.mesh import Mesh
from service.catalog.records import StoredDemo
from service.jobs.compute import load_limited
from service.jobs.uploads import load_upload

Kind = Literal["html", "png"]
SIZES = {"small": ((2.6, 2.6), 80), "large": ((9.0, 5.0), 110)}
"""PNG size name -> (figure inches, dpi): 208 x 208 px thumbnails, 990 x 550 px figures."""


def grasp_tuples(mesh: Mesh, grasps: list[dict[str, Any]]
                 ) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(label, (c, 3) positions, (c, 3) normals) of grasp JSON objects, normals from the mesh."""
    out = []
    for i, g in enumerate(grasps):
        parsed = parse_grasp(g, where=f"grasp {i}").with_mesh_normals(mesh)
        out.append((parsed.label, np.asarray(parsed.positions), np.asarray(parsed.normals)))
    return out


def _out(scene: Any, kind: Kind, size: str, plotlyjs: str | bool = True) -> str | bytes:
    from graspcore import viz

    if kind == "html":
        return viz.to_html(scene, plotlyjs=plotlyjs)
    inches, dpi = SIZES[size]
    return viz.to_png(scene, size=inches, dpi=dpi)


def adaptation_figure(
    *, data: bytes, fmt: str, demo: StoredDemo | None, result: dict[str, Any] | None,
    limits: MeshLimits, title: str, kind: Kind = "html", size: str = "large",
    friction: float | None = None, plotlyjs: str | bool = True,
) -> str | bytes:
    """The view of one stored adaptation: the demo and the new mesh side by side.

    Parameters
    ----------
    data, fmt : bytes, str
        The uploaded new mesh (or point-cloud bundle) as stored.
    demo : StoredDemo or None
        The chosen demo; None when no demo was chosen (the new mesh is shown alone).
    result : dict or None
        ``AdaptationResult.to_json()`` (None while the job has not finished).
    title : str
        Prefix of the figure's title (the outcome and epsilon follow).
    kind : {"html", "png"}
    size : {"small", "large"}
        PNG size.
    plotlyjs : True or str
        HTML only: embed plotly.js, or load it from this URL (:func:`graspcore.viz.to_html`).
    """
    from graspcore import viz
    from graspcore.constants import GRASP

    loaded = load_upload(data, fmt, limits)
    new_mesh = loaded.mesh  # a cloud: its reconstruction, drawn with its cloud
    result = result or {}
    if result:  # two lines: what was adapted, then how it went
        full_title = title + ("<br>" if kind == "html" else "\n") + viz.result_title(result)
    else:
        full_title = title
    demo_mesh, demo_grasps = None, []
    if demo is not None:
        demo_mesh = load_limited(demo.mesh, demo.mesh_format, limits)
        demo_grasps = grasp_tuples(demo_mesh, demo.grasps_json())
    scene = viz.result_scene(demo_mesh, new_mesh, result, demo_grasps=demo_grasps,
                             friction=GRASP.friction if friction is None else friction,
                             title=full_title,
                             face_unobserved=None if loaded.reconstruction is None
                             else loaded.reconstruction.face_unobserved,
                             cloud_points=None if loaded.cloud is None else loaded.cloud.points)
    return _out(scene, kind, size, plotlyjs)


def demo_figure(*, data: bytes, fmt: str, grasps: list[dict[str, Any]], limits: MeshLimits,
                title: str, kind: Kind = "html", size: str = "large",
                plotlyjs: str | bool = True) -> str | bytes:
    """A demo's view: its mesh and each stored grasp with friction cones (``size`` for PNG)."""
    from graspcore import viz

    mesh = load_limited(data, fmt, limits)
    scene = viz.demo_scene(mesh, grasp_tuples(mesh, grasps),
                           title="" if size == "small" else title)
    return _out(scene, kind, size, plotlyjs)
