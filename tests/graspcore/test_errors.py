"""One error type (GraspError with a reason) and one parameter convention (graspcore.params)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from graspcore.correspondence import CorrespondenceParams
from graspcore.descriptor import ShapeDescriptor, compute_descriptor
from graspcore.errors import GraspError, GraspSpecError, GraspTypeError
from graspcore.features import FeatureParams
from graspcore.mesh_io import mesh_from_arrays
from graspcore.pipeline import AdaptParams
from graspcore.retrieval import DemoIndex
from graspcore.upright import UPRIGHT_MODES, stand_upright


@pytest.mark.parametrize("cls", [AdaptParams, CorrespondenceParams, FeatureParams])
def test_from_options_refuses_unknown_keys(cls) -> None:
    with pytest.raises(GraspSpecError, match="bogus") as info:
        cls.from_options({"bogus": 1})
    assert info.value.reason == "unknown_option"
    assert cls.from_options({}) == cls()


def test_from_options_builds_the_same_params() -> None:
    opts = {"k": 3, "epsilon": 0.02, "upright": "pca", "label": "rim", "seed": 4}
    assert AdaptParams.from_options(opts) == AdaptParams(**opts)


@pytest.mark.parametrize(("cls", "field", "value"), [
    (AdaptParams, "k", 0), (AdaptParams, "upright", "sideways"), (AdaptParams, "snap_radius", 2.0),
    (CorrespondenceParams, "sigma_s", -1.0), (CorrespondenceParams, "top_k", 0),
    (FeatureParams, "area_samples", 3),
])
def test_params_are_valid_by_construction(cls, field, value) -> None:
    for build in (lambda: cls(**{field: value}), lambda: replace(cls(), **{field: value}),
                  lambda: cls.from_options({field: value})):
        with pytest.raises(GraspSpecError, match=field) as info:
            build()
        assert info.value.reason == "invalid_parameter"


def test_descriptor_and_index_errors_carry_reasons() -> None:
    with pytest.raises(GraspTypeError) as wrong:
        compute_descriptor("not a mesh")  # type: ignore[arg-type]
    assert isinstance(wrong.value, TypeError) and wrong.value.reason == "wrong_type"
    with pytest.raises(GraspError) as short:
        ShapeDescriptor.from_vector(np.zeros(3))
    assert short.value.reason == "invalid_descriptor"
    index = DemoIndex(dim=4)
    index.add(1, np.ones(4))
    with pytest.raises(GraspError) as dup:
        index.add(1, np.ones(4))
    assert dup.value.reason == "duplicate_id"
    with pytest.raises(GraspSpecError) as bad_k:
        index.query(np.ones(4), k=0)
    assert bad_k.value.reason == "invalid_parameter"


def test_stand_upright_modes() -> None:
    box = trimesh.creation.box(extents=[0.1, 0.05, 0.2])
    mesh = mesh_from_arrays(box.vertices, box.faces)
    same, t = stand_upright(mesh, "as_is")
    assert same is mesh and np.array_equal(t, np.eye(4)) and not t.flags.writeable
    assert set(UPRIGHT_MODES) == {"as_is", "pca", "auto"}
    with pytest.raises(GraspSpecError, match="upright") as info:
        stand_upright(mesh, "sideways")
    assert info.value.reason == "invalid_parameter"
