"""Pre-scan of mesh files: how many triangles a parser will make, counted before it runs.

A file's header can declare few faces while its faces are polygons: one OBJ face line with 26
million corners is a 52 MB file that a parser triangulates into 26 million triangles (gigabytes)
before any face limit can apply. :func:`triangle_count` counts the triangles each accepted format
will produce (``corners - 2`` per polygon, as the fan triangulation of the parsers gives) with
memory proportional to the file, so :func:`graspcore.mesh_io.load_mesh` refuses it first.

Per format:

* **OBJ**: every ``f`` line, its corners counted in blocks of the file with numpy.
* **PLY** (ASCII and binary): the header's elements walked in order; the face element's vertex
  list lengths are read record by record (the declared counts are checked against the limits
  before this runs, so the walk is bounded).
* **OFF**: the face lines after the vertex lines (comments and blank lines skipped, as the
  parser does); only each line's first number is read.
* **GLB**: the JSON chunk's primitives (index or position accessor counts and the primitive
  mode), times the number of times the scene's node tree instantiates each mesh.
* **STL**: triangles only; the binary header's count is checked by the caller.

A file this scan cannot follow (truncated, malformed) returns ``None`` and is left to the
parser, which refuses it (nothing was allocated in proportion to a claimed size).
"""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Iterator

import numpy as np

_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2,
              "int16": 2, "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4,
              "float": 4, "float32": 4, "double": 8, "float64": 8}
_PLY_CODES = {1: "b", 2: "h", 4: "i", 8: "q"}
_NONSPACE = re.compile(rb"\S")
_UNREADABLE = (ValueError, KeyError, IndexError, TypeError, AttributeError, OverflowError,
               StopIteration, RecursionError, struct.error)
"""What a malformed file raises in the scan: the answer is then "cannot tell"."""


def triangle_count(data: bytes, fmt: str) -> int | None:
    """Triangles the parser will make of ``data`` in format ``fmt`` (``None``: cannot tell).

    Parameters
    ----------
    data : bytes
    fmt : str
        One of ``stl``, ``ply``, ``obj``, ``off``, ``glb`` (already normalised).
    """
    try:
        if fmt == "obj":
            return _obj(data)
        if fmt == "ply":
            return _ply(data)
        if fmt == "off":
            return _off(data)
        if fmt == "glb":
            return _glb(data)[0]
    except _UNREADABLE:
        return None
    return None


def glb_vertex_count(data: bytes) -> int | None:
    """Vertices a GLB's scene will have once its instances are placed (``None``: cannot tell)."""
    try:
        return _glb(data)[1]
    except _UNREADABLE:
        return None


# -- OBJ -------------------------------------------------------------------------------------------
OBJ_CHUNK = 1 << 20
"""Bytes of an OBJ file the scan reads at once, whatever its line lengths (its memory is a
small multiple of this: one 52 MB face line is scanned in 50 pieces, not as one block)."""


def _obj(data: bytes, chunk: int = OBJ_CHUNK) -> int:
    """Triangles of the OBJ's ``f`` lines (a line whose first byte is ``f`` followed by white
    space or the end: ``corners - 2`` each), counted in fixed-size chunks; the line that runs
    over a chunk's end is carried into the next (its tokens so far, whether it is a face line)."""
    total = 0
    prev_sep = True  # the byte before the data counts as white space
    fresh, tokens, face = True, 0, 0  # the carried line: no bytes yet / its tokens / its kind
    view = memoryview(data)
    for at in range(0, len(data), chunk):
        a = np.frombuffer(view[at:at + chunk], dtype=np.uint8)
        n = len(a)
        sep = a <= 32  # white space and control bytes
        starts = ~sep
        np.logical_and(starts[1:], sep[:-1], out=starts[1:])
        starts[0] &= prev_sep
        # segment 0 continues the carried line, segment k >= 1 begins after the k-th newline
        # (a newline belongs to the line it ends); only the last one can run on
        begins = np.concatenate([[0], np.flatnonzero(a == 10) + 1])
        ends = np.append(begins[1:], n)
        per = np.add.reduceat(starts, np.minimum(begins, n - 1), dtype=np.int64)
        per[begins >= ends] = 0  # an empty last segment (reduceat gives one element)
        # kinds: 0 other line, 1 face line, 2 "f" as the chunk's last byte (told by the next)
        b = np.minimum(begins, n - 1)
        after = np.minimum(b + 1, n - 1)
        kind = np.where(a[b] == ord("f"), np.where(b + 1 < n, sep[after], 2), 0).astype(np.int8)
        per[0] += tokens
        if not fresh:
            kind[0] = int(sep[0]) if face == 2 else face
        whole = kind[:-1] == 1  # every segment but the last ends with a newline
        total += int(np.maximum(per[:-1][whole] - 3, 0).sum())
        fresh = bool(begins[-1] >= n)  # the chunk ends with a newline: the next line is new
        tokens, face = (0, 0) if fresh else (int(per[-1]), int(kind[-1]))
        prev_sep = bool(sep[-1])
    if not fresh and face:  # the last line, with no newline after it
        total += max(tokens - 3, 0)
    return total


