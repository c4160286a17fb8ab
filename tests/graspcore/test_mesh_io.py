"""Mesh intake: every MeshError reason from a crafted file, and round trips through each format."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import trimesh

from graspcore.errors import MeshError
from graspcore.mesh_io import ACCEPTED_FORMATS, export_mesh, load_mesh, mesh_from_arrays
from tests.conftest import shared_mesh


def _box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=[0.1, 0.06, 0.2])


def _reason(data: bytes, fmt: str, **kw) -> str:
    with pytest.raises(MeshError) as info:
        load_mesh(data, fmt, **kw)
    assert str(info.value), "a MeshError must say what is wrong"
    return info.value.reason


@pytest.mark.parametrize("fmt", ACCEPTED_FORMATS)
def test_round_trip_each_format(fmt: str) -> None:
    src = _box()
    m = load_mesh(export_mesh(src, fmt), fmt)
    assert m.n_vertices == 8 and m.n_faces == 12
    assert m.watertight
    assert m.volume == pytest.approx(src.volume, rel=1e-5)
    assert np.allclose(np.sort(m.vertices, axis=0), np.sort(src.vertices, axis=0), atol=1e-6)


def test_format_is_case_and_dot_insensitive() -> None:
    assert load_mesh(export_mesh(_box(), "stl"), ".STL").n_faces == 12


@pytest.mark.parametrize(
    ("data", "fmt", "reason"),
    [
        (b"solid x\nendsolid x\n", "dae", "unsupported_format"),
        (b"", "ply", "empty"),
        (b"   \n", "obj", "empty"),
        (b"\x00\x01garbage" * 10, "ply", "unparsable"),
        (b"OFF\n3 1 0\n0 0 0\n1 0 0\n", "off", "unparsable"),
    ],
)
def test_refusals(data: bytes, fmt: str, reason: str) -> None:
    assert _reason(data, fmt) == reason


def test_nan_coordinates() -> None:
    off = b"OFF\n3 1 0\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n"
    assert _reason(off, "off") == "non_finite"


def test_infinite_coordinates_in_arrays() -> None:
    v = np.array([[0, 0, 0], [np.inf, 0, 0], [0, 1, 0]], dtype=float)
    with pytest.raises(MeshError) as info:
        mesh_from_arrays(v, [[0, 1, 2]])
    assert info.value.reason == "non_finite"


def test_index_out_of_range() -> None:
    v = np.eye(3)
    for faces in ([[0, 1, 3]], [[0, -1, 2]]):
        with pytest.raises(MeshError) as info:
            mesh_from_arrays(v, faces)
        assert info.value.reason == "index_out_of_range"
        assert "outside 0..2" in str(info.value)


def test_index_out_of_range_in_obj_file() -> None:
    obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n"
    assert _reason(obj, "obj") in {"index_out_of_range", "unparsable"}


def test_zero_area() -> None:
    off = b"OFF\n3 1 0\n0 0 0\n1 0 0\n2 0 0\n3 0 1 2\n"  # collinear
    assert _reason(off, "off") == "zero_area"


def test_too_many_faces_from_arrays_and_from_header() -> None:
    assert _reason(export_mesh(_box(), "ply"), "ply", max_faces=11) == "too_many_faces"
    ply = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n" \
          b"property float z\nelement face 1000000000\nproperty list uchar int vertex_indices\n" \
          b"end_header\n"
    assert _reason(ply, "ply") == "too_many_faces"


def test_header_claims_more_vertices_than_allowed() -> None:
    ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\n" \
          b"property float x\nproperty float y\nproperty float z\nend_header\n"
    assert _reason(ply, "ply") == "too_many_vertices"


def test_truncated_binary_stl() -> None:
    data = export_mesh(_box(), "stl")
    assert _reason(data[:-20], "stl") == "unparsable"
    fake = b"\x00" * 80 + struct.pack("<I", 10**9)
    assert _reason(fake, "stl") == "unparsable"


def test_too_large() -> None:
    assert _reason(export_mesh(_box(), "stl"), "stl", max_bytes=100) == "too_large"


def test_cleaning_merges_and_drops() -> None:
    b = _box()
    # split every vertex per face (STL-style soup), add a degenerate and a duplicate face
    v = b.vertices[b.faces].reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    v = np.vstack([v, [[0, 0, 0]] * 3])
    f = np.vstack([f, [len(v) - 3, len(v) - 2, len(v) - 1], f[:1]])
    m = mesh_from_arrays(v, f)
    assert m.n_vertices == 8 and m.n_faces == 12 and m.watertight


def test_inverted_mesh_gets_outward_normals() -> None:
    b = _box()
    m = mesh_from_arrays(b.vertices, b.faces[:, ::-1])
    outward = np.einsum("ij,ij->i", m.face_normals, m.trimesh.triangles_center - m.center_of_mass)
    assert (outward > 0).all()


def test_obj_never_opens_material_files(tmp_path, monkeypatch) -> None:
    (tmp_path / "secret.mtl").write_text("newmtl x\n")
    monkeypatch.chdir(tmp_path)
    obj = b"mtllib secret.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n" \
          b"f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    opened = []
    real_open = open

    def spy(path, *a, **k):
        opened.append(str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr("builtins.open", spy)
    m = load_mesh(obj, "obj")
    assert m.n_faces == 4
    assert not [p for p in opened if "secret" in p]


@pytest.mark.realmesh
def test_real_mesh_loads() -> None:
    p = shared_mesh("mug/ycb_025_mug.ply")
    m = load_mesh(p.read_bytes(), "ply")
    assert m.watertight and 8000 < m.n_vertices < 8300
    assert 0.05 < m.rho < 0.1



def test_an_unparsable_file_says_what_is_wrong_and_what_to_do() -> None:
    from pathlib import Path

    ball = (Path(__file__).resolve().parents[2] / "examples" / "ball.ply").read_bytes()
    no_y = (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nelement face 1\n"
            b"property list uchar int vertex_indices\nend_header\n0\n1\n2\n3 0 1 2\n")
    for data, why in ((ball[:300], "PLY is unexpected length"),
                      (no_y, "no element or property 'y'")):
        with pytest.raises(MeshError) as err:
            load_mesh(data, "ply")
        assert err.value.reason == "unparsable"
        message = str(err.value)
        assert message.startswith(f"cannot parse ply data ({why}") and "truncated" in message
        assert "\n" not in message
