"""Figures of demos, correspondences and adapted grasps: HTML (plotly) and PNG (matplotlib).

Plotting libraries are imported lazily inside the functions, so ``import graspcore`` stays light.
Both renderers draw the same :class:`Scene`: shaded meshes, sample points with their assigned
points in matching colours, and contacts with their friction cones (apex at the contact, opening
outward along the normal, half-angle ``atan(mu)``). A demo and a new mesh are shown side by side in
one 3-D scene, the new mesh shifted along +x, so matching points can be joined by lines.

The HTML page embeds plotly.js: it works offline, with no CDN.

Every string of a :class:`Scene` (title, layer names: demo names and grasp labels come from
users) is plain text. Line breaks in a title are ``"\n"`` (``"<br>"`` is also read as one, for
callers that build HTML titles); nothing else in it is ever markup: plotly, which renders a
subset of HTML in titles and legends (``<a href>`` would become a live link), gets ``<``, ``>`` and
``&`` as entities (:func:`plotly_text`), and matplotlib, which parses ``$...$`` as math (``$x^$``
fails to render), gets every ``$`` escaped (:func:`matplotlib_text`).
"""

from __future__ import annotations

import html
import io
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from graspcore.constants import GRASP
from graspcore.errors import GraspSpecError, invalid_parameter
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray

PALETTE = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf", "#393b79", "#637939", "#8c6d31", "#843c39", "#7b4173", "#3182bd",
)
CONTACT_COLOURS = ("#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4")


_BREAK = re.compile(r"<br\s*/?>|\n", re.IGNORECASE)


def plotly_text(text: str) -> str:
    """``text`` for a plotly title, legend or hover label: shown literally, line breaks kept."""
    return "<br>".join(html.escape(part, quote=False) for part in _BREAK.split(text))


def matplotlib_text(text: str) -> str:
    """``text`` for a matplotlib title or label: ``$`` escaped (no math), ``<br>`` a newline."""
    return "\n".join(_BREAK.split(text)).replace("$", r"\$")


@dataclass(frozen=True)
class MeshLayer:
    name: str
    vertices: FloatArray
    faces: np.ndarray
    colour: str
    opacity: float = 1.0


@dataclass(frozen=True)
class PointLayer:
    name: str
    points: FloatArray
    colours: tuple[str, ...]
    size: float = 4.0
    symbol: str = "circle"


@dataclass(frozen=True)
class ContactLayer:
    name: str
    positions: FloatArray
    normals: FloatArray
    cone_height: float
    friction: float
    colours: tuple[str, ...]


@dataclass(frozen=True)
class Scene:
    """Everything a figure shows, independent of the renderer."""

    title: str
    meshes: list[MeshLayer] = field(default_factory=list)
    points: list[PointLayer] = field(default_factory=list)
    contacts: list[ContactLayer] = field(default_factory=list)
    lines: list[tuple[FloatArray, FloatArray, tuple[str, ...]]] = field(default_factory=list)


def _colours(n: int, palette: Sequence[str] = PALETTE) -> tuple[str, ...]:
    return tuple(palette[i % len(palette)] for i in range(n))


def _offset(demo: Mesh, new: Mesh) -> FloatArray:
    """Translation that puts ``new`` to the right of ``demo`` with a gap, bases level."""
    gap = 0.25 * max(demo.rho, new.rho)
    dx = demo.bounds[1, 0] - new.bounds[0, 0] + gap
    dy = 0.5 * (demo.bounds[0, 1] + demo.bounds[1, 1] - new.bounds[0, 1] - new.bounds[1, 1])
    return np.array([dx, dy, demo.bounds[0, 2] - new.bounds[0, 2]])


def _arr(x: Any, cols: int = 3) -> FloatArray:
    if x is None:
        return np.zeros((0, cols))
    return np.asarray(x, dtype=np.float64).reshape(-1, cols)


