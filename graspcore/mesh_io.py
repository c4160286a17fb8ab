"""Mesh intake: bytes plus an explicit format in, a validated :class:`~graspcore.mesh.Mesh` out.

Meshes are only ever read from bytes, never from a path, so nothing beside a file (an OBJ's
material library, a glTF's external buffers) can be opened. Every refusal is a
:class:`~graspcore.errors.MeshError` whose ``reason`` is a stable code and whose message says
what is wrong.

Cleaning, in order: merge duplicate vertices, drop degenerate and duplicate faces, drop
unreferenced vertices, make the winding consistent and the normals point outward.
"""

from __future__ import annotations

import io
import re
import struct
import warnings

import numpy as np
import trimesh

from graspcore.constants import LIMITS, TOL
from graspcore.errors import MeshError
from graspcore.mesh import Mesh
from graspcore.mesh_scan import glb_vertex_count, triangle_count

ACCEPTED_FORMATS: tuple[str, ...] = ("stl", "ply", "obj", "off", "glb")
"""File formats accepted by :func:`load_mesh` (the allow-list)."""

_PLY_ELEMENT = re.compile(rb"^element\s+(\w+)\s+(\d+)\s*$", re.MULTILINE)


def normalise_format(file_type: str | None) -> str:
    """Return the lower-case format name for ``file_type`` (``".STL"`` -> ``"stl"``).

    Raises
    ------
    MeshError
        ``unsupported_format`` when the format is not in :data:`ACCEPTED_FORMATS`.
    """
    fmt = (file_type or "").strip().lower().lstrip(".")
    if fmt not in ACCEPTED_FORMATS:
        raise MeshError(
            f"unsupported mesh format {file_type!r}; accepted: {', '.join(ACCEPTED_FORMATS)}",
            reason="unsupported_format",
        )
    return fmt


def _check_declared_size(data: bytes, fmt: str, max_faces: int, max_vertices: int) -> None:
    """Refuse files whose header claims more elements than the caps, before parsing them."""
    declared: list[tuple[str, int]] = []
    if fmt == "ply":
        end = data.find(b"end_header")
        header = data[: end if end >= 0 else 4096]
        for name, count in _PLY_ELEMENT.findall(header):
            declared.append((name.decode("ascii", "replace"), int(count)))
    elif fmt == "off":
        lines = [ln.split(b"#")[0].strip() for ln in data[:4096].splitlines()]
        lines = [ln for ln in lines if ln]
        if lines and lines[0].upper().endswith(b"OFF"):
            first = lines[0][:-3].strip() or (lines[1] if len(lines) > 1 else b"")
            parts = first.split()
            if len(parts) >= 2 and parts[0].isdigit() and parts[1].isdigit():
                declared += [("vertex", int(parts[0])), ("face", int(parts[1]))]
    elif fmt == "stl" and len(data) >= 84 and not data[:5].lower() == b"solid":
        (n_faces,) = struct.unpack("<I", data[80:84])
        if 84 + 50 * n_faces != len(data):
            raise MeshError(
                f"binary STL header declares {n_faces} faces but the file holds "
                f"{(len(data) - 84) / 50:.1f}",
                reason="unparsable",
            )
        declared.append(("face", n_faces))
    for name, count in declared:
        if name.startswith("face") and count > max_faces:
            raise MeshError(
                f"mesh declares {count} faces, more than the limit of {max_faces}",
                reason="too_many_faces",
            )
        if name.startswith("vert") and count > max_vertices:
            raise MeshError(
                f"mesh declares {count} vertices, more than the limit of {max_vertices}",
                reason="too_many_vertices",
            )


def _check_triangle_count(data: bytes, fmt: str, max_faces: int, max_vertices: int) -> None:
    """Refuse files whose polygon faces would triangulate past the face cap, before parsing.

    The parsers split every n-gon into ``n - 2`` triangles; :mod:`graspcore.mesh_scan` counts
    them first (a 52 MB OBJ face line of 26 million corners is refused here in a fraction of a
    second, instead of after gigabytes of triangles). For GLB, placed instances count too.
    """
    triangles = triangle_count(data, fmt)
    if triangles is not None and triangles > max_faces:
        raise MeshError(
            f"mesh would make {triangles} triangles once its polygons are split, more than the "
            f"limit of {max_faces} faces",
            reason="too_many_faces",
        )
    if fmt == "glb":
        vertices = glb_vertex_count(data)
        if vertices is not None and vertices > max_vertices:
            raise MeshError(
                f"mesh scene places {vertices} vertices, more than the limit of {max_vertices}",
                reason="too_many_vertices",
            )


