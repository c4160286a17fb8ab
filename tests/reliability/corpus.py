"""A generated corpus of hostile or broken requests for POST /demos, /quality and /adapt.

Every case must be answered with a 4xx problem document: meshes are paired with a grasp whose
contacts lie far off any plausible surface (so a mutated mesh that still parses ends in 422
``contact-off-surface``), and /adapt cases ask for a category no demo has (so a mesh that still
parses ends in 409 ``no-demos``). Generation is deterministic for a given seed.

Families: random bytes; truncated and bit-flipped valid files of every accepted format (ascii
and binary PLY and STL, OBJ, OFF, GLB); headers claiming 10^9 vertices or faces; NaN and
infinite coordinates; face indices out of range; zero-area and single-face meshes; very many
tiny faces; empty, nested and point-only glb scenes and glb with external buffers; grasp JSON
with wrong shapes, NaN, 100 contacts, far-off contacts, deep nesting, thousands of grasps; bad
/adapt options; names and categories of the wrong size.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import trimesh

RADIUS = 0.05


@dataclass(frozen=True)
class Case:
    """One request: endpoint, the mesh file (name, bytes), the other form fields."""

    family: str
    endpoint: str
    filename: str
    mesh: bytes | None
    form: dict[str, str] = field(default_factory=dict)


def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=1, radius=RADIUS)


def grasp(scale: float = 1.0, n: int = 3) -> dict[str, Any]:
    contacts = []
    for k in range(n):
        a = 2 * np.pi * k / n
        v = [float(np.cos(a)), float(np.sin(a)), 0.0]
        contacts.append({"position": [RADIUS * scale * x for x in v], "normal": v})
    return {"label": "pinch", "contacts": contacts}


OFF_SURFACE = json.dumps(grasp(scale=200.0))  # 10 m out: off the surface of any sane mesh


@lru_cache(maxsize=1)
def valid_files() -> dict[str, tuple[str, bytes]]:
    """name -> (format, bytes) of a small icosphere in every accepted format and encoding."""
    tm = sphere()

    def b(x: Any) -> bytes:
        return x.encode() if isinstance(x, str) else bytes(x)

    return {
        "ply-binary": ("ply", b(tm.export(file_type="ply"))),
        "ply-ascii": ("ply", b(tm.export(file_type="ply", encoding="ascii"))),
        "stl-binary": ("stl", b(tm.export(file_type="stl"))),
        "stl-ascii": ("stl", b(tm.export(file_type="stl_ascii"))),
        "obj": ("obj", b(tm.export(file_type="obj"))),
        "off": ("off", b(tm.export(file_type="off"))),
        "glb": ("glb", b(tm.export(file_type="glb"))),
    }


# -- mesh families ----------------------------------------------------------------------------
def _ascii_meshes(v: np.ndarray, f: np.ndarray) -> dict[str, bytes]:
    """(v, f) written by hand as ascii PLY, OBJ and OFF (no validation on the way)."""
    vs = "\n".join(" ".join(repr(float(x)) for x in row) for row in v)
    fs = "\n".join(" ".join(str(int(i)) for i in row) for row in f)
    ply = (f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\n"
           f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\n"
           "end_header\n" + vs + "\n" + "\n".join("3 " + " ".join(str(int(i)) for i in row)
                                                  for row in f) + "\n")
    obj = "\n".join("v " + " ".join(repr(float(x)) for x in row) for row in v) + "\n" + "\n".join(
        "f " + " ".join(str(int(i) + 1) for i in row) for row in f) + "\n"
    off = f"OFF\n{len(v)} {len(f)} 0\n{vs}\n" + "\n".join(
        "3 " + " ".join(str(int(i)) for i in row) for row in f) + "\n"
    del fs
    return {"ply": ply.encode(), "obj": obj.encode(), "off": off.encode()}


def _binary_stl(tri: np.ndarray, declared: int | None = None) -> bytes:
    """Binary STL of (m, 3, 3) triangles; ``declared`` overrides the header's face count."""
    m = len(tri)
    rec = np.zeros(m, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = tri
    return b"\0" * 80 + struct.pack("<I", m if declared is None else declared) + rec.tobytes()


def many_tiny_faces(n: int) -> dict[str, bytes]:
    """``n`` disjoint triangles of 1 um in binary STL and binary PLY (no header count lies)."""
    rng = np.random.default_rng(n)
    base = rng.uniform(-0.05, 0.05, size=(n, 1, 3)).astype(np.float32)
    tri = base + np.array([[0, 0, 0], [1e-6, 0, 0], [0, 1e-6, 0]], dtype=np.float32)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {3 * n}\nproperty float x\n"
              f"property float y\nproperty float z\nelement face {n}\n"
              "property list uchar int vertex_indices\nend_header\n").encode()
    faces = np.zeros(n, dtype=[("c", "u1"), ("i", "<i4", 3)])
    faces["c"] = 3
    faces["i"] = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    ply = header + tri.reshape(-1, 3).astype("<f4").tobytes() + faces.tobytes()
    return {"stl": _binary_stl(tri), "ply": ply}