def adaptation_scene(
    demo_mesh: Mesh,
    new_mesh: Mesh,
    *,
    demo_points: np.ndarray | None = None,
    new_points: np.ndarray | None = None,
    demo_contacts: np.ndarray | None = None,
    demo_normals: np.ndarray | None = None,
    new_contacts: np.ndarray | None = None,
    new_normals: np.ndarray | None = None,
    friction: float = GRASP.friction,
    title: str = "",
    max_lines: int = 40,
) -> Scene:
    """The demo and the new mesh side by side, with correspondence and contacts.

    Parameters
    ----------
    demo_mesh, new_mesh : Mesh
    demo_points, new_points : (s, 3) float, optional
        Demo sample points and the new-mesh points assigned to them (row i matches row i).
    demo_contacts, demo_normals : (c, 3) float, optional
        The demo grasp.
    new_contacts, new_normals : (c, 3) float, optional
        The adapted grasp (row i adapted from demo contact i).
    friction : float
        mu, for the cones' half-angle.
    max_lines : int
        At most this many correspondence lines are drawn (evenly chosen), to keep it readable.
    """
    shift = _offset(demo_mesh, new_mesh)
    dp, npts = _arr(demo_points), _arr(new_points) + shift
    if len(dp) != len(_arr(new_points)):
        raise GraspSpecError("demo_points and new_points must have the same number of rows")
    scene = Scene(title=title)
    scene.meshes.append(MeshLayer("demo", demo_mesh.vertices, demo_mesh.faces, "#c9d3e0"))
    scene.meshes.append(MeshLayer("new", new_mesh.vertices + shift, new_mesh.faces, NEW_COLOUR))
    if len(dp):
        cols = _colours(len(dp))
        scene.points.append(PointLayer("demo samples", dp, cols))
        scene.points.append(PointLayer("assigned new-mesh points", npts, cols))
        pick = np.unique(np.linspace(0, len(dp) - 1, min(max_lines, len(dp))).astype(int))
        scene.lines.append((dp[pick], npts[pick], tuple(cols[i] for i in pick)))
    size = 0.18 * max(demo_mesh.rho, new_mesh.rho)
    for name, pos, nor, off in (
        ("demo contacts", demo_contacts, demo_normals, np.zeros(3)),
        ("adapted contacts", new_contacts, new_normals, shift),
    ):
        p = _arr(pos)
        if len(p):
            n = _arr(nor) if nor is not None else np.tile([0.0, 0.0, 1.0], (len(p), 1))
            scene.contacts.append(ContactLayer(name, p + off, n, size, friction,
                                               _colours(len(p), CONTACT_COLOURS)))
    return scene


def demo_scene(
    mesh: Mesh,
    grasps: Sequence[tuple[str, np.ndarray, np.ndarray]],
    *,
    friction: float = GRASP.friction,
    title: str = "",
) -> Scene:
    """A demo mesh with each stored grasp; ``grasps`` holds (label, positions, normals)."""
    scene = Scene(title=title)
    scene.meshes.append(MeshLayer("demo", mesh.vertices, mesh.faces, "#c9d3e0"))
    size = 0.18 * mesh.rho
    for i, (label, pos, nor) in enumerate(grasps):
        p = _arr(pos)
        colour = CONTACT_COLOURS[i % len(CONTACT_COLOURS)]
        scene.contacts.append(ContactLayer(label or f"grasp {i}", p, _arr(nor), size, friction,
                                           (colour,) * len(p)))
    return scene


def _contacts(grasp: Mapping[str, Any]) -> tuple[FloatArray, FloatArray]:
    """(c, 3) positions and normals of a grasp JSON object (normals NaN where absent)."""
    contacts = grasp.get("contacts") or []
    pos = _arr([c["position"] for c in contacts])
    nor = _arr([c.get("normal") or [np.nan] * 3 for c in contacts])
    return pos, nor


