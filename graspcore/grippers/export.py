"""Export formats of a solved gripper configuration: grasp JSON, stacked poses, graspnetAPI row.

Everything takes the configuration as :meth:`GripperGrasp.to_json` / the pipeline's
:func:`graspcore.pipeline.gripper_json` describe it (plain JSON, what the service stores), so a
stored result exports without re-solving.

Frames. Our grasp frame (DESIGN.md section 3): x the closing axis, z the approach (palm into the
object), y = z x x, origin midway between the pads (parallel jaw) or at the palm centre (hand).
graspnetAPI's gripper frame has its x along the approach and its y along the closing axis
(z = x x y), origin between the fingers, so its rotation's columns are ours reordered:
``R_graspnet = [z, x, y]`` of our pose (a proper rotation: a cyclic permutation).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from graspcore.errors import GraspSpecError
from graspcore.grippers import get_gripper
from graspcore.grippers.parallel_jaw import ParallelJawGripper
from graspcore.typed import FloatArray

GRASPNET_FIELDS = ("score", "width", "height", "depth", "rotation", "translation")
"""Members of :func:`graspnet_row` (graspnetAPI ``Grasp``'s array order, without object id)."""


def stacked_poses(pose: Any, pre_grasp: Any) -> FloatArray:
    """``(2, 4, 4)`` float64: the grasp pose then the pre-grasp pose (the ``.npy`` export).

    Raises
    ------
    GraspSpecError
        When either is not a finite (4, 4) matrix (an invalid configuration has NaN poses).
    """
    out = np.stack([np.asarray(pose, dtype=np.float64), np.asarray(pre_grasp, dtype=np.float64)])
    if out.shape != (2, 4, 4) or not np.isfinite(out).all():
        raise GraspSpecError("the gripper configuration has no finite pose",
                             reason="no_gripper_pose")
    return out


def graspnet_row(pose: Any, width: float, score: float, gripper: ParallelJawGripper
                 ) -> dict[str, Any]:
    """A graspnetAPI-style row for a parallel-jaw configuration.

    Parameters
    ----------
    pose : (4, 4) float
        Our grasp frame -> the target frame.
    width : float
        Opening between the pads at the grasp (m).
    score : float
        Reported as the row's score (the soft-finger epsilon_L1 of the closed pads).
    gripper : ParallelJawGripper
        For ``height`` (the pad's extent across the closing plane, graspnet's z) and ``depth``
        (how far the fingertips reach past the origin along the approach).

    Returns
    -------
    dict
        ``score``, ``width``, ``height``, ``depth`` (m), ``rotation`` (3x3, rows),
        ``translation`` (3,), and ``array``: the 16 numbers in graspnetAPI's order
        ``[score, width, height, depth, *rotation.ravel(), *translation]``.
    """
    p = np.asarray(pose, dtype=np.float64)
    rot = p[:3, [2, 0, 1]]
    row = {"score": float(score), "width": float(width), "height": float(gripper.pad_width),
           "depth": float(gripper.tip), "rotation": rot.tolist(),
           "translation": p[:3, 3].tolist()}
    row["array"] = [row["score"], row["width"], row["height"], row["depth"],
                    *rot.ravel().tolist(), *p[:3, 3].tolist()]
    return row


FRAME_DOC = ("poses map grasp-frame coordinates (x closing axis, z approach from the palm into "
             "the object, y = z x x, origin midway between the pads or at the palm centre; "
             "metres) to the frame of the mesh as uploaded; object_frame repeats them in the "
             "frame the pipeline adapted in (the upload after upright_transform)")


def grasp_document(result: Any) -> dict[str, Any] | None:
    """The ``grasp.json`` export of a stored adaptation result (``AdaptationResult.to_json()``).

    The configuration in the *upload's* frame (the mesh as the caller sent it), its object-frame
    poses under ``object_frame``, and for a parallel jaw a :func:`graspnet_row` (``graspnet``;
    None for a hand). None when the result has no valid gripper configuration.
    """
    g = result.get("gripper") if isinstance(result, dict) else None
    if not g or not g.get("valid"):
        return None
    up = g["upload"]
    model = get_gripper(g["model"])
    doc: dict[str, Any] = {
        "model": g["model"], "kind": g["kind"], "frame": "upload", "frame_convention": FRAME_DOC,
        "pose": up["pose"], "pre_grasp": up["pre_grasp"], "approach": up["approach"],
        "width": g["width"], "pre_grasp_width": g["pre_grasp_width"], "joints": g["joints"],
        "epsilon": g["epsilon"], "contact_model": g["contact_model"],
        "contacts": up["contacts"], "normals": up["normals"],
        "object_frame": {"pose": g["pose"], "pre_grasp": g["pre_grasp"],
                         "approach": g["approach"],
                         "upright_transform": result.get("upright_transform")},
        "graspnet": None,
    }
    if isinstance(model, ParallelJawGripper) and g["width"] is not None:
        doc["graspnet"] = graspnet_row(up["pose"], g["width"], g["epsilon"], model)
    return doc