def _glb(gltf: dict[str, Any], binary: bytes = b"") -> bytes:
    """A glb container around a glTF JSON document (and an optional BIN chunk)."""
    text = json.dumps(gltf).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<I", len(text)) + b"JSON" + text
    if binary:
        binary += b"\0" * (-len(binary) % 4)
        body += struct.pack("<I", len(binary)) + b"BIN\0" + binary
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def _glb_scenes() -> list[tuple[str, bytes]]:
    asset = {"version": "2.0"}
    out = [("empty", _glb({"asset": asset, "scenes": [{"nodes": []}], "scene": 0})),
           ("no-scenes", _glb({"asset": asset}))]
    chain = [{"children": [i + 1]} for i in range(199)] + [{}]
    out.append(("nested-no-geometry", _glb({"asset": asset, "scenes": [{"nodes": [0]}],
                                            "scene": 0, "nodes": chain})))
    out.append(("node-cycle", _glb({"asset": asset, "scenes": [{"nodes": [0]}], "scene": 0,
                                    "nodes": [{"children": [1]}, {"children": [0]}]})))
    deep = trimesh.Scene()
    for i in range(20):
        deep.add_geometry(trimesh.creation.box(extents=[1e-9] * 3), node_name=f"box{i}",
                          transform=trimesh.transformations.translation_matrix([i * 0.1, 0, 0]))
    out.append(("nested-degenerate-boxes", deep.export(file_type="glb")))
    points = trimesh.Scene(trimesh.PointCloud(np.random.default_rng(0).normal(size=(50, 3))))
    out.append(("points-only", points.export(file_type="glb")))  # a case that cannot be built fails
    _, glb = valid_files()["glb"]
    out.append(("external-buffer", _patch_glb(glb, lambda g: [
        b.update(uri="file:///etc/passwd") for b in g.get("buffers", [])])))
    out.append(("external-relative", _patch_glb(glb, lambda g: [
        b.update(uri="../../../../etc/shadow") for b in g.get("buffers", [])])))
    out.append(("accessor-1e9", _patch_glb(glb, lambda g: [
        a.update(count=10**9) for a in g.get("accessors", [])])))
    out.append(("bad-json", glb[:20] + b"{{{{" + glb[24:]))
    return [(name, bytes(data)) for name, data in out]