def result_title(result: Mapping[str, Any], *, demo_name: str = "") -> str:
    """One line for a stored result: outcome, epsilon against its target, demo and grasp."""
    grasp = result.get("grasp") or {}
    eps = result.get("epsilon_l1")
    outcome = "success" if result.get("success") else "FAILED"
    parts = [outcome]
    if eps is not None:
        parts.append(f"eps_L1 {float(eps):.4f}")
    demo = result.get("demo_id")
    if demo is not None:
        parts.append(f"demo {demo}" + (f" ({demo_name})" if demo_name else ""))
    if grasp.get("label"):
        parts.append(f"grasp {grasp['label']!r}")
    attempts = result.get("attempts") or []
    if attempts:
        parts.append(f"{len(attempts)} attempt{'s' if len(attempts) != 1 else ''}")
    gripper = result.get("gripper")
    if gripper:
        if not gripper.get("valid"):
            parts.append(f"{gripper['model']}: {gripper.get('failure')}")
        elif gripper.get("width") is not None:
            parts.append(f"{gripper['model']} width {1000 * float(gripper['width']):.1f} mm")
        else:
            parts.append(f"{gripper['model']} (hand)")
    sim = simulation_title(result.get("simulation"))
    if sim:
        parts.append(sim)
    return ", ".join(parts)


def simulation_title(sim: Mapping[str, Any] | None) -> str:
    """``simulated 75 % (12/16) [48, 90] sim-1``: a stored simulation's success rate with its
    Wilson 95 % interval; "" without one (none asked for), ``simulation skipped`` when none ran."""
    if not sim:
        return ""
    if sim.get("skipped") or sim.get("rate") is None:
        return "simulation skipped"
    lo, hi = sim.get("wilson_interval") or sim.get("interval") or (None, None)
    band = "" if lo is None else f" [{100 * float(lo):.0f}, {100 * float(hi):.0f}]"
    hull = " (single hull)" if (sim.get("decomposition") or {}).get("single_hull") else ""
    return (f"simulated {100 * float(sim['rate']):.0f} % ({sim.get('successes')}/"
            f"{sim.get('n_trials')}){band} {sim.get('sim_version', '')}{hull}").rstrip()


def result_scene(
    demo_mesh: Mesh | None,
    new_mesh: Mesh,
    result: Mapping[str, Any],
    *,
    demo_grasps: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
    friction: float = GRASP.friction,
    title: str | None = None,
    face_unobserved: np.ndarray | None = None,
    cloud_points: np.ndarray | None = None,
) -> Scene:
    """The figure of one stored adaptation, from ``AdaptationResult.to_json()`` and the meshes.

    Parameters
    ----------
    demo_mesh : Mesh or None
        The chosen demo's mesh (None when no demo was chosen: the new mesh alone is shown).
    new_mesh : Mesh
        The new mesh as it was given (the result's grasp and correspondence points are in its
        original frame, whatever the upright option).
    result : mapping
        ``AdaptationResult.to_json()``. Its ``correspondence`` entry supplies the sample points
        and the demo grasp; results stored without one show the grasps only, the demo grasp
        taken from ``demo_grasps`` by label.
    demo_grasps : sequence of (label, (c, 3) positions, (c, 3) normals)
        The demo's stored grasps (only used without a ``correspondence`` entry).
    title : str, optional
        Default :func:`result_title`.
    face_unobserved : (m,) bool, optional
        A surface reconstructed from a point cloud: its faces no observed point supports
        (:attr:`graspcore.pointcloud.Reconstruction.face_unobserved`), drawn faded.
    cloud_points : (p, 3) float, optional
        The observed points (at most :data:`MAX_CLOUD_POINTS` drawn, evenly chosen).
    """
    if title is None:
        title = result_title(result)
    grasp = result.get("grasp") or {}
    new_pos, new_nor = _contacts(grasp)
    if demo_mesh is None:
        shown = [("adapted contacts", new_pos, new_nor)] if len(new_pos) else []
        scene = demo_scene(new_mesh, shown, friction=friction, title=title)
        observed_layers(scene, new_mesh, face_unobserved, cloud_points, np.zeros(3),
                        layer="demo")
        scene.meshes.extend(gripper_layers(result.get("gripper")))
        return scene
    corr = result.get("correspondence") or {}
    dg = corr.get("demo_grasp")
    if dg is not None:
        demo_pos, demo_nor = _contacts(dg)
    else:
        found = next((g for g in demo_grasps if g[0] == grasp.get("label")), None)
        demo_pos, demo_nor = (_arr(found[1]), _arr(found[2])) if found else (_arr(None),) * 2
    scene = adaptation_scene(
        demo_mesh, new_mesh,
        demo_points=_arr(corr.get("demo_points")), new_points=_arr(corr.get("new_points")),
        demo_contacts=demo_pos, demo_normals=demo_nor,
        new_contacts=new_pos if len(new_pos) else None,
        new_normals=new_nor if len(new_nor) else None,
        friction=friction, title=title,
    )
    observed_layers(scene, new_mesh, face_unobserved, cloud_points, _offset(demo_mesh, new_mesh))
    scene.meshes.extend(gripper_layers(result.get("gripper"), _offset(demo_mesh, new_mesh)))
    return scene