# -- PLY -------------------------------------------------------------------------------------------
def _ply_header(data: bytes) -> tuple[list[tuple[str, int, list[tuple]]], str, int]:
    """(elements [(name, count, properties)], encoding, offset of the body)."""
    end = data.find(b"end_header")
    if end < 0:
        raise ValueError("no end_header")
    body = data.find(b"\n", end)
    if body < 0:
        raise ValueError("no body")
    elements: list[tuple[str, int, list[tuple]]] = []
    encoding = ""
    for raw in data[:end].decode("ascii", "replace").splitlines():
        words = raw.split()
        if not words:
            continue
        if words[0] == "format":
            encoding = words[1]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if words[1] == "list":
                elements[-1][2].append(("list", words[4], words[2], words[3]))
            else:
                elements[-1][2].append(("scalar", words[2], words[1]))
    return elements, encoding, body + 1


def _face_list(props: list[tuple]) -> int:
    """Index of the vertex-index list among a face element's properties."""
    lists = [i for i, p in enumerate(props) if p[0] == "list"]
    named = [i for i in lists if props[i][1] in ("vertex_indices", "vertex_index")]
    return (named or lists)[0]


def _ply(data: bytes) -> int:
    elements, encoding, offset = _ply_header(data)
    if encoding == "ascii":
        return _ply_ascii(data, elements, offset)
    endian = ">" if "big" in encoding else "<"
    pos, total = offset, 0
    for name, count, props in elements:
        if all(p[0] == "scalar" for p in props):
            pos += count * sum(_PLY_SIZES[p[2]] for p in props)
            continue
        target = _face_list(props) if name == "face" else -1
        for _ in range(count):
            for i, p in enumerate(props):
                if p[0] == "scalar":
                    pos += _PLY_SIZES[p[2]]
                    continue
                size = _PLY_SIZES[p[2]]
                code = _PLY_CODES[size]
                (n,) = struct.unpack_from(endian + (code.upper() if p[2].startswith("u")
                                                    else code), data, pos)
                pos += size + n * _PLY_SIZES[p[3]]
                if i == target:
                    total += max(n - 2, 0)
        if pos > len(data):
            raise ValueError("truncated")
    return total


def _lines_from(data: bytes, pos: int) -> Iterator[tuple[int, int]]:
    """(start, end) of each non-blank line from ``pos`` on (no line is copied)."""
    n = len(data)
    while pos < n:
        end = data.find(b"\n", pos)
        end = n if end < 0 else end
        if _NONSPACE.search(data, pos, end) is not None:
            yield pos, end
        pos = end + 1


def _nth_token(data: bytes, start: int, end: int, k: int) -> int:
    """The ``k``-th (0-based) integer of a line, reading no more of it than needed."""
    head = data[start:min(end, start + 64 * (k + 1))].split(None, k + 1)
    return int(head[k])