def _patch_glb(glb: bytes, change: Any) -> bytes:
    """Rewrite a glb's JSON chunk with ``change(gltf_dict)`` (padding kept valid)."""
    length = struct.unpack("<I", glb[12:16])[0]
    gltf = json.loads(glb[20:20 + length].rstrip(b" \0"))
    change(gltf)
    text = json.dumps(gltf).encode()
    text += b" " * (-len(text) % 4)
    rest = glb[20 + length:]
    body = struct.pack("<I", len(text)) + b"JSON" + text + rest
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def mesh_cases(rng: np.random.Generator, tiny_faces: int) -> Iterator[tuple[str, str, bytes]]:
    """Endless (family, format, bytes) of hostile meshes, cycling through the families."""
    files = list(valid_files().items())
    v = sphere().vertices
    f = sphere().faces
    fixed: list[tuple[str, str, bytes]] = []
    for fmt, data in _ascii_meshes(np.where(np.arange(len(v))[:, None] == 3, np.nan, v),
                                   f).items():
        fixed.append(("nan-coordinate", fmt, data))
    for fmt, data in _ascii_meshes(np.where(np.arange(len(v))[:, None] == 5, np.inf, v),
                                   f).items():
        fixed.append(("inf-coordinate", fmt, data))
    tri = v[f].astype(np.float32)
    tri[0, 0, 0] = np.nan
    fixed.append(("nan-coordinate", "stl", _binary_stl(tri)))
    for bad in (len(v), len(v) + 1000, -1, 2**31 - 1):
        g = f.copy()
        g[len(g) // 2, 1] = bad
        for fmt, data in _ascii_meshes(v, g).items():
            if not (fmt == "obj" and bad == -1):  # obj -1 is a valid relative index
                fixed.append(("index-out-of-range", fmt, data))
    for fmt, data in _ascii_meshes(np.zeros((4, 3)), np.array([[0, 1, 2], [1, 2, 3]])).items():
        fixed.append(("zero-area-point", fmt, data))
    line = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=float) * 0.01
    for fmt, data in _ascii_meshes(line, np.array([[0, 1, 2], [1, 2, 3]])).items():
        fixed.append(("zero-area-collinear", fmt, data))
    one = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]], dtype=float)
    for fmt, data in _ascii_meshes(one, np.array([[0, 1, 2]])).items():
        fixed.append(("single-face", fmt, data))
    fixed.append(("single-face", "stl", _binary_stl(one[None].astype(np.float32))))
    big = 10**9
    fixed += [
        ("header-1e9", "ply", f"ply\nformat ascii 1.0\nelement vertex {big}\nproperty float x\n"
         f"property float y\nproperty float z\nelement face 1\nproperty list uchar int "
         f"vertex_indices\nend_header\n0 0 0\n".encode()),
        ("header-1e9", "ply", f"ply\nformat binary_little_endian 1.0\nelement vertex 3\n"
         f"property float x\nproperty float y\nproperty float z\nelement face {big}\n"
         f"property list uchar int vertex_indices\nend_header\n".encode() + b"\0" * 36),
        ("header-1e9", "off", f"OFF\n{big} {big} 0\n0 0 0\n".encode()),
        ("header-1e9", "off", f"OFF {big} 1 0\n0 0 0\n".encode()),
        ("header-1e9", "stl", _binary_stl(tri[:2], declared=big)),
        ("header-1e9", "ply", b"ply\nformat ascii 1.0\nelement vertex 99999999999999999999\n"
         b"property float x\nend_header\n"),
    ]
    for name, data in _glb_scenes():
        fixed.append((f"glb-{name}", "glb", data))
    for fmt, data in many_tiny_faces(tiny_faces).items():
        fixed.append(("many-tiny-faces", fmt, data))
    fixed += [("empty-file", fmt, b"") for fmt in ("ply", "stl", "obj", "off", "glb")]
    fixed += [("whitespace-file", "obj", b" \n\t\n" * 100), ("wrong-format", "stl",
                                                            valid_files()["ply-ascii"][1]),
              ("wrong-format", "glb", valid_files()["obj"][1]),
              ("wrong-format", "off", valid_files()["glb"][1])]
    i = 0
    while True:
        kind = i % 4
        i += 1
        if kind == 0 and fixed:
            yield fixed[(i // 4) % len(fixed)]
            continue
        name, (fmt, data) = files[int(rng.integers(len(files)))]
        if kind == 1:
            n = int(rng.integers(0, 4097))
            yield "random-bytes", fmt, rng.bytes(n)
        elif kind == 2:
            cut = int(rng.integers(1, len(data)))
            yield f"truncated-{name}", fmt, data[:cut]
        else:
            buf = bytearray(data)
            for _ in range(int(rng.integers(1, 9))):
                pos = int(rng.integers(len(buf)))
                buf[pos] ^= 1 << int(rng.integers(8))
            yield f"bitflip-{name}", fmt, bytes(buf)


# -- grasp and form families ------------------------------------------------------------------
def grasp_texts() -> list[tuple[str, str]]:
    """(family, text) of hostile grasp JSON for a valid mesh."""
    g = grasp()
    c = g["contacts"]
    far = grasp(scale=200.0)
    return [
        ("grasp-not-json", "{not json"), ("grasp-not-json", ""), ("grasp-not-json", "\x00\xff"),
        ("grasp-deep-nesting", "[" * 100_000 + "]" * 100_000),
        ("grasp-deep-nesting", '{"a":' * 50_000 + "1" + "}" * 50_000),
        ("grasp-wrong-shape", "{}"), ("grasp-wrong-shape", "[]"), ("grasp-wrong-shape", '"x"'),
        ("grasp-wrong-shape", "5"), ("grasp-wrong-shape", "null"),
        ("grasp-wrong-shape", json.dumps({"contacts": 5})),
        ("grasp-wrong-shape", json.dumps({"contacts": []})),
        ("grasp-wrong-shape", json.dumps({"contacts": [c[0]]})),
        ("grasp-wrong-shape", json.dumps({"contacts": [{"position": [0, 0]}] * 3})),
        ("grasp-wrong-shape", json.dumps({"contacts": [{"position": "0,0,0"}] * 3})),
        ("grasp-wrong-shape", json.dumps({"contacts": [{"position": [[0, 0, 0]]}] * 3})),
        ("grasp-wrong-shape", json.dumps({"contacts": [{"normal": [1, 0, 0]}] * 3})),
        ("grasp-wrong-shape", json.dumps({"contacts": [{"position": [True, 0, 0]}] * 3})),
        ("grasp-wrong-shape", json.dumps({"contacts": [dict(x, normal=[0, 0, 0]) for x in c]})),
        ("grasp-wrong-shape", json.dumps({"label": 5, "contacts": c})),
        ("grasp-wrong-shape", json.dumps({"label": "x" * 10_000, "contacts": c})),
        ("grasp-nan", json.dumps(g).replace(str(c[0]["position"][0]), "NaN", 1)),
        ("grasp-nan", json.dumps(g).replace(str(c[1]["position"][1]), "Infinity", 1)),
        ("grasp-nan", json.dumps(g).replace(str(c[1]["normal"][1]), "-Infinity", 1)),
        ("grasp-nan", json.dumps(g).replace(str(c[0]["position"][0]), "1e999", 1)),
        ("grasp-100-contacts", json.dumps(grasp(n=100))),
        ("grasp-17-contacts", json.dumps(grasp(n=17))),
        ("grasp-far-off", json.dumps(far)),
        ("grasp-far-off", json.dumps([g, far])),
        ("grasp-far-off", json.dumps(grasp(scale=1e30))),
        ("grasp-thousands", json.dumps([grasp(n=16)] * 2000)),
        ("grasp-hundreds", json.dumps([grasp(n=3)] * 1000)),
    ]


def adapt_forms() -> list[tuple[str, dict[str, str]]]:
    """(family, form fields) of bad /adapt options (with a valid mesh)."""
    return [(f"adapt-{k}", {k: v}) for k, v in [
        ("k", "0"), ("k", "21"), ("k", "abc"), ("k", "1e9"), ("epsilon", "nan"),
        ("epsilon", "inf"), ("epsilon", "2"), ("epsilon", "-1"), ("friction", "-1"),
        ("friction", "nan"), ("upright", "sideways"), ("demo_id", "0"), ("demo_id", "-5"),
        ("demo_id", "99999999"), ("demo_id", "9" * 40), ("seed", "-1"), ("wait", "maybe"),
        ("category", "c" * 1000), ("label", "l" * 1000), ("format", "exe"),
        ("format", "../../etc/passwd"),
    ]]


def demo_forms() -> list[tuple[str, dict[str, str]]]:
    """(family, form fields) of bad name/category/format fields for POST /demos."""
    return [(f"demos-{k}", {k: v}) for k, v in [
        ("name", ""), ("name", "n" * 201), ("category", ""), ("category", "c" * 101),
        ("format", "exe"), ("format", "stl; rm -rf /"),
    ]]


def cases(n: int, seed: int = 0, *, tiny_faces: int = 1_000_000) -> list[Case]:
    """``n`` cases spread over the three endpoints and every family (deterministic)."""
    rng = np.random.default_rng(seed)
    meshes = mesh_cases(rng, tiny_faces)
    _, ply = valid_files()["ply-ascii"]
    grasps_, adapts, demos = grasp_texts(), adapt_forms(), demo_forms()
    out: list[Case] = [
        Case("no-mesh-field", "/quality", "", None, {"grasp": OFF_SURFACE}),
        Case("no-mesh-field", "/demos", "", None,
             {"grasps": OFF_SURFACE, "name": "n", "category": "c"}),
    ]
    i = 0
    while len(out) < n:
        slot = i % 10
        i += 1
        if slot == 0:  # hostile grasp JSON on a valid mesh
            family, text = grasps_[(i // 10) % len(grasps_)]
            endpoint = "/quality" if (i // 10) % 2 else "/demos"
            form = ({"grasp": text} if endpoint == "/quality"
                    else {"grasps": text, "name": "n", "category": "c"})
            out.append(Case(family, endpoint, "ok.ply", ply, form))
        elif slot == 5:  # bad form fields on a valid mesh
            j = i // 10
            if j % 3 == 0:
                family, form = demos[j % len(demos)]
                form = {"grasps": OFF_SURFACE, "name": "n", "category": "c", **form}
                out.append(Case(family, "/demos", "ok.ply", ply, form))
            else:
                family, form = adapts[j % len(adapts)]
                out.append(Case(family, "/adapt", "ok.ply", ply,
                                {"category": "no-such-category", **form}))
        else:  # a hostile mesh
            family, fmt, data = next(meshes)
            endpoint = ("/demos", "/quality", "/adapt")[i % 3]
            form = {"/demos": {"grasps": OFF_SURFACE, "name": "n", "category": "c"},
                    "/quality": {"grasp": OFF_SURFACE},
                    "/adapt": {"category": "no-such-category"}}[endpoint]
            out.append(Case(family, endpoint, f"mesh.{fmt}", data, form))
    return out[:n]


def every_fixed_case(*, tiny_faces: int = 1_000_000) -> list[Case]:
    """Each hand-made case once (every mesh family on every endpoint, every grasp and form)."""
    rng = np.random.default_rng(0)
    meshes = mesh_cases(rng, tiny_faces)
    fixed = []
    seen = 0
    while True:  # the generator's first fixed entries, until they repeat
        item = next(meshes)
        if item[0] in ("random-bytes",) or item[0].startswith(("truncated-", "bitflip-")):
            continue
        if fixed and item[0] == fixed[0][0] and item[2] == fixed[0][2]:
            break
        fixed.append(item)
        seen += 1
    _, ply = valid_files()["ply-ascii"]
    forms = {"/demos": {"grasps": OFF_SURFACE, "name": "n", "category": "c"},
             "/quality": {"grasp": OFF_SURFACE}, "/adapt": {"category": "no-such-category"}}
    out = [Case(family, endpoint, f"mesh.{fmt}", data, forms[endpoint])
           for k, (family, fmt, data) in enumerate(fixed)
           for endpoint in ("/demos", "/quality", "/adapt")[k % 3:k % 3 + 2]]
    for family, text in grasp_texts():
        out.append(Case(family, "/quality", "ok.ply", ply, {"grasp": text}))
        out.append(Case(family, "/demos", "ok.ply", ply,
                        {"grasps": text, "name": "n", "category": "c"}))
    for family, form in demo_forms():
        out.append(Case(family, "/demos", "ok.ply", ply, {**forms["/demos"], **form}))
    for family, form in adapt_forms():
        out.append(Case(family, "/adapt", "ok.ply", ply, {**forms["/adapt"], **form}))
    return out