MAX_CLOUD_POINTS = 4000
"""Most observed points a view draws."""

NEW_COLOUR = "#e0d6c9"
UNOBSERVED_COLOUR = "#b9b9b9"


def observed_layers(scene: Scene, new_mesh: Mesh, face_unobserved: np.ndarray | None,
                    cloud_points: np.ndarray | None, shift: np.ndarray, *,
                    layer: str = "new") -> None:
    """Split ``scene``'s mesh layer named ``layer`` (the new mesh) into its observed faces
    and, faded, the faces no observed point supports; add the observed points (shifted like
    the new mesh)."""
    if face_unobserved is not None:
        fu = np.asarray(face_unobserved, dtype=bool)
        i = next((k for k, m in enumerate(scene.meshes) if m.name == layer), None)
        if i is not None and len(fu) == new_mesh.n_faces and fu.any():
            whole = scene.meshes[i]
            scene.meshes[i] = replace(whole, name="new (observed)", faces=whole.faces[~fu])
            scene.meshes.insert(i + 1, MeshLayer(
                "new (unobserved: reconstructed, no point within support)", whole.vertices,
                whole.faces[fu], UNOBSERVED_COLOUR, opacity=0.3))
    if cloud_points is not None and len(cloud_points):
        pts = _arr(cloud_points)
        pick = np.unique(np.linspace(0, len(pts) - 1, min(MAX_CLOUD_POINTS, len(pts))).astype(int))
        scene.points.append(PointLayer(f"observed points ({len(pick)} of {len(pts)})",
                                       pts[pick] + shift, ("#3b6e8f",) * len(pick),
                                       size=1.5))


_BOX_QUADS = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                       [1, 5, 7, 3]])
_BOX_FACES = np.concatenate([_BOX_QUADS[:, [0, 1, 2]], _BOX_QUADS[:, [0, 2, 3]]])
"""Triangles of a box over :meth:`graspcore.grippers.frames.Box.corners` (ij order)."""


def gripper_layers(gripper: Mapping[str, Any] | None, shift: np.ndarray | None = None,
                   *, frame: str = "upload") -> list[MeshLayer]:
    """The gripper's collision boxes, closed at its pose and ghosted at its pre-grasp, and the
    grasp frame's axes at the pose (x closing red, y green, z approach blue; 40 mm).

    Parameters
    ----------
    gripper : mapping or None
        ``AdaptationResult.to_json()["gripper"]`` (:func:`graspcore.pipeline.gripper_json`);
        nothing is drawn when it is None or not valid.
    shift : (3,) float, optional
        Added to every vertex (where the scene draws the new mesh).
    frame : {"upload", "object"}
        Which of the configuration's frames to draw in (the views show the mesh as uploaded).
    """
    if not gripper or not gripper.get("valid"):
        return []
    from graspcore.grippers import ParallelJawGripper, get_gripper

    model = get_gripper(str(gripper["model"]))
    poses = gripper["upload"] if frame == "upload" else gripper
    pose, pre = np.asarray(poses["pose"], dtype=float), np.asarray(poses["pre_grasp"], dtype=float)
    off = np.zeros(3) if shift is None else np.asarray(shift, dtype=float)
    layers = []
    for name, at, opening, colour, opacity in (
            ("gripper (closed)", pose, gripper.get("width"), "#4c6a8a", 0.9),
            ("gripper pre-grasp", pre, gripper.get("pre_grasp_width"), "#8fa9c4", 0.22)):
        if isinstance(model, ParallelJawGripper):
            boxes = model.boxes(float(opening if opening is not None else model.stroke_max), at)
        else:
            boxes = model.boxes(np.asarray(gripper["joints"], dtype=float), at)
        corners = np.concatenate([b.corners() for b in boxes]) + off
        faces = np.concatenate([_BOX_FACES + 8 * i for i in range(len(boxes))])
        layers.append(MeshLayer(name, corners, faces, colour, opacity))
    # the grasp frame at the pose: x (closing) red, y green, z (approach) blue
    from graspcore.grippers.frames import Box

    length = 0.04
    for axis, colour in enumerate(("#d62728", "#2ca02c", "#1f77b4")):
        half = np.full(3, 0.0012)
        half[axis] = length / 2
        centre = np.zeros(3)
        centre[axis] = length / 2
        box = Box(f"grasp frame {'xyz'[axis]}", centre, half, np.eye(3)).transformed(pose)
        layers.append(MeshLayer(box.name, box.corners() + off, _BOX_FACES, colour, 1.0))
    return layers