def _parse(data: bytes, fmt: str) -> tuple[np.ndarray, np.ndarray]:
    """Parse bytes into raw (vertices, faces) without any processing."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(
                io.BytesIO(data), file_type=fmt, force="mesh", process=False, resolver=None
            )
    except MeshError:
        raise
    except Exception as exc:  # any parser failure is the file's fault, not ours
        why = (f"no element or property {exc}" if isinstance(exc, KeyError)
               else str(exc).strip() or type(exc).__name__)
        raise MeshError(f"cannot parse {fmt} data ({why}): the file is truncated or not "
                        f"{fmt}; export it again, or name its real format", reason="unparsable"
                        ) from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{fmt} data holds no triangle mesh", reason="empty")
    try:
        vertices = np.asarray(loaded.vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
    except (TypeError, ValueError) as exc:
        raise MeshError(
            f"cannot read {fmt} data as triangles: {exc}", reason="unparsable"
        ) from None
    return vertices, faces


def mesh_from_arrays(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    max_faces: int = LIMITS.max_faces,
    max_vertices: int = LIMITS.max_vertices,
) -> Mesh:
    """Validate and clean raw arrays into a :class:`Mesh`.

    Parameters
    ----------
    vertices : (n, 3) float
        Vertex positions in metres, z up.
    faces : (m, 3) int
        Triangle vertex indices.
    max_faces, max_vertices : int
        Caps; larger meshes are refused.

    Raises
    ------
    MeshError
        With reason ``empty``, ``non_finite``, ``index_out_of_range``, ``zero_area``,
        ``too_many_faces`` or ``too_many_vertices``.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise MeshError(f"mesh has no vertices (shape {vertices.shape})", reason="empty")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise MeshError(f"mesh has no triangular faces (shape {faces.shape})", reason="empty")
    if len(faces) > max_faces:
        raise MeshError(
            f"mesh has {len(faces)} faces, more than the limit of {max_faces}",
            reason="too_many_faces",
        )
    if len(vertices) > max_vertices:
        raise MeshError(
            f"mesh has {len(vertices)} vertices, more than the limit of {max_vertices}",
            reason="too_many_vertices",
        )
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise MeshError(
            f"{int(bad.sum())} vertices have NaN or infinite coordinates "
            f"(first at index {int(np.flatnonzero(bad)[0])})",
            reason="non_finite",
        )
    if not np.issubdtype(faces.dtype, np.integer):
        raise MeshError("face indices are not integers", reason="unparsable")
    faces = faces.astype(np.int64)
    out = (faces < 0) | (faces >= len(vertices))
    if out.any():
        row = int(np.flatnonzero(out.any(axis=1))[0])
        raise MeshError(
            f"{int(out.any(axis=1).sum())} faces index vertices outside 0..{len(vertices) - 1} "
            f"(first: face {row} = {faces[row].tolist()})",
            reason="index_out_of_range",
        )

    tm = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    tm.merge_vertices(digits_vertex=TOL.merge_digits)
    area = tm.area_faces
    keep = area > TOL.zero_area
    if not keep.any():
        raise MeshError(
            f"mesh has zero surface area (total {float(area.sum()):.3g} m^2)", reason="zero_area"
        )
    tm.update_faces(keep)
    tm.update_faces(tm.unique_faces())
    tm.remove_unreferenced_vertices()
    trimesh.repair.fix_normals(tm, multibody=True)
    return Mesh(tm)


def load_mesh(
    data: bytes,
    file_type: str,
    *,
    max_faces: int = LIMITS.max_faces,
    max_vertices: int = LIMITS.max_vertices,
    max_bytes: int = LIMITS.max_bytes,
) -> Mesh:
    """Load a mesh from bytes in an explicitly named format.

    Parameters
    ----------
    data : bytes
        The file's contents. Never a path: nothing else is ever opened.
    file_type : str
        One of :data:`ACCEPTED_FORMATS` (case and a leading dot are ignored).
    max_faces, max_vertices, max_bytes : int
        Caps on faces, vertices and input size; exceeding one is a ``MeshError``.

    Returns
    -------
    Mesh
        Cleaned: duplicate vertices merged, degenerate and duplicate faces dropped, outward normals.

    Raises
    ------
    MeshError
        When the data is empty, unparsable, non-finite, out of range, of zero area or too large.
    """
    fmt = normalise_format(file_type)
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MeshError(f"mesh data must be bytes, not {type(data).__name__}", reason="unparsable")
    data = bytes(data)
    if not data.strip():
        raise MeshError("mesh data is empty", reason="empty")
    if len(data) > max_bytes:
        raise MeshError(
            f"mesh data is {len(data)} bytes, more than the limit of {max_bytes}",
            reason="too_large",
        )
    _check_declared_size(data, fmt, max_faces, max_vertices)
    _check_triangle_count(data, fmt, max_faces, max_vertices)
    vertices, faces = _parse(data, fmt)
    return mesh_from_arrays(vertices, faces, max_faces=max_faces, max_vertices=max_vertices)


def export_mesh(mesh: Mesh | trimesh.Trimesh, file_type: str) -> bytes:
    """Serialise a mesh to bytes in one of :data:`ACCEPTED_FORMATS`."""
    fmt = normalise_format(file_type)
    tm = mesh.trimesh if isinstance(mesh, Mesh) else mesh
    out = tm.export(file_type=fmt)
    return out.encode() if isinstance(out, str) else bytes(out)
