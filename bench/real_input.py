"""What a robot actually sees: any pose, and partial depth views (issue 18).

Side by side in one run, on the generated suite of ``bench/adaptation.py`` (per category,
instance 0 is the demo, instances 1..3 are new objects, each demo grasp one case) and, with
``--real``, the real meshes of ``../shared/meshes`` (ordered pairs within a category, height-band
grasps, scored by heights only):

(a) **upright**: the new mesh as it is (today's numbers).
(b) **rotated**: the same new mesh under a random SO(3) rotation (seeded per case), adapted
    with the pipeline's ``upright="auto"`` (:func:`graspcore.upright.auto_upright`: aligned
    to the best candidate demo, the grasp returned in the rotated upload's frame), with
    ``pca`` (the pipeline's ``align_upright``) and with ``as_is``. Also the alignment itself:
    the angle between the true up axis and the up axis after alignment. ``auto`` consults the
    next candidates when its first alignment is ambiguous (:func:`graspcore.upright.
    consensus_upright`); ``auto_first`` is the previous ``auto`` (first candidate only),
    side by side. ``--consulted-only`` / ``--not-consulted-only`` split the cases by whether
    ``auto`` consults (where it does not, it is ``auto_first`` exactly).
(c) **one view**: depth images rendered by ray casting (:func:`graspcore.pointcloud.render_depth`)
    from 8 viewpoints around the new object (camera 0.5 m from its centroid, 30 degrees above
    the horizontal, 640 x 480, 60 degrees field of view, Gaussian depth noise 1 mm), each sent
    through the 16-bit PNG path, back-projected with the known camera pose, reconstructed by
    screened Poisson, and adapted with the reconstruction's observed mask
    (:class:`graspcore.pipeline.Observed`: contacts only on observed surface; the camera pose
    puts the cloud in the upright world frame).
(d) **two views**: opposite viewpoints (azimuth k and k + 180 degrees) fused.
    ``--poisson-depth 7,6`` runs (c)/(d) at each depth side by side (rows ``_d6``); rows give
    CPU seconds beside wall seconds (the machine is shared).

Scored like ``bench/adaptation.py`` (epsilon > 0.01, every contact on its demo contact's part,
heights within 0.15) in the upright new mesh's frame. For (c)/(d) contacts are scored on the
true surface: their part is the part of the true surface nearest to them, and the table gives
the largest contact distance to the true surface and to the nearest observed point, the share
of contacts on surface no point supports, and the reconstruction's quality (observed vertices'
distance to the true surface, observed area share). "contact error" is the mean distance of a
case's contacts to the (a) result's contacts, in units of sqrt(area) (cases where both exist).

    python bench/real_input.py                       # full run (slow: 8 views x every case)
    python bench/real_input.py --quick               # 4 categories, 1 new object, 2 views
    python bench/real_input.py --categories mug,glass --views 2

Writes ``bench/out/real_input.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from bench.adaptation import (  # noqa: E402
    MESHES,
    Case,
    Demo,
    build_cases,
    generated_demos,
    real_demos,
    score,
)
from graspcore import pointcloud as pc  # noqa: E402
from graspcore.alignment import THOROUGH, AlignParams, align  # noqa: E402
from graspcore.errors import GraspError  # noqa: E402
from graspcore.mesh import Mesh  # noqa: E402
from graspcore.pipeline import AdaptParams, Candidate, Observed, adapt  # noqa: E402
from graspcore.upright import consensus_upright  # noqa: E402

Z = np.array([0.0, 0.0, 1.0])


def _h(rot: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rot
    return t


def _up_error(rot_to_upright: np.ndarray) -> float:
    """Degrees between +z and where the pipeline's frame puts the true +z."""
    up = rot_to_upright @ Z
    return float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))


PASS_PARTS = True
"""Demos carry their part labels into the pipeline (``Candidate.vertex_parts``: each contact's
demonstrated region is its part), as in ``bench/adaptation.py``; ``--no-demo-parts`` leaves
them out (regions fall back to geodesic patches)."""


def _candidates(case: Case, k: int) -> list[Candidate]:
    return [Candidate(d.demo_id, d.mesh, d.grasps, features=d.features,
                      vertex_parts=d.parts if PASS_PARTS else None,
                      part_names=d.part_names if PASS_PARTS else ())
            for d in [case.demo] + case.fallbacks[: k - 1]]