def _cone_mesh(apex: np.ndarray, normal: np.ndarray, height: float, friction: float,
               sections: int = 16) -> tuple[FloatArray, np.ndarray]:
    """A cone surface with its apex at ``apex`` opening along ``normal``."""
    n = normal / max(np.linalg.norm(normal), 1e-12)
    helper = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    theta = 2 * np.pi * np.arange(sections) / sections
    radius = height * friction
    ring = apex + height * n + radius * (np.cos(theta)[:, None] * t1 + np.sin(theta)[:, None] * t2)
    verts = np.vstack([apex, ring])
    faces = np.array([[0, 1 + i, 1 + (i + 1) % sections] for i in range(sections)])
    return verts, faces


# -- plotly ---------------------------------------------------------------------------------
def to_plotly(scene: Scene):
    """A ``plotly.graph_objects.Figure`` of ``scene``."""
    import plotly.graph_objects as go  # noqa: TID251  (lazy by design)

    fig = go.Figure()
    for m in scene.meshes:
        v, f = m.vertices, m.faces
        fig.add_trace(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2],
                                color=m.colour, opacity=m.opacity, name=plotly_text(m.name),
                                flatshading=False,
                                lighting={"ambient": 0.45, "diffuse": 0.8, "specular": 0.1},
                                showlegend=True, hoverinfo="name"))
    for p in scene.points:
        fig.add_trace(go.Scatter3d(x=p.points[:, 0], y=p.points[:, 1], z=p.points[:, 2],
                                   mode="markers", name=plotly_text(p.name),
                                   marker={"size": p.size, "color": list(p.colours),
                                           "symbol": p.symbol}))
    for a, b, _cols in scene.lines:
        xs, ys, zs = [], [], []
        for u, w in zip(a, b, strict=True):
            xs += [u[0], w[0], None]
            ys += [u[1], w[1], None]
            zs += [u[2], w[2], None]
        fig.add_trace(go.Scatter3d(x=xs, y=ys, z=zs, mode="lines", name="correspondence",
                                   line={"color": "rgba(90,90,90,0.35)", "width": 2}))
    for c in scene.contacts:
        fig.add_trace(go.Scatter3d(x=c.positions[:, 0], y=c.positions[:, 1],
                                   z=c.positions[:, 2], mode="markers",
                                   name=plotly_text(c.name),
                                   marker={"size": 7, "color": list(c.colours),
                                           "line": {"color": "black", "width": 1}}))
        for p, n, col in zip(c.positions, c.normals, c.colours, strict=True):
            v, f = _cone_mesh(p, n, c.cone_height, c.friction)
            fig.add_trace(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1],
                                    k=f[:, 2], color=col, opacity=0.45, showlegend=False,
                                    name=plotly_text(f"{c.name} cone"), hoverinfo="name"))
    title = plotly_text(scene.title)
    lines = title.count("<br>") + 1
    fig.update_layout(title={"text": title, "font": {"size": 15}},
                      scene={"aspectmode": "data"},
                      margin={"l": 0, "r": 0, "t": 20 + 22 * lines, "b": 0},
                      legend={"x": 0, "y": 1})
    return fig


