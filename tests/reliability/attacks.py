"""Generators of the resource attacks of issue 14 (meshes and request fields, never stored files).

Each returns bytes or plain values, built deterministically from its size arguments, so the tests
can send a small version and ``bench/reliability.py`` a large one.

* :func:`fan_arrays` / :func:`fan_ply`: ``n`` triangles sharing one edge (vertices ``[0, 0, 0]``,
  ``[0, 0, 0.05]`` and a ring of ``n`` points at radius 0.03, height 0.025; faces ``(0, 1, i)``): a
  surface folded over itself ``n`` times inside a 6 cm box, 25 bytes per triangle.
* :func:`ngon_obj`, :func:`ngon_ply`, :func:`ngon_off`: one polygon face with ``corners`` corners
  (triangulated into ``corners - 2`` triangles by a parser that does not count first).
* :func:`disjoint_ply`: ``n`` disjoint 1 mm triangles (one part each).
* :func:`garbage`: random bytes under a mesh file name.
* :data:`LABELS`: grasp labels and demo names that broke the service: a lone surrogate, matplotlib
  math text, markup.
* :func:`big_int_grasp`: a grasp whose coordinate is a 309-digit integer.
"""

from __future__ import annotations

import json
import struct

import numpy as np


def fan_arrays(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (n + 2, 3), faces (n, 3)) of the one-edge fan."""
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([0.03 * np.cos(a), 0.03 * np.sin(a), np.full(n, 0.025)], axis=1)
    vertices = np.concatenate([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.05]], ring])
    faces = np.stack([np.zeros(n, np.int64), np.ones(n, np.int64), np.arange(2, n + 2)], axis=1)
    return vertices, faces


def binary_ply(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """Little-endian binary PLY of float32 vertices and int32 triangle faces."""
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(vertices)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    v = np.asarray(vertices, dtype="<f4").tobytes()
    rec = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = faces
    return head.encode() + v + rec.tobytes()


def fan_ply(n: int) -> bytes:
    """The one-edge fan of ``n`` triangles as binary PLY (about 25 bytes per triangle)."""
    return binary_ply(*fan_arrays(n))


def disjoint_ply(n: int, seed: int = 0) -> bytes:
    """``n`` disjoint 1 mm right triangles scattered in a 10 cm cube (binary PLY)."""
    c = np.random.default_rng(seed).random((n, 3)) * 0.1
    tri = c[:, None, :] + np.array([[0, 0, 0], [0.001, 0, 0], [0, 0.001, 0]])[None]
    return binary_ply(tri.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3))


def _ring(corners: int) -> np.ndarray:
    a = 2 * np.pi * np.arange(corners) / corners
    return np.stack([0.05 * np.cos(a), 0.05 * np.sin(a), np.zeros(corners)], axis=1)


def ngon_obj(corners: int) -> bytes:
    """An OBJ with ``corners`` vertices on a circle and one face through all of them.

    Only the face line is long: its indices are written as ``"1 2 3 ..."``. To keep a 26-million
    corner file cheap to build, the vertices are written as one repeated ``v`` line set of 3 (the
    face indexes past them: the parser must refuse before it resolves indices).
    """
    head = b"v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nf"
    body = b" 1 2 3" * (corners // 3) + b" 1" * (corners % 3)
    return head + body + b"\n"


def ngon_ply(corners: int, *, binary: bool = False) -> bytes:
    """A PLY with 3 vertices and one face listing ``corners`` (repeated) indices."""
    head = ("ply\nformat {} 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property float z\nelement face 1\nproperty list int int vertex_indices\n"
            "end_header\n").format("binary_little_endian" if binary else "ascii")
    if binary:
        v = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]], dtype="<f4").tobytes()
        idx = np.resize(np.arange(3, dtype="<i4"), corners).tobytes()
        return head.encode() + v + struct.pack("<i", corners) + idx
    body = "0 0 0\n0.05 0 0\n0 0.05 0\n" + str(corners)
    return (head + body).encode() + b" 0 1 2" * (corners // 3) + b" 0" * (corners % 3) + b"\n"


def ngon_off(corners: int) -> bytes:
    """An OFF with 3 vertices and one face listing ``corners`` (repeated) indices."""
    return (b"OFF\n3 1 0\n0 0 0\n0.05 0 0\n0 0.05 0\n" + str(corners).encode()
            + b" 0 1 2" * (corners // 3) + b" 0" * (corners % 3) + b"\n")


def garbage(size: int, seed: int = 0) -> bytes:
    """``size`` random bytes (sent as a mesh: unparsable)."""
    return np.random.default_rng(seed).integers(0, 256, size, dtype=np.uint8).tobytes()


LABELS: dict[str, str] = {
    "surrogate": "\ud800",
    "math-caret": "$x^$",
    "math-left": "$\\left($",
    "markup": '<a href="https://evil.example/">click</a><script>alert(1)</script>',
}
"""Grasp labels or demo names that must be refused (the surrogate) or shown literally."""


def big_int_grasp(digits: int = 309) -> str:
    """Grasp JSON whose first coordinate is a ``digits``-digit integer (overflows a float)."""
    g = {"label": "big", "contacts": [
        {"position": [0.05, 0.0, 0.0]}, {"position": [-0.05, 0.0, 0.0]},
        {"position": [0.0, 0.05, 0.0]}]}
    text = json.dumps(g)
    return text.replace("0.05, 0.0, 0.0", "9" * digits + ", 0.0, 0.0", 1)