def _mapped(result: Any, to_upright: np.ndarray, on_true_surface: bool) -> Any:
    """``result`` with its grasp moved into the upright new mesh's frame (4x4 ``to_upright``);
    with ``on_true_surface`` the vertex indices (of another mesh) are dropped for scoring."""
    g = result.grasp
    if g is None:
        return result
    r, t = to_upright[:3, :3], to_upright[:3, 3]
    g = replace(g, positions=g.positions @ r.T + t, normals=g.normals @ r.T)
    if on_true_surface:
        g = replace(g, vertices=np.full(len(g.vertices), -1),
                    initial_vertices=np.full(len(g.initial_vertices), -1))
    return replace(result, grasp=g)


def _contact_error(row: dict[str, Any], base: dict[str, Any], new: Mesh) -> float | None:
    a, b = row.get("_positions"), base.get("_positions")
    if a is None or b is None or len(a) != len(b):
        return None
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1).mean() / new.scale)


def _finish(case: Case, result: Any, demos: dict[str, Demo], seconds: float) -> dict[str, Any]:
    row = score(case, result, demos)
    row["seconds"] = seconds
    if result.grasp is not None:
        row["_positions"] = np.asarray(result.grasp.positions).tolist()
    return row


# -- (a), (b) -------------------------------------------------------------------------------------
POSE_MODES = ("upright", "auto", "auto_thorough", "auto_first", "pca", "as_is",
              "auto_on_upright", "auto_on_upright_thorough")
"""(a) and (b)'s rows; ``auto_first`` is ``auto`` aligned to the first candidate only (the
previous ``auto``, ``align_consult=0``), side by side with today's; ``auto_on_upright`` is
``upright="auto"`` on the *unrotated* new mesh (against ``upright``, which is ``as_is`` on it:
the issue makes ``auto`` the default once it never loses to ``as_is`` on upright input). The
``_thorough`` rows are the same with the previous, slower alignment
(:data:`graspcore.alignment.THOROUGH`), side by side. The ``auto_on_upright`` rows and
``auto_thorough`` are not in the default ``--pose-modes``."""
DEFAULT_POSE_MODES = ("upright", "auto", "auto_first", "pca", "as_is")


def run_pose(case: Case, i: int, params: AdaptParams, demos: dict[str, Demo], k: int,
             new_features: Any, modes: tuple[str, ...] = POSE_MODES
             ) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    cands = _candidates(case, k)
    refs = [c.mesh for c in cands]
    t = time.perf_counter()
    res = adapt(case.new.mesh, cands, params, new_features=new_features)
    out["upright"] = _finish(case, res, demos, time.perf_counter() - t)
    # would upright="auto" tilt an already upright mesh? (it must not, to become the default;
    # a yaw about +z does not matter: the correspondence is invariant to it)
    ap = AlignParams(seed=params.seed)
    if "auto" in modes and "auto_on_upright" not in modes:  # else that row's up_error
        out["upright"]["auto_turn_deg"] = consensus_upright(case.new.mesh, refs, ap)[2].tilt_deg
    if "auto_first" in modes:
        out["upright"]["auto_first_turn_deg"] = align(case.new.mesh, refs[0], ap).tilt_deg
    thorough = replace(params, upright="auto",
                       alignment=AlignParams(seed=params.seed, **THOROUGH))
    for mode, p in (("auto_on_upright", replace(params, upright="auto")),
                    ("auto_on_upright_thorough", thorough)):
        if mode not in modes:
            continue
        t = time.perf_counter()
        res = adapt(case.new.mesh, cands, p)
        al = res.alignment
        assert al is not None
        row = _finish(case, res, demos, time.perf_counter() - t)
        row.update(up_error=_up_error(al.rotation), align_confidence=al.confidence,
                   align_consulted=al.consulted, align_seconds=al.seconds)
        out[mode] = row
    r0 = Rotation.random(random_state=np.random.default_rng([18, i])).as_matrix()
    rotated = case.new.mesh.transformed(_h(r0))
    back = _h(r0.T)  # rotated frame -> upright frame
    # auto: the pipeline's upright="auto" (aligned to the best candidate, the others consulted
    # when ambiguous; grasp in the rotated upload's frame), mapped back to the upright frame
    for mode, p in (("auto", replace(params, upright="auto")),
                    ("auto_thorough", thorough),
                    ("auto_first", replace(params, upright="auto", align_consult=0.0))):
        if mode not in modes:
            continue
        t = time.perf_counter()
        res = adapt(rotated, cands, p)
        al = res.alignment
        assert al is not None
        row = _finish(case, _mapped(res, back, False), demos, time.perf_counter() - t)
        row.update(up_error=_up_error(al.rotation @ r0), align_seconds=al.seconds,
                   align_confidence=al.confidence, symmetric=al.symmetric,
                   align_reference=al.reference, align_consulted=al.consulted)
        out[mode] = row
    if "pca" in modes:
        t = time.perf_counter()
        res = adapt(rotated, cands, replace(params, upright="pca"))
        row = _finish(case, _mapped(res, back, False), demos, time.perf_counter() - t)
        row["up_error"] = _up_error(np.asarray(res.upright_transform)[:3, :3] @ r0)
        out["pca"] = row
    if "as_is" in modes:
        t = time.perf_counter()
        res = adapt(rotated, cands, params)
        row = _finish(case, _mapped(res, back, False), demos, time.perf_counter() - t)
        row["up_error"] = _up_error(r0)
        out["as_is"] = row
    return out


