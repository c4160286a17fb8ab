"""bench/parts: the independent part labels of real meshes (hand-set planes and cylinders)."""

import numpy as np
import pytest

from bench.parts import label_points, labels_for, part_grasps, rules
from graspcore.mesh_io import load_mesh
from tests.conftest import shared_mesh

KNOWN = {"part", "z_min", "z_max", "r_min", "r_max", "toward"}


def test_every_rules_entry_is_well_formed() -> None:
    entries = rules()
    assert len(entries) >= 8
    for key, e in entries.items():
        assert "/" in key and not key.endswith(".ply"), key
        assert len(e["axis"]) == 2 and e["default"] and e["note"], key
        for r in e["rules"]:
            assert set(r) <= KNOWN and "part" in r and len(r) > 1, (key, r)


def test_first_matching_rule_wins_and_the_rest_is_the_default() -> None:
    entry = {"axis": [0.0, 0.0], "default": "body",
             "rules": [{"part": "handle", "r_min": 0.05, "toward": [1.0, 0.0]},
                       {"part": "cap", "z_min": 0.1}]}
    pts = np.array([[0.06, 0.0, 0.05],    # beyond the cylinder on the +x side: handle
                    [-0.06, 0.0, 0.05],   # beyond it on the other side: body
                    [0.03, 0.0, 0.12],    # above the plane: cap
                    [0.07, 0.0, 0.12],    # both: the first rule (handle)
                    [0.0, 0.03, 0.05]])   # inside: body
    part, names = label_points(entry, pts)
    assert names == ("body", "handle", "cap")
    assert [names[k] for k in part] == ["handle", "body", "cap", "handle", "body"]


@pytest.mark.realmesh
@pytest.mark.parametrize(("key", "part", "share"), [
    ("mug/ycb_025_mug", "handle", (0.02, 0.15)),
    ("bottle/ycb_006_mustard_bottle", "cap", (0.05, 0.3)),
])
def test_a_real_mesh_gets_a_plausible_part(key, part, share) -> None:
    m = load_mesh(shared_mesh(f"{key}.ply").read_bytes(), "ply")
    lab = labels_for(key, m.vertices)
    assert lab is not None
    k = lab.part_names.index(part)
    frac = float((lab.vertex_part == k).mean())
    assert share[0] < frac < share[1]
    if part == "handle":  # the handle is on the +x side, away from the body axis
        assert (m.vertices[lab.vertex_part == k, 0] > m.vertices[:, 0].mean()).all()
    else:  # the cap is the top of the bottle
        assert m.vertices[lab.vertex_part == k, 2].min() > np.percentile(m.vertices[:, 2], 70)
    grasps = {g.label: g for g in part_grasps(m, lab, tries=100)}
    g = grasps[f"part:{part}"]
    assert [lab.part_names[i] for i in label_points(rules()[key], g.positions)[0]] == [part] * 3