def _ply_ascii(data: bytes, elements: list[tuple[str, int, list[tuple]]], offset: int) -> int:
    lines = _lines_from(data, offset)
    total = 0
    for name, count, props in elements:
        if name != "face":
            for _ in range(count):
                next(lines)
            continue
        scalars_before = _face_list(props)
        if any(p[0] == "list" for p in props[:scalars_before]):
            raise ValueError("a list before the vertex indices")
        for _ in range(count):
            start, end = next(lines)
            total += max(_nth_token(data, start, end, scalars_before) - 2, 0)
        break
    return total


# -- OFF -------------------------------------------------------------------------------------------
def _off(data: bytes) -> int:
    m = re.search(rb"(COFF|OFF)", data[:4096])
    if m is None:
        raise ValueError("no OFF header")
    total, done = 0, 0
    counts: tuple[int, int] | None = None
    pos, n = m.end(), len(data)
    while pos < n:
        end = data.find(b"\n", pos)
        end = n if end < 0 else end
        hash_ = data.find(b"#", pos, end)
        stop = end if hash_ < 0 else hash_  # the parser strips comments first
        start, pos = pos, end + 1
        if _NONSPACE.search(data, start, stop) is None:
            continue
        if counts is None:
            words = data[start:min(stop, start + 256)].split()
            counts = (int(words[0]), int(words[1]))
        elif done < counts[0]:
            done += 1
        elif done < counts[0] + counts[1]:
            total += max(_nth_token(data, start, stop, 0) - 2, 0)
            done += 1
        else:
            break
    return total


# -- GLB -------------------------------------------------------------------------------------------
def _glb(data: bytes) -> tuple[int, int]:
    """(triangles, vertices) of a GLB scene, instances included."""
    magic, _, _ = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF":
        raise ValueError("not glb")
    length, kind = struct.unpack_from("<I4s", data, 12)
    if kind != b"JSON":
        raise ValueError("first chunk is not JSON")
    doc = json.loads(data[20:20 + length])
    accessors = doc.get("accessors", [])
    per_mesh = []
    for mesh in doc.get("meshes", []):
        tris = verts = 0
        for prim in mesh.get("primitives", []):
            mode = int(prim.get("mode", 4))
            n_pos = int(accessors[int(prim["attributes"]["POSITION"])]["count"])
            idx = prim.get("indices")
            n = int(accessors[int(idx)]["count"]) if idx is not None else n_pos
            tris += n // 3 if mode == 4 else max(n - 2, 0) if mode in (5, 6) else 0
            verts += n_pos
        per_mesh.append((tris, verts))
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes", [])
    if scenes:
        roots = scenes[int(doc.get("scene", 0))].get("nodes", [])
    else:
        roots = list(range(len(nodes)))
    # instances of every node: paths from the roots (a node tree may reuse a node many times)
    inst = np.zeros(len(nodes), dtype=np.float64)
    for r in roots:
        inst[int(r)] += 1
    order: list[int] = []
    indeg = np.zeros(len(nodes), dtype=np.int64)
    for node in nodes:
        for c in node.get("children", []):
            indeg[int(c)] += 1
    queue = [i for i in range(len(nodes)) if indeg[i] == 0]
    while queue:
        i = queue.pop()
        order.append(i)
        for c in nodes[i].get("children", []):
            indeg[int(c)] -= 1
            if indeg[int(c)] == 0:
                queue.append(int(c))
    if len(order) < len(nodes):
        raise ValueError("the node graph has a cycle")
    for i in order:
        for c in nodes[i].get("children", []):
            inst[int(c)] += inst[i]
    total_t = total_v = 0.0
    if not nodes:  # meshes without a scene: the loader takes each once
        inst = np.zeros(0)
        total_t = float(sum(t for t, _ in per_mesh))
        total_v = float(sum(v for _, v in per_mesh))
    for i, node in enumerate(nodes):
        if "mesh" in node and inst[i] > 0:
            t, v = per_mesh[int(node["mesh"])]
            total_t += inst[i] * t
            total_v += inst[i] * v
    return int(min(total_t, 2.0**62)), int(min(total_v, 2.0**62))