def consults(case: Case, i: int, params: AdaptParams) -> bool:
    """Would ``auto`` consult other candidates on this case (rotated or upright input)?"""
    ap = AlignParams(seed=params.seed)
    r0 = Rotation.random(random_state=np.random.default_rng([18, i])).as_matrix()
    rotated = case.new.mesh.transformed(_h(r0))
    return any(align(m, case.demo.mesh, ap).confidence < params.align_consult
               for m in (rotated, case.new.mesh))


# -- (c), (d) -------------------------------------------------------------------------------------
def _view_cloud(mesh: Mesh, pose: np.ndarray, seed: int) -> pc.PointCloud:
    depth = pc.render_depth(mesh, pc.BENCH_CAMERA, pose, noise=0.001, seed=seed)
    png = pc.encode_depth_png(depth)  # through the upload path: 16-bit millimetres
    return pc.cloud_from_depth(pc.read_depth(png, "png"), pc.BENCH_CAMERA, pose)


COMPLETIONS = ("none", "rev", "rev_shape", "rev_z")
"""(c)/(d) completion: ``none`` (the views' cloud), ``rev`` (completed by revolution,
:func:`graspcore.pointcloud.complete_by_revolution`; the completed points count as support,
so contacts may lie on the revolved surface), ``rev_shape`` (completed for the reconstruction's
shape only: support, and so the contacts, stay on the views' points), ``rev_z`` (``rev``
about world +z without the axis check, ``check_axis=False``: the previous ``rev``)."""


def view_mode(base: str, depth: int, depths: list[int], completion: str = "none") -> str:
    """Row name of a view mode at a Poisson depth (the first depth keeps the plain name) and
    completion (``none`` keeps the plain name)."""
    name = base if depth == depths[0] else f"{base}_d{depth}"
    return name if completion == "none" else f"{name}_{completion}"


