"""Grasp JSON validation: every refusal names the field (issue 14's input hygiene)."""

from __future__ import annotations

import json

import pytest

from graspcore.errors import GraspSpecError
from graspcore.grasp import check_text, parse_grasp, parse_grasps
from tests.reliability.attacks import LABELS, big_int_grasp


def test_huge_integer_coordinate_names_the_field() -> None:
    with pytest.raises(GraspSpecError, match=r"grasp\.contacts\[0\]\.position\[0\].*309 digits"):
        parse_grasp(json.loads(big_int_grasp(309)))
    big = {"contacts": [{"position": [0, 0, 0], "normal": [10**400, 0, 0]},
                        {"position": [1, 0, 0]}]}
    with pytest.raises(GraspSpecError, match=r"grasps\[0\]\.contacts\[0\]\.normal\[0\]"):
        parse_grasps([big])


def test_largest_finite_integer_is_still_a_number() -> None:
    g = parse_grasp({"contacts": [{"position": [10**300, 0, 0]}, {"position": [0, 0, 0]}]})
    assert g.positions[0, 0] == 1e300


def test_lone_surrogate_is_refused() -> None:
    g = {"label": LABELS["surrogate"], "contacts": [{"position": [0, 0, 0]},
                                                    {"position": [1, 0, 0]}]}
    with pytest.raises(GraspSpecError, match=r"grasps\[0\]\.label .*surrogate \(U\+D800\)"):
        parse_grasps([g])
    with pytest.raises(GraspSpecError, match="name holds a lone surrogate"):
        check_text("ok\udfff", "name")
    check_text("left\x00handle\n", "name")  # control characters are text: stored as given


@pytest.mark.parametrize("key", ["math-caret", "math-left", "markup"])
def test_math_text_and_markup_are_ordinary_labels(key: str) -> None:
    """They are text: accepted here, and shown literally by graspcore.viz."""
    g = parse_grasp({"label": LABELS[key], "contacts": [{"position": [0, 0, 0]},
                                                        {"position": [1, 0, 0]}]})
    assert g.label == LABELS[key]