def to_html(scene: Scene, *, div_id: str = "graspdb-view", plotlyjs: str | bool = True) -> str:
    """An interactive HTML page.

    Parameters
    ----------
    scene : Scene
    div_id : str
        Id of the plot's ``<div>``.
    plotlyjs : True or str
        True embeds plotly.js (about 4.8 MB: a self-contained file that works offline, no CDN);
        a URL ending in ``.js`` loads it from there instead (the service serves one cached
        copy, so each view is tens of kB).
    """
    if not (plotlyjs is True or (isinstance(plotlyjs, str) and plotlyjs.endswith(".js"))):
        raise invalid_parameter("plotlyjs", "True or a URL ending in .js", plotlyjs)
    fig = to_plotly(scene)
    return str(fig.to_html(full_html=True, include_plotlyjs=plotlyjs, div_id=div_id,
                           config={"displaylogo": False, "responsive": True}))


def plotly_js_file() -> str:
    """Path of the plotly.min.js bundled with the installed plotly (what ``to_html`` embeds)."""
    import os

    import plotly  # noqa: TID251  (lazy by design)

    return os.path.join(os.path.dirname(plotly.__file__), "package_data", "plotly.min.js")


# -- matplotlib -----------------------------------------------------------------------------
def to_png(scene: Scene, *, size: tuple[float, float] = (9.0, 5.0), dpi: int = 110,
           elev: float = 22.0, azim: float = -60.0) -> bytes:
    """A PNG image of ``scene`` (matplotlib, Agg backend, no display needed)."""
    import matplotlib  # noqa: TID251  (lazy by design)

    matplotlib.use("Agg", force=True)
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: TID251
    from matplotlib.figure import Figure  # noqa: TID251
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: TID251

    fig = Figure(figsize=size, dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    light = np.array([0.3, -0.5, 0.8])
    light /= np.linalg.norm(light)
    all_pts = []
    for m in scene.meshes:
        tri = m.vertices[m.faces]
        nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-18)
        shade = 0.45 + 0.55 * np.clip(nrm @ light, 0, 1)
        base = np.array(matplotlib.colors.to_rgb(m.colour))
        cols = np.clip(shade[:, None] * base[None, :], 0, 1)
        ax.add_collection3d(Poly3DCollection(tri, facecolors=cols, edgecolors="none",
                                             alpha=m.opacity))
        all_pts.append(m.vertices)
    for p in scene.points:
        ax.scatter(p.points[:, 0], p.points[:, 1], p.points[:, 2], c=list(p.colours),
                   s=p.size * 3, depthshade=False)
    for a, b, _cols in scene.lines:
        for u, w in zip(a, b, strict=True):
            ax.plot([u[0], w[0]], [u[1], w[1]], [u[2], w[2]], color="0.4", alpha=0.35, lw=0.8)
    for c in scene.contacts:
        ax.scatter(c.positions[:, 0], c.positions[:, 1], c.positions[:, 2], c=list(c.colours),
                   s=60, edgecolors="black", depthshade=False,
                   label=matplotlib_text(c.name))
        for p, n, col in zip(c.positions, c.normals, c.colours, strict=True):
            v, f = _cone_mesh(p, n, c.cone_height, c.friction)
            ax.add_collection3d(Poly3DCollection(v[f], facecolors=col, alpha=0.35,
                                                 edgecolors="none"))
            all_pts.append(v)
    pts = np.vstack(all_pts) if all_pts else np.zeros((1, 3))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    # equal scale on every axis, the box shaped like the content (no empty cube around a wide
    # side-by-side pair); a floor of 30% of the largest extent keeps flat scenes visible
    mid = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2, 0.3 * max(float((hi - lo).max()) / 2, 1e-9))
    ax.set_xlim(mid[0] - half[0], mid[0] + half[0])
    ax.set_ylim(mid[1] - half[1], mid[1] + half[1])
    ax.set_zlim(mid[2] - half[2], mid[2] + half[2])
    ax.set_box_aspect(tuple(half), zoom=1.1)
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if scene.title:
        ax.set_title(matplotlib_text(scene.title), fontsize=10)
    fig.subplots_adjust(0, 0, 1, 0.95)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