def run_views(case: Case, i: int, params: AdaptParams, demos: dict[str, Demo], k: int,
              n_views: int, depths: list[int], completions: tuple[str, ...] = ("none",)
              ) -> dict[str, list[dict[str, Any]]]:
    new = case.new.mesh
    poses = pc.ring_poses(new.area_centroid, distance=0.5, n=8, elevation_deg=30.0)
    which = np.linspace(0, 8, n_views, endpoint=False).astype(int)
    cands = _candidates(case, k)
    out: dict[str, list[dict[str, Any]]] = {}
    for v, depth, comp, (base, views) in ((w, d, x, m) for w in which for d in depths
                                           for x in completions for m in (
            ("one_view", [w]), ("two_views", [w, (w + 4) % 8]))):
        mode = view_mode(base, depth, depths, comp)
        clouds = [_view_cloud(new, poses[j], seed=1000 * i + int(j)) for j in views]
        t, c = time.perf_counter(), time.process_time()
        fit = None
        try:
            cloud = pc.estimate_normals(pc.fuse(clouds))
            shaped, support = cloud, cloud
            if comp != "none":
                shaped, fit = pc.complete_by_revolution(cloud, check_axis=comp != "rev_z")
                support = cloud if comp == "rev_shape" else shaped
            rec = pc.reconstruct(shaped, depth=depth, observed=support)
            res = adapt(rec.mesh, cands, params,
                        observed=Observed.from_reconstruction(rec, support.points))
        except GraspError as exc:
            print(f"    {mode} view {int(v)}: {exc}")
            out.setdefault(mode, []).append({"success": False, "error": str(exc),
                                             "view": int(v)})
            continue
        seconds = time.perf_counter() - t
        row = _finish(case, _mapped(res, np.eye(4), True), demos, seconds)
        row["cpu_seconds"] = time.process_time() - c
        row["vertices"] = rec.mesh.n_vertices
        # from a cloud the pipeline's own verdict counts too: a grasp it refused (a contact
        # on unobserved surface, unobserved_contact) is no success even if it scores well
        row["success"] = bool(row["success"] and res.success)
        true_d = new.closest_points(rec.mesh.vertices).distance
        obs = ~np.asarray(rec.vertex_unobserved)
        if fit is not None:
            row.update(rev_residual_mm=1000 * fit.residual, rev_added=fit.added,
                       rev_axis_fitted=fit.fitted, rev_tilt_deg=fit.tilt_deg)
        row.update(view=int(v), points=len(cloud), observed_share=rec.observed_share,
                   recon_error_mm=1000 * float(true_d[obs].mean()) if obs.any() else None,
                   recon_seconds=rec.seconds)
        if res.grasp is not None:
            p = np.asarray(res.grasp.positions)
            d_obs = pc.distance_to_observed(cloud, p)
            row.update(contact_true_mm=1000 * float(new.closest_points(p).distance.max()),
                       contact_observed_mm=1000 * float(d_obs.max()),
                       contacts_unobserved=float((d_obs > rec.support).mean()))
        out.setdefault(mode, []).append(row)
    return out


# -- summary --------------------------------------------------------------------------------------
def _mean(rows: list[dict[str, Any]], key: str) -> float:
    xs = [r[key] for r in rows if r.get(key) is not None]
    return float(np.mean(xs)) if xs else float("nan")


