"""Demo grasps given as gripper grasps: ``{"model", "pose", "width" | "joints"}`` -> contacts.

A demo grasp JSON (DESIGN.md section 4) may carry, instead of ``contacts``, a ``gripper`` object::

    {"label": "side", "gripper": {"model": "robotiq_2f85",
                                  "pose": [[...4 rows of 4...]], "width": 0.06}}

``pose`` maps the grasp frame (x closing, z approach, y = z x x, origin between the pads / at
the palm centre; metres) to the demo mesh's frame; ``width`` (parallel jaw, informative: the pads
close from the full stroke onto the material) or ``joints`` (hand, the seven
:data:`~graspcore.grippers.hand.JOINT_NAMES`, the closing starts from them). The contacts are
where the gripper touches when it executes that pose on the mesh
(:func:`~graspcore.grippers.solve.close_gripper` / :func:`~graspcore.grippers.hand_ik.close_hand`);
the demo's approach (the pose's z) is kept on the :class:`~graspcore.grasp.Grasp` so adaptation
prefers it on the new object.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspcore.errors import GraspSpecError
from graspcore.grasp import Grasp, check_text, parse_grasp, parse_grasps
from graspcore.grippers import GRIPPERS, JOINT_NAMES, ParallelJawGripper, get_gripper
from graspcore.grippers.frames import check_pose
from graspcore.grippers.result import GripperGrasp
from graspcore.mesh import Mesh
from graspcore.typed import FloatArray, readonly


@dataclass(frozen=True)
class GripperSpec:
    """A stored gripper grasp: the model, its pose on the demo mesh and its opening.

    Attributes
    ----------
    model : str
        A name of :data:`graspcore.grippers.GRIPPERS`.
    pose : (4, 4) float64
        Grasp frame -> demo mesh frame.
    width : float or None
        Parallel jaw opening (m), within the stroke.
    joints : (7,) float64 or None
        Hand joint angles (rad).
    """

    model: str
    pose: FloatArray
    width: float | None = None
    joints: FloatArray | None = None

    @property
    def approach(self) -> FloatArray:
        """The unit approach direction (the pose's z column)."""
        return readonly(np.array(self.pose[:3, 2]))

    def to_json(self) -> dict[str, Any]:
        return {"model": self.model, "pose": self.pose.tolist(), "width": self.width,
                "joints": None if self.joints is None else self.joints.tolist()}


def _numbers(value: Any, n: int, where: str) -> list[float]:
    if not isinstance(value, Sequence) or isinstance(value, str | bytes) or len(value) != n:
        raise GraspSpecError(f"{where} must be a list of {n} numbers")
    out = []
    for k, x in enumerate(value):
        if isinstance(x, bool) or not isinstance(x, int | float) or not np.isfinite(x):
            raise GraspSpecError(f"{where}[{k}] must be a finite number")
        out.append(float(x))
    return out


def parse_gripper_spec(obj: Any, *, where: str = "grasp.gripper") -> GripperSpec:
    """Validate a grasp JSON's ``gripper`` object (naming the field that is wrong)."""
    if not isinstance(obj, Mapping):
        raise GraspSpecError(f"{where} must be an object with model and pose")
    model = obj.get("model")
    if not isinstance(model, str):
        raise GraspSpecError(f"{where}.model must be a string")
    check_text(model, f"{where}.model")
    if model not in GRIPPERS:
        raise GraspSpecError(f"{where}.model {model[:40]!r} is not one of "
                             f"{', '.join(sorted(GRIPPERS))}", reason="unknown_gripper")
    rows = obj.get("pose")
    if not isinstance(rows, Sequence) or isinstance(rows, str | bytes) or len(rows) != 4:
        raise GraspSpecError(f"{where}.pose must be 4 rows of 4 numbers")
    try:
        pose = check_pose(np.array([_numbers(r, 4, f"{where}.pose[{i}]")
                                    for i, r in enumerate(rows)]))
    except GraspSpecError as exc:
        raise GraspSpecError(f"{where}.pose: {exc}") from None
    gripper = get_gripper(model)
    width = joints = None
    if isinstance(gripper, ParallelJawGripper):
        if obj.get("joints") is not None:
            raise GraspSpecError(f"{where}.joints: {model} is a parallel jaw (give width)")
        if obj.get("width") is not None:
            w = obj["width"]
            if isinstance(w, bool) or not isinstance(w, int | float):
                raise GraspSpecError(f"{where}.width must be a number (m)")
            try:
                width = gripper.check_width(w)
            except GraspSpecError as exc:
                raise GraspSpecError(f"{where}.width: {exc}") from None
    else:
        if obj.get("width") is not None:
            raise GraspSpecError(f"{where}.width: {model} is a hand (give joints)")
        if obj.get("joints") is None:
            raise GraspSpecError(f"{where}.joints is missing ({', '.join(JOINT_NAMES)})")
        joints = readonly(np.array(_numbers(obj["joints"], len(JOINT_NAMES),
                                            f"{where}.joints")))
    return GripperSpec(model, readonly(pose), width, joints)


def execute_spec(mesh: Mesh, spec: GripperSpec) -> GripperGrasp:
    """Close the gripper at ``spec.pose`` on ``mesh`` (always a result; ``failure`` says why)."""
    gripper = get_gripper(spec.model)
    if isinstance(gripper, ParallelJawGripper):
        from graspcore.grippers.solve import close_gripper

        return close_gripper(gripper, mesh, spec.pose)
    from graspcore.grippers.hand_ik import close_hand

    assert spec.joints is not None
    return close_hand(gripper, mesh, spec.pose, spec.joints)


def grasp_from_gripper(mesh: Mesh, spec: GripperSpec, label: str = ""
                       ) -> tuple[Grasp, GripperGrasp]:
    """The contact grasp a stored gripper grasp makes on ``mesh``, and the closing's result.

    Raises
    ------
    GraspSpecError
        ``reason="gripper_grasp_invalid"`` when the gripper cannot execute the pose on the mesh
        (it collides, a pad or finger meets nothing, ...), or makes fewer than two contacts.
    """
    closed = execute_spec(mesh, spec)
    if not closed.valid or len(closed.contacts) < 2:
        raise GraspSpecError(
            f"the {spec.model} grasp cannot be executed on this mesh: "
            f"{closed.failure or 'fewer than two contacts'} ({closed.detail})",
            reason="gripper_grasp_invalid")
    grasp = Grasp(readonly(np.array(closed.contacts)), readonly(np.array(closed.normals)),
                  label, spec.approach)
    return grasp, closed


def _gripper_item(g: Any) -> bool:
    return isinstance(g, Mapping) and g.get("gripper") is not None


def check_grasp(g: Any, *, where: str) -> None:
    """Validate one grasp JSON item: contacts (:func:`graspcore.grasp.parse_grasp`), or a
    ``gripper`` grasp (:func:`parse_gripper_spec`; its label checked alike, no contacts)."""
    if not _gripper_item(g):
        parse_grasp(g, where=where)
        return
    parse_grasp({"label": g.get("label", ""), "contacts": [{"position": [0, 0, 0]}] * 2},
                where=where)  # the label's checks, with placeholder contacts
    if g.get("contacts") is not None:
        raise GraspSpecError(f"{where}: give contacts or gripper, not both (the contacts of a "
                             "gripper grasp are where it closes on the mesh)")
    parse_gripper_spec(g["gripper"], where=f"{where}.gripper")


def check_grasps(obj: Any, *, where: str) -> None:
    """:func:`graspcore.grasp.parse_grasps` (one grasp or a list), where items may be gripper
    grasps."""
    if _gripper_item(obj):
        check_grasp(obj, where=where)
    elif isinstance(obj, list) and any(_gripper_item(g) for g in obj):
        for i, g in enumerate(obj):
            check_grasp(g, where=f"{where}[{i}]")
    else:
        parse_grasps(obj, where=where)


def grasps_on_mesh(obj: Any, mesh: Mesh, *, where: str = "grasps") -> list[Grasp]:
    """The grasps of a grasp JSON (one or a list) on ``mesh``: contact grasps checked on its
    surface, gripper grasps closed on it (:func:`grasp_from_gripper`); normals from the mesh."""
    check_grasps(obj, where=where)
    items = [obj] if isinstance(obj, Mapping) else list(obj)
    out = []
    for i, item in enumerate(items):
        at = where if isinstance(obj, Mapping) else f"{where}[{i}]"
        if _gripper_item(item):
            spec = parse_gripper_spec(item["gripper"], where=f"{at}.gripper")
            out.append(grasp_from_gripper(mesh, spec, item.get("label", "") or "")[0])
        else:
            g = parse_grasp(item, where=at)
            g.check_on_surface(mesh)
            out.append(g.with_mesh_normals(mesh))
    return out