def _max(rows: list[dict[str, Any]], key: str) -> float:
    xs = [r[key] for r in rows if r.get(key) is not None]
    return float(np.max(xs)) if xs else float("nan")


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    secs = [r["seconds"] for r in rows if "seconds" in r]
    cpu = [r["cpu_seconds"] for r in rows if "cpu_seconds" in r]
    return {
        "cases": len(rows),
        "success": _mean(rows, "success"),
        "part_accuracy": _mean(rows, "part_accuracy"),
        "contact_error": _mean(rows, "contact_error"),
        "up_error_deg_mean": _mean(rows, "up_error"),
        "up_error_deg_max": _max(rows, "up_error"),
        "auto_tilts_upright": _mean([{"x": r["auto_turn_deg"] > 5} for r in rows
                                     if "auto_turn_deg" in r], "x"),
        "auto_first_tilts_upright": _mean([{"x": r["auto_first_turn_deg"] > 5} for r in rows
                                           if "auto_first_turn_deg" in r], "x"),
        "consulted": _mean([{"x": r["align_consulted"] > 1} for r in rows
                            if "align_consulted" in r], "x"),
        "align_seconds_mean": _mean(rows, "align_seconds"),
        "loses_to_as_is": int(sum(bool(r.get("loses_to_as_is")) for r in rows)),
        "wins_over_as_is": int(sum(bool(r.get("wins_over_as_is")) for r in rows)),
        "contact_true_mm_max": _max(rows, "contact_true_mm"),
        "contact_observed_mm_max": _max(rows, "contact_observed_mm"),
        "contacts_unobserved": _mean(rows, "contacts_unobserved"),
        "recon_error_mm": _mean(rows, "recon_error_mm"),
        "observed_share": _mean(rows, "observed_share"),
        "seconds_p50": float(np.percentile(secs, 50)) if secs else float("nan"),
        "seconds_p95": float(np.percentile(secs, 95)) if secs else float("nan"),
        "cpu_seconds_p50": float(np.percentile(cpu, 50)) if cpu else float("nan"),
        "vertices": _mean(rows, "vertices"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="4 categories, 1 new object each, 2 viewpoints")
    ap.add_argument("--categories", default="", help="comma-separated subset")
    ap.add_argument("--views", type=int, default=8, help="viewpoints per case for (c)/(d)")
    ap.add_argument("--no-views", action="store_true", help="skip (c)/(d)")
    ap.add_argument("--only-views", action="store_true", help="skip (a)/(b) (only (c)/(d))")
    ap.add_argument("--consulted-only", action="store_true",
                    help="(a)/(b) only on the cases where auto consults other candidates (the "
                         "first alignment's confidence on the rotated or the upright mesh is "
                         "below align_consult); elsewhere auto runs exactly as auto_first")
    ap.add_argument("--not-consulted-only", action="store_true",
                    help="the complement of --consulted-only (there auto is auto_first)")
    ap.add_argument("--pose-modes", default=",".join(DEFAULT_POSE_MODES),
                    help="rows of (a)/(b) to run (upright always runs)")
    ap.add_argument("--real", action="store_true", help="add the real meshes of --meshes")
    ap.add_argument("--only-real", action="store_true", help="the real meshes only")
    ap.add_argument("--meshes", type=Path, default=MESHES)
    ap.add_argument("--k", type=int, default=3)
    ap.add_argument("--poisson-depth", default="7",
                    help="Poisson octree depth of (c)/(d); a comma list runs each side by side "
                         "(rows of later depths are suffixed _d<depth>)")
    ap.add_argument("--max-cases", type=int, default=0, help="cap the cases (0 = all)")
    ap.add_argument("--shard", default="0/1",
                    help="i/n: every n-th case from the i-th (i/n and the others, run one "
                    "after the other, cover the suite; seeds are per case index)")
    ap.add_argument("--complete", default="none",
                    help="comma list of (c)/(d) completions side by side: none, rev "
                         "(completed by revolution, the completion counts as support), "
                         "rev_shape (completion shapes the surface only), rev_z (rev about +z "
                         "without the axis check)")
    ap.add_argument("--no-demo-parts", action="store_true",
                    help="do not pass the demos' part labels to the pipeline (regions are "
                         "geodesic patches then)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "real_input.json")
    args = ap.parse_args(argv)
    global PASS_PARTS
    PASS_PARTS = not args.no_demo_parts
    from graspcore.features import compute_features

    info = machine_info()
    print(f"machine: {info['cpu']} x{info['cores']}, {info['platform']}, "
          f"load {tuple(round(x, 2) for x in info['loadavg'])}")
    base = AdaptParams()
    quick_cats = "mug,glass,bottle,coffee_pot"
    cats = set((args.categories or (quick_cats if args.quick else "")).split(",")) - {""}
    gen = {} if args.only_real else generated_demos(6)
    if cats:
        gen = {c: d for c, d in gen.items() if c in cats}
    real = real_demos(args.meshes) if args.real or args.only_real else {}
    cases = build_cases(gen, real, quick=args.quick)
    if args.max_cases:
        cases = cases[: args.max_cases]
    shard, n_shards = (int(x) for x in args.shard.split("/"))
    index = list(range(len(cases)))[shard::n_shards]  # each shard spans the categories
    cases = [cases[i] for i in index]
    n_views = 2 if args.quick and args.views == 8 else args.views
    demos = {d.demo_id: d for ds in (*gen.values(), *real.values()) for d in ds}
    new_features: dict[str, Any] = {}
    for d in demos.values():
        new_features[d.demo_id] = compute_features(d.mesh, base.new_samples, seed=base.seed)
        if d.grasps:
            contacts = np.concatenate([g.positions for g in d.grasps])
            d.features = compute_features(d.mesh, base.demo_samples, seed=base.seed,
                                          include_vertices=np.unique(
                                              d.mesh.nearest_vertices(contacts)))
    print(f"suite: {len(cases)} cases over {len({c.category for c in cases})} categories; "
          f"{n_views} viewpoints per case for (c)/(d)")
    depths = [int(x) for x in str(args.poisson_depth).split(",")]
    pose_modes = tuple(m for m in args.pose_modes.split(",") if m in POSE_MODES)
    completions = tuple(x for x in args.complete.split(",") if x in COMPLETIONS)
    modes = ["upright", *(m for m in POSE_MODES[1:] if m in pose_modes)] + [
        view_mode(b, d, depths, x) for d in depths for x in completions
        for b in ("one_view", "two_views")]
    rows: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    t_all = time.perf_counter()
    for j, case in enumerate(cases):
        i = index[j]  # the case's index in the whole suite: its seeds
        p = replace(base, label=case.label, k=args.k)
        if args.consulted_only or args.not_consulted_only:
            asks = consults(case, i, p)
            if asks != bool(args.consulted_only):
                print(f"  [{j + 1}/{len(cases)}] {case.new.demo_id} {case.label}: "
                      f"{'' if asks else 'not '}consulted, skipped")
                continue
        pose_rows = ({} if args.only_views else
                     run_pose(case, i, p, demos, args.k, new_features[case.new.demo_id],
                              pose_modes))
        view_rows = ({} if args.no_views else
                     run_views(case, i, p, demos, args.k, n_views, depths, completions))
        for arm in ("auto_on_upright", "auto_on_upright_thorough"):
            # per case: does auto lose (or win) against as_is?
            if arm not in pose_rows:
                continue
            a, u = pose_rows[arm], pose_rows["upright"]
            a["loses_to_as_is"] = bool(u["success"] and not a["success"])
            a["wins_over_as_is"] = bool(a["success"] and not u["success"])
            if a["loses_to_as_is"] or a["wins_over_as_is"]:
                verdict = "LOSES to" if a["loses_to_as_is"] else "wins over"
                print(f"    {arm} {verdict} as_is: {case.new.demo_id} "
                      f"{case.label} (up err {a['up_error']:.1f} deg, confidence "
                      f"{a['align_confidence']:.2f})")
        for m, r in pose_rows.items():
            r["case"] = i
            rows[m].append(r)
        for m, rs in view_rows.items():
            rows[m].extend(rs)
        for m in modes[1:]:
            for r in (rows[m][-1:] if m in pose_rows else view_rows.get(m, [])):
                if "upright" not in pose_rows:
                    continue
                e = _contact_error(r, pose_rows["upright"], case.new.mesh)
                if e is not None:
                    r["contact_error"] = e
        print(f"  [{j + 1}/{len(cases)}] {case.new.demo_id} {case.label}: " + ", ".join(
            f"{m} {'ok' if pose_rows[m]['success'] else '--'}" for m in pose_rows) + (
            "" if not view_rows else ", views " + " ".join(
                f"{m} {sum(r['success'] for r in rs)}/{len(rs)} "
                f"(cpu {','.join(format(r.get('cpu_seconds', float('nan')), '.1f') for r in rs)}"
                f" s)" for m, rs in view_rows.items())))
    for rs in rows.values():
        for r in rs:
            r.pop("_positions", None)
    summary = {m: summarise(rs) for m, rs in rows.items() if rs}
    cols = [("success", "success", ".3f"), ("part_accuracy", "parts", ".3f"),
            ("contact_error", "contact err", ".3f"), ("up_error_deg_mean", "up err mean", ".1f"),
            ("up_error_deg_max", "up err max", ".1f"),
            ("auto_tilts_upright", "auto tilts upright >5deg", ".2f"),
            ("auto_first_tilts_upright", "auto_first tilts upright >5deg", ".2f"),
            ("consulted", "consulted others", ".2f"),
            ("align_seconds_mean", "align s mean", ".2f"),
            ("loses_to_as_is", "loses to as_is", "d"), ("wins_over_as_is", "wins over as_is", "d"),
            ("contact_true_mm_max", "to true max mm", ".2f"),
            ("contact_observed_mm_max", "to observed max mm", ".2f"),
            ("contacts_unobserved", "contacts unobs", ".2f"),
            ("recon_error_mm", "recon err mm", ".2f"), ("observed_share", "observed", ".2f"),
            ("seconds_p50", "s p50", ".2f"), ("seconds_p95", "s p95", ".2f"),
            ("cpu_seconds_p50", "cpu s p50", ".2f"), ("vertices", "recon vertices", ".0f")]
    print("\n| input | cases | " + " | ".join(c[1] for c in cols) + " |")
    print("|---|---|" + "---|" * len(cols))
    for m, s in summary.items():
        print(f"| {m} | {s['cases']} | " + " | ".join(format(s[c[0]], c[2]) for c in cols)
              + " |")
    print(f"total {time.perf_counter() - t_all:.0f} s; (b) seconds include the alignment; "
          "(c)/(d) seconds run from the depth cloud to the adapted grasp "
          "(normals, Poisson, pipeline)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"machine": machine_info(), "args": {k: str(v) for k, v in vars(args).items()},
               "summary": summary, "rows": rows}
    args.out.write_text(json.dumps(payload, indent=1, default=float))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
