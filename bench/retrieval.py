"""Benchmark of shape retrieval: descriptor time, query latency, retrieval quality.

Run from the repository root:

    /work/venv/bin/python bench/retrieval.py [--quick] [--write-results]

Prints tables, writes bench/out/retrieval.json and (with --write-results) the markdown section
bench/results/retrieval.md. Baselines in the same run: for descriptor time and quality the D2
shape distribution (Osada et al. 2002) and sorted bounding-box extents; for query latency a naive
numpy brute force (subtract, norm, full argsort).

Quality follows the Princeton Shape Benchmark definitions: for a query of class C (|C| models),
rank every other model; nearest neighbour = the first is of class C; first tier = fraction of
class C among the first |C| - 1; second tier = the same among the first 2 (|C| - 1), divided by
|C| - 1. Figures are means over queries. Classes with one model are never queries but stay in the
database as distractors (the real meshes' 'distractor' folder: each file is its own class).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench._machine import machine_info  # noqa: E402
from graspcore.datasets.primitives import family_meshes  # noqa: E402
from graspcore.descriptor import compute_descriptor  # noqa: E402
from graspcore.mesh import Mesh  # noqa: E402
from graspcore.mesh_io import load_mesh, mesh_from_arrays  # noqa: E402
from graspcore.retrieval import DemoIndex  # noqa: E402

SHARED_MESHES = ROOT.parent / "shared" / "meshes"
if not SHARED_MESHES.exists():
    SHARED_MESHES = Path("/work/shared/meshes")


# -- machine -------------------------------------------------------------------------------------
def machine() -> dict:
    return machine_info()


# -- the two simple baseline descriptors -----------------------------------------------------
def d2_descriptor(mesh: Mesh, *, points: int = 1024, bins: int = 64, seed: int = 0) -> np.ndarray:
    """D2 shape distribution: histogram of distances between random surface points / their mean."""
    rng = np.random.default_rng(seed)
    tri = mesh.vertices[mesh.faces]
    face = rng.choice(len(tri), size=points, p=mesh.face_areas / mesh.face_areas.sum())
    u, v = rng.random(points), rng.random(points)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    p = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    i, j = np.triu_indices(points, 1)
    d = np.linalg.norm(p[i] - p[j], axis=1)
    h, _ = np.histogram(d / d.mean(), bins=bins, range=(0.0, 3.5))
    return h / h.sum()


def bbox_descriptor(mesh: Mesh) -> np.ndarray:
    """Sorted axis-aligned bounding-box extents, scaled to unit norm (scale invariant)."""
    e = np.sort(np.ptp(mesh.vertices, axis=0))[::-1]
    return e / np.linalg.norm(e)


def bbox_metres(mesh: Mesh) -> np.ndarray:
    """Sorted axis-aligned bounding-box extents in metres (uses size; not scale invariant)."""
    return np.sort(np.ptp(mesh.vertices, axis=0))[::-1]


def l1(x: np.ndarray) -> np.ndarray:
    return np.abs(x[:, None] - x[None]).sum(axis=2)


def l2(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x[:, None] - x[None], axis=2)


DESCRIPTORS: dict[str, tuple[Callable[[Mesh], np.ndarray], Callable]] = {
    "SH (subvoxel, default)": (lambda m: compute_descriptor(m).vector.astype(np.float64), l2),
    "SH (voxel, reference)": (
        lambda m: compute_descriptor(m, distance="voxel").vector.astype(np.float64), l2),
    "D2 (L1)": (d2_descriptor, l1),
    "bbox extents (unit)": (bbox_descriptor, l2),
}


# -- PSB metrics -------------------------------------------------------------------------------
def psb(dist: np.ndarray, labels: list[str], queries: np.ndarray) -> dict:
    labels_a = np.array(labels)
    nn, ft, st = [], [], []
    for q in queries:
        d = dist[q].astype(np.float64).copy()
        d[q] = np.inf
        order = np.argsort(d, kind="stable")[:-1]
        rel = labels_a[order] == labels_a[q]
        k = int((labels_a == labels_a[q]).sum()) - 1
        nn.append(float(rel[0]))
        ft.append(rel[:k].sum() / k)
        st.append(rel[: 2 * k].sum() / k)
    return {"nn": float(np.mean(nn)), "first_tier": float(np.mean(ft)),
            "second_tier": float(np.mean(st)), "queries": len(queries)}


def quality(meshes: list[Mesh], labels: list[str], queries: np.ndarray,
            extra: dict | None = None) -> dict:
    out = {}
    table = dict(DESCRIPTORS)
    table.update(extra or {})
    for name, (fn, metric) in table.items():
        t = time.perf_counter()
        x = np.stack([fn(m) for m in meshes])
        out[name] = psb(metric(x), labels, queries)
        out[name]["seconds_per_mesh"] = (time.perf_counter() - t) / len(meshes)
    return out


def generated_set(per_family: int, rotate: bool) -> tuple[list[Mesh], list[str]]:
    items = family_meshes(per_family, seed=2024, rotate=rotate)
    return [m for _, m in items], [f for f, _ in items]


def real_set() -> tuple[list[Mesh], list[str], list[str], np.ndarray] | None:
    if not SHARED_MESHES.is_dir():
        return None
    meshes, labels, names = [], [], []
    for sub in sorted(p for p in SHARED_MESHES.iterdir() if p.is_dir()):
        for f in sorted(sub.glob("*.ply")):
            meshes.append(load_mesh(f.read_bytes(), "ply"))
            names.append(f"{sub.name}/{f.name}")
            labels.append(f"{sub.name}/{f.stem}" if sub.name == "distractor" else sub.name)
    counts = {c: labels.count(c) for c in set(labels)}
    queries = np.array([i for i, c in enumerate(labels) if counts[c] >= 2])
    return meshes, labels, names, queries


def household_set(per_family: int) -> tuple[list[Mesh], list[str]]:
    from graspcore.datasets import families

    meshes, labels = [], []
    for cat in families.CATEGORIES:
        for obj in families.family_instances(cat, per_family, seed=7):
            meshes.append(obj.mesh())
            labels.append(cat)
    return meshes, labels


# -- timing ------------------------------------------------------------------------------------
def torus_with_faces(faces: int) -> Mesh:
    """A torus with exactly ``faces`` faces (2 * major * minor sections)."""
    minor = {1_000: 20, 10_000: 50, 20_000: 100, 100_000: 200}[faces]
    major = faces // (2 * minor)
    tm = trimesh.creation.torus(1.0, 0.35, major_sections=major, minor_sections=minor)
    return mesh_from_arrays(tm.vertices, tm.faces)


def descriptor_times(repeats: int) -> list[dict]:
    rows = []
    for faces in (1_000, 10_000, 20_000, 100_000):
        m = torus_with_faces(faces)
        row: dict = {"faces": m.n_faces}
        for name, fn in (("sh_subvoxel", lambda m=m: compute_descriptor(m)),
                         ("sh_voxel", lambda m=m: compute_descriptor(m, distance="voxel")),
                         ("d2", lambda m=m: d2_descriptor(m)),
                         ("bbox", lambda m=m: bbox_descriptor(m))):
            fn()  # warm caches
            ts, cpu, stages = [], [], []
            for _ in range(repeats):
                t, c = time.perf_counter(), time.process_time()
                r = fn()
                ts.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
                if hasattr(r, "timings"):
                    stages.append(dict(r.timings))
            row[name] = {"median_s": float(np.median(ts)), "min_s": float(np.min(ts)),
                         "cpu_median_s": float(np.median(cpu))}
            if stages:
                row[name]["stages_median_s"] = {k: float(np.median([s[k] for s in stages]))
                                               for k in stages[0]}
        rows.append(row)
    return rows


def query_times(queries: int) -> list[dict]:
    rng = np.random.default_rng(0)
    base = np.stack([compute_descriptor(m).vector for _, m in family_meshes(2, seed=5)])
    rows = []
    for n in (1_000, 10_000, 100_000):
        # stored descriptors: real descriptors perturbed, renormalised (realistic distribution)
        x = base[rng.integers(0, len(base), n)] + rng.normal(0, 0.02, (n, base.shape[1]))
        x = np.abs(x).astype(np.float32)
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        index = DemoIndex()
        index.add_many(list(range(n)), x)
        qs = x[rng.integers(0, n, queries)] + rng.normal(0, 0.01, (queries, x.shape[1]))
        qs = qs.astype(np.float32)
        t_index, t_naive, c_index, c_naive, agree = [], [], [], [], 0
        for q in qs:
            t, c = time.perf_counter(), time.process_time()
            got = index.query(q, 10)
            t_index.append(time.perf_counter() - t)
            c_index.append(time.process_time() - c)
            t, c = time.perf_counter(), time.process_time()
            d = np.linalg.norm(x - q, axis=1)
            order = np.argsort(d)[:10]
            t_naive.append(time.perf_counter() - t)
            c_naive.append(time.process_time() - c)
            agree += [i for i, _ in got] == order.tolist()
        rows.append({"stored": n, "index_median_ms": 1e3 * float(np.median(t_index)),
                     "index_p95_ms": 1e3 * float(np.percentile(t_index, 95)),
                     "naive_median_ms": 1e3 * float(np.median(t_naive)),
                     "naive_p95_ms": 1e3 * float(np.percentile(t_naive, 95)),
                     "index_cpu_median_ms": 1e3 * float(np.median(c_index)),
                     "naive_cpu_median_ms": 1e3 * float(np.median(c_naive)),
                     "same_top10_as_naive": agree / len(qs)})
    return rows


def invariance(per_family: int) -> dict:
    """Random-rotation distance relative to the median distance between different objects."""
    rng = np.random.default_rng(99)
    items = family_meshes(per_family, seed=31)
    out = {}
    for mode in ("subvoxel", "voxel"):
        x = np.stack([compute_descriptor(m, distance=mode).vector for _, m in items])
        dist = l2(x.astype(np.float64))
        median = float(np.median(dist[np.triu_indices(len(x), 1)]))
        rot = []
        for (_, m), v in zip(items, x, strict=True):
            r = trimesh.transformations.random_rotation_matrix(rng.random(3))
            rot.append(float(np.linalg.norm(
                compute_descriptor(m.transformed(r), distance=mode).vector - v)))
        out[mode] = {"median_between": median, "rotation_mean": float(np.mean(rot)),
                     "rotation_max": float(np.max(rot)),
                     "max_over_median": float(np.max(rot)) / median}
    return out


def reference_values() -> dict:
    """The values the issue quotes for Kazhdan's ShapeSPH, computed by both distance modes."""
    def tm(t: trimesh.Trimesh) -> Mesh:
        return mesh_from_arrays(t.vertices, t.faces)

    rot = trimesh.transformations.random_rotation_matrix(np.random.default_rng(1).random(3))
    ico, box = tm(trimesh.creation.icosphere(subdivisions=3)), tm(trimesh.creation.box())
    cub = tm(trimesh.creation.box(extents=[2, 1, 0.5]))
    out = {}
    for mode in ("subvoxel", "voxel"):
        d = {k: compute_descriptor(m, distance=mode) for k, m in
             (("ico", ico), ("box", box), ("cub", cub), ("cub_rot", cub.transformed(rot)))}
        e = {k: (v.values.astype(np.float64) ** 2).sum(axis=0) for k, v in d.items()}
        out[mode] = {
            "sphere_band0": float(e["ico"][0]),
            "sphere_peak_radius": int(np.argmax(d["ico"].values[:, 0])),
            "box_band0": float(e["box"][0]), "box_band4": float(e["box"][4]),
            "box_odd": float(e["box"][1::2].sum()),
            "box_vs_sphere": d["box"].distance(d["ico"]),
            "box_vs_cuboid": d["box"].distance(d["cub"]),
            "cuboid_vs_rotated": d["cub"].distance(d["cub_rot"]),
        }
    return out


# -- combined two-stage retrieval (issue 20) -------------------------------------------------
SIGNALS = ("size", "proportion", "shell", "d2", "silhouette")
"""The signals the combined rule may weigh (a3 and d1 are reported alone, not in the rule)."""

PLACEMENTS: tuple[tuple[str, ...], ...] = ((), ("size",))
STAGE2_RATIOS: tuple[float, ...] = (float("inf"), 10.0, 5.0, 3.0, 2.0)
"""Stage-2 ratios (graspcore.rerank.CombinationRule.stage2_ratio) offered to choose_stage2; the
first of equal objectives wins (inf: the whole shortlist, the previous default)."""
"""Where the size term may go (besides the silhouettes, always stage 2): over every candidate in
stage 1 (the previous rule), or in stage 2 over the SH shortlist only (graspcore.crossval.
choose_stage2 picks one per held-out category over every set, generated families included)."""


def _features(meshes: list[Mesh]) -> list:
    from graspcore.rerank import compute_features

    return [compute_features(m) for m in meshes]


def _dataset(feats: list, labels: list[str]) -> tuple[dict, list[str], list[int]]:
    from graspcore.crossval import pairwise_terms
    from graspcore.rerank import TERMS

    counts = {c: labels.count(c) for c in set(labels)}
    return (pairwise_terms(feats, TERMS), labels,
            [i for i, c in enumerate(labels) if counts[c] >= 2])


def _scores(s) -> dict:
    return {"nn": s.nn, "first_tier": s.first_tier, "second_tier": s.second_tier,
            "queries": s.queries}


def _first_relevant_rank(terms: dict, rule, labels: list[str], queries: list[int]) -> float:
    """Mean 1-based rank of the first candidate of the query's own category (a proxy for the
    number of fallback attempts until a same-kind demo is tried)."""
    from graspcore.crossval import ranking

    lab = np.asarray(labels)
    out = []
    for q in queries:
        order = ranking(terms, rule, q, np.arange(len(lab)))
        out.append(1 + int(np.flatnonzero(lab[order] == lab[q])[0]))
    return float(np.mean(out))


def combined_quality(per_family: int) -> dict:
    """SH alone, each added signal, the combined rule, single signals; LOCO-fitted weights."""
    from graspcore.crossval import (
        choose_stage2,
        fit_weights,
        leave_one_category_out,
        psb_scores,
    )
    from graspcore.rerank import (
        DEFAULT_RULE,
        FULL_SHORTLIST_RULE,
        SH_ONLY,
        SIZE_IN_STAGE1_RULE,
    )

    res: dict = {}
    real = real_set()
    hh = household_set(5)
    sets: dict[str, tuple] = {}
    t = time.perf_counter()
    feats_real = None
    if real is not None:
        meshes, labels, names, _ = real
        feats_real = _features(meshes)
        sets["real"] = _dataset(feats_real, labels)
        res["real_names"] = names
    if hh is not None:
        feats_hh = _features(hh[0])
        sets["household"] = _dataset(feats_hh, hh[1])
    for rotate, key in ((False, "generated_upright"), (True, "generated_rotated")):
        meshes, labels = generated_set(per_family, rotate)
        sets[key] = _dataset(_features(meshes), labels)
    res["feature_seconds_total"] = time.perf_counter() - t
    if feats_real is not None:
        res["query_feature_ms"] = {
            k: 1e3 * float(np.median([f.timings[k] for f in feats_real]))
            for k in ("sh", "stats", "silhouettes")}

    fit_sets = [k for k in ("real", "household") if k in sets]
    cv_sets = [sets[k] for k in fit_sets]
    full = [(sets[k][0], sets[k][1], sets[k][2], np.arange(len(sets[k][1]))) for k in fit_sets]
    fitted = fit_weights(full, SIGNALS)
    res["fitted_rule"] = {"weights": dict(fitted.rule.weights),
                          "scales": dict(fitted.rule.scales),
                          "shortlist": fitted.rule.shortlist, "objective": fitted.objective}
    res["default_rule"] = {"weights": dict(DEFAULT_RULE.weights),
                           "scales": dict(DEFAULT_RULE.scales),
                           "stage2": list(DEFAULT_RULE.stage2_terms),
                           "stage2_ratio": DEFAULT_RULE.stage2_ratio}
    select_keys = [k for k in ("real", "household", "generated_upright", "generated_rotated")
                   if k in sets]
    fits_memo: dict = {}
    placement_folds: dict[str, dict] = {}
    ratio_folds: dict[str, dict] = {}

    rows: dict[str, dict] = {}
    for key, (terms, labels, queries) in sets.items():
        table: dict[str, dict] = {}
        for name, term in (("SH alone (first stage of today)", "sh"),
                           ("extents alone (principal, metres)", "size"),
                           ("D2 alone (Osada)", "d2"), ("A3 alone", "a3"), ("D1 alone", "d1"),
                           ("shell alone", "shell"),
                           ("silhouettes alone (light field)", "silhouette")):
            table[name] = _scores(psb_scores({"sh": terms[term]}, SH_ONLY, labels, queries))
        held = fit_sets.index(key) if key in fit_sets else None
        for sig in (*SIGNALS, "a3", "d1"):
            if held is not None:
                s, folds = leave_one_category_out(cv_sets, [sig], score_on=held)
                table[f"SH + {sig} (LOCO)"] = {**_scores(s), "fold_weights": {
                    f.category: dict(f.rule.weights) for f in folds}}
            else:
                fit = fit_weights(full, [sig])
                table[f"SH + {sig} (fit on real + household)"] = _scores(
                    psb_scores(terms, fit.rule, labels, queries))
        if held is not None:
            s, folds = leave_one_category_out(cv_sets, list(SIGNALS), score_on=held)
            table["combined, size in stage 1 (previous rule; LOCO)"] = {
                **_scores(s), "fold_weights": {f.category: dict(f.rule.weights) for f in folds}}
        s, pfolds = choose_stage2(cv_sets, [sets[k] for k in select_keys], list(SIGNALS),
                                  PLACEMENTS, score_on=select_keys.index(key), fits=fits_memo)
        table["combined, size in stage 2 (LOCO; placement chosen by LOCO)"] = {
            **_scores(s), "fold_weights": {f.category: dict(f.rule.weights) for f in pfolds}}
        placement_folds[key] = {f.category: {"stage2": list(f.rule.stage2_terms),
                                             "objectives": list(f.objectives)} for f in pfolds}
        s, rfolds = choose_stage2(cv_sets, [sets[k] for k in select_keys], list(SIGNALS),
                                  PLACEMENTS, score_on=select_keys.index(key), fits=fits_memo,
                                  ratios=STAGE2_RATIOS)
        table["combined, size in stage 2, stage-2 ratio chosen by LOCO"] = {
            **_scores(s), "fold_weights": {f.category: dict(f.rule.weights) for f in rfolds}}
        ratio_folds[key] = {f.category: {"stage2": list(f.rule.stage2_terms),
                                         "ratio": f.rule.stage2_ratio,
                                         "objectives": list(f.objectives)} for f in rfolds}
        how = "fit on all: in-sample" if held is not None else "never fitted on these"
        table[f"previous default rule, size in stage 1 ({how})"] = _scores(
            psb_scores(terms, SIZE_IN_STAGE1_RULE, labels, queries))
        table[f"previous default rule, size in stage 2, whole shortlist ({how})"] = _scores(
            psb_scores(terms, FULL_SHORTLIST_RULE, labels, queries))
        table[f"default rule, size in stage 2, ratio {DEFAULT_RULE.stage2_ratio:g} ({how})"] = \
            _scores(psb_scores(terms, DEFAULT_RULE, labels, queries))
        table["_first_same_category_rank"] = {
            "sh": _first_relevant_rank(terms, SH_ONLY, labels, queries),
            "combined_previous": _first_relevant_rank(terms, SIZE_IN_STAGE1_RULE, labels,
                                                      queries),
            "combined_full_shortlist": _first_relevant_rank(terms, FULL_SHORTLIST_RULE, labels,
                                                            queries),
            "combined_default": _first_relevant_rank(terms, DEFAULT_RULE, labels, queries)}
        rows[key] = table
    res["tables"] = rows
    res["placement_folds"] = placement_folds
    res["ratio_folds"] = ratio_folds
    if "real" in sets:
        res["novelty"] = novelty_cv(sets["real"], res["real_names"])
        res["novelty_library"] = novelty_library_cv(feats_real, real[1], res["real_names"],
                                                    feats_hh, hh[1])
        res["novelty_radius"] = novelty_radius_cv(feats_real, real[1], res["real_names"],
                                                  feats_hh, hh[1])
    return res


def novelty_cv(real: tuple, names: list[str]) -> dict:
    """Distractors vs in-category queries against the non-distractor real meshes."""
    from graspcore.crossval import median_scales, ranking
    from graspcore.novelty import DEFAULT_NOVELTY, calibrate, cross_validate
    from graspcore.rerank import DEFAULT_RULE, SH_ONLY

    terms, labels, queries = real
    lab = np.asarray(labels)
    db = np.flatnonzero(~np.char.startswith(lab.astype(str), "distractor/"))
    dis = [i for i in range(len(lab)) if lab[i].startswith("distractor/")]
    ex = list(queries) + dis
    y = np.r_[np.zeros(len(queries), bool), np.ones(len(dis), bool)]
    folds = [str(lab[i]) for i in ex]
    scales = median_scales(terms, db)
    out: dict = {"in_category": len(queries), "distractors": len(dis)}
    for name, rule, signals in (("combined ranking, novelty signals sh/size/shell/d2/silhouette",
                                 DEFAULT_RULE, ("sh", "size", "shell", "d2", "silhouette")),
                                ("SH ranking, SH distance only", SH_ONLY, ("sh",))):
        best = [int(ranking(terms, rule, i, db)[0]) for i in ex]
        near = {t: np.array([terms[t][i, b] for i, b in zip(ex, best, strict=True)])
                for t in terms}
        cv = cross_validate(near, y, folds, scales, signals=signals)
        full = calibrate(near, y, scales, signals=signals)
        flagged_in = [str(names[i]) for j, i in enumerate(ex) if cv.flagged[j] and not y[j]]
        missed = [str(names[i]) for j, i in enumerate(ex) if not cv.flagged[j] and y[j]]
        out[name] = {"tpr": cv.true_positive_rate, "fpr": cv.false_positive_rate,
                     "in_category_flagged": flagged_in, "distractors_missed": missed,
                     "fit_on_all": {"weights": dict(full.weights), "scales": dict(full.scales),
                                    "threshold": full.threshold}}
    # local novelty: combined score to the best minus the best's own nearest-other-demo score
    from graspcore.novelty import (
        DEFAULT_LOCAL_NOVELTY,
        calibrate_threshold,
        cross_validate_threshold,
    )

    rule = DEFAULT_RULE
    full = rule.combine({t: terms[t] for t in rule.stage1_terms + rule.stage2_terms})
    local = []
    for i in ex:
        b = int(ranking(terms, rule, i, db)[0])
        others = db[db != i]
        nb = int(ranking(terms, rule, b, others)[0])
        local.append(full[i, b] - full[b, nb])
    local_a = np.asarray(local)
    cv = cross_validate_threshold(local_a, y, folds)
    out["combined ranking, local: score minus the best demo's own neighbour score"] = {
        "tpr": cv.true_positive_rate, "fpr": cv.false_positive_rate,
        "in_category_flagged": [str(names[i]) for j, i in enumerate(ex)
                                if cv.flagged[j] and not y[j]],
        "distractors_missed": [str(names[i]) for j, i in enumerate(ex)
                               if not cv.flagged[j] and y[j]],
        "fit_on_all": {"threshold": calibrate_threshold(local_a, y)}}
    out["default_local_novelty"] = {"threshold": DEFAULT_LOCAL_NOVELTY.threshold}
    out["default_novelty"] = {"weights": dict(DEFAULT_NOVELTY.weights),
                              "scales": dict(DEFAULT_NOVELTY.scales),
                              "threshold": DEFAULT_NOVELTY.threshold}
    return out


NOVELTY_ALPHA = 0.05
"""False-novel rate the conformal threshold promises (the issue's goal: <= 5 %)."""


def _upper95(k: int, n: int) -> float:
    """One-sided 95 % Clopper-Pearson upper bound of a rate observed as k of n."""
    from scipy.stats import beta

    return 1.0 if k >= n else float(beta.ppf(0.95, k + 1, n - k))


def _wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Two-sided 95 % Wilson score interval of a rate observed as k of n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, float(c - h)), min(1.0, float(c + h)))


def _rate_row(cv, names: list[str], ex: list[int], subset: np.ndarray) -> dict:
    y, fl = np.asarray(cv.novel), np.asarray(cv.flagged)
    fam, nov = ~y & subset, y & subset
    k_fp, k_miss = int((fl & fam).sum()), int((~fl & nov).sum())
    return {"false_novel": k_fp, "familiar": int(fam.sum()),
            "false_novel_rate": k_fp / max(int(fam.sum()), 1),
            "false_novel_upper95": _upper95(k_fp, int(fam.sum())),
            "false_novel_wilson": _wilson(k_fp, int(fam.sum())),
            "flagged_novel_wilson": _wilson(int(nov.sum()) - k_miss, int(nov.sum())),
            "missed_novel": k_miss, "novel": int(nov.sum()),
            "missed_novel_rate": k_miss / max(int(nov.sum()), 1),
            "flagged_familiar": [names[ex[j]] for j in np.flatnonzero(fl & fam)],
            "missed": [names[ex[j]] for j in np.flatnonzero(~fl & nov)],
            "fold_thresholds": sorted({round(float(r.threshold), 3) if r.threshold < 1e300
                                       else float("inf") for r in cv.rules})}


def novelty_library_cv(feats_real: list, labels_real: list[str], names_real: list[str],
                       feats_hh: list, labels_hh: list[str]) -> dict:
    """The local novelty score on a larger library: the 20 non-distractor real meshes and the
    household families (categories merged by name, so the real flask and hat gain generated
    fellows and become in-category queries too). In-category queries: every library member
    whose category has another member, against the library without it; distractors: the 11
    real distractor files against the whole library. Thresholds, each cross-validated by
    leaving out one category / one distractor at a time:

    * fixed: graspcore.novelty.DEFAULT_LOCAL_NOVELTY (calibrated earlier on the real-only
      library, whose 17 in-category queries are among these);
    * Youden: the J-optimal threshold on the other folds' labelled queries and distractors;
    * conformal: graspcore.novelty.conformal_threshold at alpha over the library's own
      leave-one-out scores with the held-out category removed -- no distractor and nothing of
      the held-out fold is looked at.

    Also: members of each category against the library without that category (objects of a
    kind the library lacks; many are near kinds it has: cup vs mug), and the same three
    thresholds on the real-only library.
    """
    from graspcore.crossval import pairwise_terms, ranking
    from graspcore.novelty import (
        DEFAULT_LOCAL_NOVELTY,
        LocalNoveltyRule,
        NoveltyCV,
        conformal_threshold,
        cross_validate_conformal,
        cross_validate_threshold,
        leave_one_out_scores,
        local_score,
    )
    from graspcore.rerank import DEFAULT_RULE, TERMS

    names = list(names_real) + [f"household/{c}/{i}" for c in dict.fromkeys(labels_hh)
                                for i in range(labels_hh.count(c))]
    lab = np.asarray(list(labels_real) + list(labels_hh))
    terms = pairwise_terms(list(feats_real) + list(feats_hh), TERMS)
    rule = DEFAULT_RULE
    m = rule.combine({t: terms[t] for t in rule.stage1_terms + rule.stage2_terms})
    dis = np.char.startswith(lab.astype(str), "distractor/")
    real = np.arange(len(lab)) < len(labels_real)
    out: dict = {"alpha": NOVELTY_ALPHA}
    # the full-matrix local score picks the best as the two-stage ranking does?
    lib_all = np.flatnonzero(~dis)
    out["best_differs_from_two_stage"] = int(sum(
        ranking(terms, rule, i, lib_all)[0] != lib_all[lib_all != i][
            np.argmin(m[i, lib_all[lib_all != i]])] for i in range(len(lab))))

    def evaluate(library: np.ndarray) -> dict:
        familiar = [int(i) for i in library if np.sum(lab[library] == lab[i]) >= 2]
        ex = familiar + [int(i) for i in np.flatnonzero(dis)]
        y = np.r_[np.zeros(len(familiar), bool), np.ones(int(dis.sum()), bool)]
        folds = [str(lab[i]) for i in ex]
        scores = np.array([local_score(m, i, library) for i in ex])
        cache: dict[str, np.ndarray] = {}

        def calibration(fold: str) -> np.ndarray:
            if fold not in cache:
                cache[fold] = leave_one_out_scores(m, lab, library[lab[library] != fold])
            return cache[fold]

        fixed = NoveltyCV(scores > DEFAULT_LOCAL_NOVELTY.threshold, y,
                          (LocalNoveltyRule(DEFAULT_LOCAL_NOVELTY.threshold),))
        res: dict = {"queries": len(familiar), "distractors": int(dis.sum()), "methods": {}}
        sub = np.asarray([real[i] for i in ex])
        for name, cv in (
                (f"fixed {DEFAULT_LOCAL_NOVELTY.threshold:g} (DEFAULT_LOCAL_NOVELTY)", fixed),
                ("Youden, leave one fold out", cross_validate_threshold(scores, y, folds)),
                (f"conformal alpha {NOVELTY_ALPHA:g}, leave one category out",
                 cross_validate_conformal(scores, y, folds, calibration, NOVELTY_ALPHA))):
            res["methods"][name] = {"all": _rate_row(cv, names, ex, np.ones(len(ex), bool)),
                                    "real": _rate_row(cv, names, ex, sub),
                                    "household": _rate_row(cv, names, ex, ~sub)}
        res["fit_on_all"] = {
            "conformal": conformal_threshold(leave_one_out_scores(m, lab, library),
                                             NOVELTY_ALPHA),
            "calibration_scores": len(leave_one_out_scores(m, lab, library))}
        res["scores"] = {names[i]: round(float(v), 4) for i, v in zip(ex, scores, strict=True)}
        return res

    out["library"] = evaluate(lib_all)
    out["variants"] = novelty_variants(m, lab, names, real, lib_all, dis)
    out["seed_library"] = novelty_seed_library(feats_real, labels_real, names_real)
    out["seed_composition"] = novelty_seed_composition(feats_real, labels_real, names_real)
    out["real_only"] = evaluate(np.flatnonzero(~dis & real))
    # members of each category against the library without it (novel by construction)
    held, hy, hf, hs = [], [], [], []
    for c in sorted(set(lab[lib_all].tolist())):
        rest = lib_all[lab[lib_all] != c]
        for i in lib_all[lab[lib_all] == c]:
            held.append(int(i))
            hs.append(local_score(m, int(i), rest))
            hf.append(str(c))
    hy = np.ones(len(held), bool)
    cache2: dict[str, np.ndarray] = {}

    def calibration2(fold: str) -> np.ndarray:
        if fold not in cache2:
            cache2[fold] = leave_one_out_scores(m, lab, lib_all[lab[lib_all] != fold])
        return cache2[fold]

    cv = cross_validate_conformal(np.asarray(hs), hy, hf, calibration2, NOVELTY_ALPHA)
    fl = np.asarray(cv.flagged)
    out["held_out_category"] = {
        "members": len(held), "flagged_conformal": int(fl.sum()),
        "flagged_fixed": int((np.asarray(hs) > DEFAULT_LOCAL_NOVELTY.threshold).sum()),
        "per_category": {c: f"{int(fl[np.asarray(hf) == c].sum())}/"
                            f"{int((np.asarray(hf) == c).sum())}" for c in sorted(set(hf))}}
    return out


NOVELTY_LIBRARIES: dict[str, str] = {
    "real": "20 non-distractor real meshes (17 in-category queries, each without itself)",
    "seed": "the shipped seed library (30 generated demos; the 19 real meshes of its categories)",
    "real+household": "20 real + 50 household-family instances (69 in-category queries, each "
                      "without itself)",
    "household": "50 household-family instances (seed 7; the 19 real meshes of its categories)",
}
"""The libraries novelty_radius_cv scores the real in-category queries and distractors against."""


def _seed_library() -> tuple[list, list[str]]:
    from graspcore.rerank import compute_features

    paths = sorted((ROOT / "seed_data" / "library").glob("*/*.ply"))
    return ([compute_features(load_mesh(p.read_bytes(), "ply")) for p in paths],
            [p.parent.name for p in paths])


def novelty_radius_cv(feats_real: list, labels_real: list[str], names_real: list[str],
                      feats_hh: list, labels_hh: list[str]) -> dict:
    """The local novelty score's radius weight, before (1, threshold 0.748) and after
    (graspcore.novelty.cross_validate_local), on four libraries at once.

    Every example is a real mesh: an in-category query (its category has a member in the
    library; against the library without itself) or one of the 11 real distractors, scored
    against each library of NOVELTY_LIBRARIES. Its best demo is the two-stage ranking's first
    (graspcore.crossval.ranking, DEFAULT_RULE, as the service ranks), its score that demo's
    combined score, its radius the demo's own best score to another library demo. A fold is a
    category or one distractor, held out of *every* library's examples together, so the radius
    weight and the threshold applied to a query never saw that query's category (or that
    distractor) in any library. Each (library, class) weighs the same in the Youden J.
    """
    from graspcore.crossval import pairwise_terms, ranking
    from graspcore.novelty import (
        DEFAULT_LOCAL_NOVELTY,
        LOCAL_RADIUS_WEIGHTS,
        PREVIOUS_LOCAL_NOVELTY,
        NoveltyCV,
        cross_validate_local,
        fit_local,
    )
    from graspcore.rerank import DEFAULT_RULE, TERMS

    fs, ls = _seed_library()
    feats = list(feats_real) + list(fs) + list(feats_hh)
    lab = np.asarray(list(labels_real) + list(ls) + list(labels_hh))
    nr, ns = len(feats_real), len(fs)
    terms = pairwise_terms(feats, TERMS)
    rule = DEFAULT_RULE
    m = rule.combine({t: terms[t] for t in rule.stage1_terms + rule.stage2_terms})
    real = np.arange(nr)
    dis = real[np.char.startswith(lab[real].astype(str), "distractor/")]
    real_lib = real[~np.isin(real, dis)]
    seed = np.arange(nr, nr + ns)
    hh = np.arange(nr + ns, len(lab))
    libs = {"real": real_lib, "seed": seed, "real+household": np.r_[real_lib, hh],
            "household": hh}
    ex, grp, sc, rd, y, same = [], [], [], [], [], []
    for g, lib in libs.items():
        if g in ("seed", "household"):
            qs = [int(i) for i in real_lib if lab[i] in set(lab[lib].tolist())]
        else:
            qs = [int(i) for i in lib if np.sum(lab[lib] == lab[i]) >= 2]
        for i in [*qs, *dis.tolist()]:
            li = lib[lib != i]
            b = int(ranking(terms, rule, i, li)[0])
            nb = int(ranking(terms, rule, b, li)[0])
            ex.append(i)
            grp.append(g)
            sc.append(float(m[i, b]))
            rd.append(float(m[b, nb]))
            y.append(i in set(dis.tolist()))
            same.append(bool(lab[b] == lab[i]))
    ex_a, grp_a = np.asarray(ex), np.asarray(grp)
    sc_a, rd_a, y_a = np.asarray(sc), np.asarray(rd), np.asarray(y, dtype=bool)
    folds = [str(lab[i]) for i in ex]
    names = {i: names_real[i] for i in real}
    methods = {
        f"before: fixed {PREVIOUS_LOCAL_NOVELTY.threshold:g}, score - 1 x radius (the previous "
        "default)": NoveltyCV(PREVIOUS_LOCAL_NOVELTY.local(sc_a, rd_a)
                              > PREVIOUS_LOCAL_NOVELTY.threshold, y_a, (PREVIOUS_LOCAL_NOVELTY,)),
        "before score (radius weight 1), threshold held out": cross_validate_local(
            sc_a, rd_a, y_a, folds, grp_a, radius_weights=(1.0,)),
        "after: radius weight and threshold held out (cross_validate_local)":
            cross_validate_local(sc_a, rd_a, y_a, folds, grp_a),
        f"after: fixed DEFAULT_LOCAL_NOVELTY ({DEFAULT_LOCAL_NOVELTY.threshold:g}, radius weight "
        f"{DEFAULT_LOCAL_NOVELTY.radius_weight:g}; fitted on all folds: in-sample)":
            NoveltyCV(DEFAULT_LOCAL_NOVELTY.local(sc_a, rd_a) > DEFAULT_LOCAL_NOVELTY.threshold,
                      y_a, (DEFAULT_LOCAL_NOVELTY,)),
    }
    out: dict = {"libraries": NOVELTY_LIBRARIES, "radius_weights": list(LOCAL_RADIUS_WEIGHTS),
                 "methods": {}}
    for name, cv in methods.items():
        fl = np.asarray(cv.flagged)
        per = {}
        for g in libs:
            mm = grp_a == g
            f_, n_ = int((fl & ~y_a & mm).sum()), int((~y_a & mm).sum())
            t_, d_ = int((fl & y_a & mm).sum()), int((y_a & mm).sum())
            per[g] = {"false_novel": f_, "familiar": n_, "false_novel_wilson": _wilson(f_, n_),
                      "flagged": t_, "novel": d_, "flagged_wilson": _wilson(t_, d_),
                      "flagged_familiar": [names[int(i)] + ("" if s_ else " (retrieval miss)")
                                           for i, s_ in zip(ex_a[fl & ~y_a & mm],
                                                            np.asarray(same)[fl & ~y_a & mm],
                                                            strict=True)],
                      "missed": [names[int(i)] for i in ex_a[~fl & y_a & mm]]}
        rules = {(round(r.threshold, 3), r.radius_weight) for r in cv.rules}
        out["methods"][name] = {"libraries": per, "fold_rules": sorted(rules)}
    full = fit_local(sc_a, rd_a, y_a, grp_a)
    out["fit_on_all"] = {"threshold": full.threshold, "radius_weight": full.radius_weight}
    out["misses"] = {g: int(((grp_a == g) & ~y_a & ~np.asarray(same)).sum()) for g in libs}
    return out


def novelty_radius_markdown(n: dict) -> list[str]:
    if not n:
        return []
    libs = list(n["libraries"])
    out = ["**Novelty before -> after: the radius weight of the local score, cross-validated "
           "over four libraries** (graspcore.novelty.cross_validate_local; local = score(q, b) "
           "- lambda radius(b), b the two-stage ranking's best demo; lambda from "
           f"{n['radius_weights']}, the first of equal J; a fold = a category or one distractor, "
           "held out of every library at once; each (library, class) weighs the same; 95 % "
           "Wilson intervals; retrieval miss = the best demo is of another category). "
           "Libraries: " + "; ".join(f"{k}: {v}" for k, v in n["libraries"].items()), "",
           "| rule | library | in-category flagged | distractors flagged | in-category flagged "
           "| distractors missed |", "|---|---|---|---|---|---|"]
    for name, r in n["methods"].items():
        for g in libs:
            e = r["libraries"][g]
            fw, dw = e["false_novel_wilson"], e["flagged_wilson"]
            out.append(f"| {name} | {g} | {e['false_novel']}/{e['familiar']} [{fw[0]:.1%}, "
                       f"{fw[1]:.1%}] | {e['flagged']}/{e['novel']} [{dw[0]:.1%}, {dw[1]:.1%}] "
                       f"| {', '.join(e['flagged_familiar']) or '-'} | "
                       f"{', '.join(e['missed']) or '-'} |")
    out += ["", "Fold rules (threshold, radius weight): " + "; ".join(
        f"{name.split(':')[0]}: {', '.join(f'({t}, {w:g})' for t, w in r['fold_rules'])}"
        for name, r in n["methods"].items() if "held out" in name)
        + f". Fitted on all folds: threshold {n['fit_on_all']['threshold']:.3f}, radius weight "
        f"{n['fit_on_all']['radius_weight']:g}. In-category queries whose best demo is of another "
        "category (retrieval misses, flagged or not): " + ", ".join(
            f"{g} {k}" for g, k in n["misses"].items()) + ".", ""]
    return out


NOVELTY_VARIANTS: dict[str, str] = {
    "diff1": "score(q, b) - r1(b) (the previous local score)",
    "half1": "score(q, b) - 0.5 r1(b) (the service's local score now)",
    "raw": "score(q, b) (no density term)",
    "ratio1": "score(q, b) / r1(b)",
    "diff3": "score(q, b) - mean of b's 3 nearest scores",
    "lof3": "score(q, b) / mean r1 of q's 3 nearest demos (LOF-style)",
    "catdiff": "score(q, b) - median r1 of b's category (per-category density)",
}
"""Novelty scores compared (b = the query's best demo, r1(x) = the score from x to its nearest
other library demo, all in the combined ranking's score over the library without the query)."""


def _variant_score(m: np.ndarray, lab: np.ndarray, q: int, library: np.ndarray,
                   kind: str) -> float:
    lib = library[library != q]
    if len(lib) < 2:
        return float("inf")

    def near(i: int, k: int) -> np.ndarray:
        return np.sort(m[i, lib[lib != i]])[:k]

    order = lib[np.argsort(m[q, lib], kind="stable")]
    b, s = int(order[0]), float(m[q, order[0]])
    if kind == "raw":
        return s
    if kind == "diff1":
        return s - float(near(b, 1)[0])
    if kind == "half1":
        return s - 0.5 * float(near(b, 1)[0])
    if kind == "ratio1":
        return s / float(near(b, 1)[0])
    if kind == "diff3":
        return s - float(near(b, 3).mean())
    if kind == "lof3":
        return s / float(np.mean([near(int(j), 1)[0] for j in order[:3]]))
    if kind == "catdiff":
        same = lib[lab[lib] == lab[b]]
        return s - float(np.median([near(int(j), 1)[0] for j in same]))
    raise ValueError(kind)


def novelty_variants(m: np.ndarray, lab: np.ndarray, names: list[str], real: np.ndarray,
                     lib: np.ndarray, dis: np.ndarray) -> dict:
    """Each novelty score of :data:`NOVELTY_VARIANTS` on the larger library, with a Youden
    threshold (leave one fold out) and a conformal one (alpha, calibrated on the library's own
    leave-one-out scores without the held-out category), and a nested choice: in each fold the
    variant with the best Youden J on the *other* folds, then its threshold from them -- the
    held-out fold is never looked at to choose either."""
    from graspcore.novelty import calibrate_threshold, conformal_threshold

    fam = [int(i) for i in lib if np.sum(lab[lib] == lab[i]) >= 2]
    ex = fam + [int(i) for i in np.flatnonzero(dis)]
    y = np.r_[np.zeros(len(fam), bool), np.ones(int(dis.sum()), bool)]
    folds = np.asarray([str(lab[i]) for i in ex])
    sub = real[np.asarray(ex)]
    kinds = list(NOVELTY_VARIANTS)
    scores = {k: np.array([_variant_score(m, lab, i, lib, k) for i in ex]) for k in kinds}
    cache: dict[tuple[str, str], float] = {}

    def conformal(fold: str, kind: str) -> float:
        if (fold, kind) not in cache:
            rest = lib[lab[lib] != fold]
            loo = [_variant_score(m, lab, int(d), rest, kind) for d in rest
                   if np.sum(lab[rest] == lab[d]) >= 2]
            cache[(fold, kind)] = conformal_threshold(np.asarray(loo), NOVELTY_ALPHA)
        return cache[(fold, kind)]

    def j_of(s: np.ndarray, yy: np.ndarray) -> float:
        th = calibrate_threshold(s, yy)
        return float((s[yy] > th).mean() - (s[~yy] > th).mean())

    def rates(flag: np.ndarray) -> dict:
        def one(mask: np.ndarray) -> dict:
            f, n_ = int((flag & ~y & mask).sum()), int((~y & mask).sum())
            t, d = int((flag & y & mask).sum()), int((y & mask).sum())
            return {"false_novel": f, "familiar": n_, "false_novel_wilson": _wilson(f, n_),
                    "flagged": t, "novel": d, "flagged_wilson": _wilson(t, d)}
        return {"all": one(np.ones(len(ex), bool)), "real": one(sub),
                "flagged_familiar": [names[ex[j]] for j in np.flatnonzero(flag & ~y)],
                "missed": [names[ex[j]] for j in np.flatnonzero(~flag & y)]}

    out: dict = {"about": NOVELTY_VARIANTS, "rows": {}}
    for kind in [*kinds, "nested"]:
        fy, fc = np.zeros(len(ex), bool), np.zeros(len(ex), bool)
        chosen = []
        for c in sorted(set(folds.tolist())):
            te = folds == c
            k = kind
            if kind == "nested":
                js = [j_of(scores[kk][~te], y[~te]) for kk in kinds]
                k = kinds[int(np.argmax(js))]  # ties: the first (the previous score)
                chosen.append(k)
            fy[te] = scores[k][te] > calibrate_threshold(scores[k][~te], y[~te])
            fc[te] = scores[k][te] > conformal(c, k)
        out["rows"][kind] = {"youden": rates(fy), "conformal": rates(fc),
                             "chosen": sorted(set(chosen))}
    gi = [j for j, i in enumerate(ex) if names[i] == "glass/graspit_glass.ply"]
    if gi:
        g = ex[gi[0]]
        rest = lib[lib != g]
        order = rest[np.argsort(m[g, rest], kind="stable")]
        own = np.array([m[i, lib[lib != i]].min() for i in lib if i != g])
        out["graspit_glass"] = {
            "best": names[int(order[0])], "score": float(m[g, order[0]]),
            "best_radius": float(np.sort(m[int(order[0]), rest[rest != order[0]]])[0]),
            "library_nn_max_others": float(own.max()),
            "library_nn_q95_others": float(np.quantile(own, 0.95)),
            "rank_among_familiar": {k: int((scores[k][~y] > scores[k][gi[0]]).sum()) + 1
                                    for k in kinds},
            "distractors_below": {k: int((scores[k][y] < scores[k][gi[0]]).sum())
                                  for k in kinds}}
    return out


def _library_scores(fl: list, cl: list[str], feats_real: list, labels_real: list[str],
                    radius_weight: float | None = None
                    ) -> tuple[np.ndarray, list[int], list[int], np.ndarray, np.ndarray]:
    """The default rule's distance matrix over a library ``fl`` (categories ``cl``) followed by
    the real meshes, the indices of the real in-category queries and distractors, and their
    local novelty scores against the library."""
    from graspcore.crossval import pairwise_terms
    from graspcore.novelty import local_score
    from graspcore.rerank import DEFAULT_RULE, TERMS

    feats, labs = fl + list(feats_real), cl + list(labels_real)
    terms = pairwise_terms(feats, TERMS)
    m = DEFAULT_RULE.combine({t: terms[t] for t in DEFAULT_RULE.stage1_terms
                              + DEFAULT_RULE.stage2_terms})
    lib = np.arange(len(fl))
    fam = [i for i in range(len(fl), len(feats)) if labs[i] in set(cl)]
    dis = [i for i in range(len(fl), len(feats)) if labs[i].startswith("distractor/")]
    sf = np.array([local_score(m, i, lib, radius_weight) for i in fam])
    sd = np.array([local_score(m, i, lib, radius_weight) for i in dis])
    return m, fam, dis, sf, sd


def novelty_seed_library(feats_real: list, labels_real: list[str], names_real: list[str],
                         alphas: tuple[float, ...] = (0.05, 0.1, 0.2)) -> dict:
    """The service as shipped: its per-library threshold (graspcore.novelty.calibrate_library)
    on seed_data/library (30 generated household demos, 3 per category) at several alpha, and
    what it flags among the real meshes: the in-category ones (categories the seed library has)
    and the 11 distractors, each scored against the whole seed library."""
    from graspcore.novelty import (
        DEFAULT_LOCAL_NOVELTY,
        PREVIOUS_LOCAL_NOVELTY,
        calibrate_library,
        ranked_neighbours,
    )
    from graspcore.rerank import compute_features, stack_features

    paths = sorted((ROOT / "seed_data" / "library").glob("*/*.ply"))
    if not paths:
        return {}
    fl = [compute_features(load_mesh(p.read_bytes(), "ply")) for p in paths]
    cl = [p.parent.name for p in paths]
    _, fam, dis, sf, sd = _library_scores(fl, cl, feats_real, labels_real)
    _, _, _, sf1, sd1 = _library_scores(fl, cl, feats_real, labels_real,
                                        PREVIOUS_LOCAL_NOVELTY.radius_weight)
    sf_new, sd_new = sf, sd
    nb = ranked_neighbours(stack_features(fl))
    rows = [{"threshold_kind": f"before: fixed {PREVIOUS_LOCAL_NOVELTY.threshold:g}, radius "
             "weight 1 (the previous default)", "threshold": PREVIOUS_LOCAL_NOVELTY.threshold,
             "n": 0, "previous": True}]
    for a in alphas:
        cal = calibrate_library(cl, nb, alpha=a)
        rows.append({"threshold_kind": f"library conformal alpha {a:g}, radius weight "
                     f"{DEFAULT_LOCAL_NOVELTY.radius_weight:g}", **cal.to_json()})
    rows.append({"threshold_kind": "fixed (DEFAULT_LOCAL_NOVELTY)",
                 "threshold": DEFAULT_LOCAL_NOVELTY.threshold, "n": 0})
    for r in rows:
        th = r["threshold"]
        sf, sd = (sf1, sd1) if r.get("previous") else (sf_new, sd_new)
        r["familiar_flagged"] = int((sf > th).sum())
        r["familiar"] = len(sf)
        r["familiar_wilson"] = _wilson(int((sf > th).sum()), len(sf))
        r["distractors_flagged"] = int((sd > th).sum())
        r["distractors"] = len(sd)
        r["distractors_wilson"] = _wilson(int((sd > th).sum()), len(sd))
        r["flagged_familiar"] = [names_real[i - len(fl)] for i, v in zip(fam, sf, strict=True)
                                 if v > th]
        r["missed"] = [names_real[i - len(fl)] for i, v in zip(dis, sd, strict=True) if v <= th]
    return {"demos": len(fl), "rows": rows}


def novelty_seed_composition(feats_real: list, labels_real: list[str], names_real: list[str],
                             sizes: tuple[int, ...] = (3, 5, 10)) -> dict:
    """Would a denser seed library fix its false-novel real queries? seed_data/generate.py's
    members per category (PER_CATEGORY, 3 shipped) raised to each of ``sizes``: the first
    ``n`` of ``family_instances(category, n, seed=SEED)`` (the shipped library is the prefix
    n = 3), written and read back as PLY as the generator does, scored like
    novelty_seed_library (fixed threshold and the library's own calibration)."""
    import importlib.util

    from graspcore.datasets.families import CATEGORIES, family_instances
    from graspcore.mesh_io import export_mesh
    from graspcore.novelty import (
        DEFAULT_LOCAL_NOVELTY,
        PREVIOUS_LOCAL_NOVELTY,
        calibrate_library,
        ranked_neighbours,
    )
    from graspcore.rerank import compute_features, stack_features

    spec = importlib.util.spec_from_file_location("seed_generate",
                                                  ROOT / "seed_data" / "generate.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    top = max(sizes)
    lib: list[tuple[str, int, object]] = []
    for c in CATEGORIES:
        for i, o in enumerate(family_instances(c, top, seed=gen.SEED,
                                               resolution=gen.RESOLUTION)):
            lib.append((c, i, compute_features(load_mesh(export_mesh(o.mesh(), "ply"), "ply"))))
    rows = []
    for n in sizes:
        sel = [x for x in lib if x[1] < n]
        fl, cl = [x[2] for x in sel], [x[0] for x in sel]
        m, fam, dis, sf, sd = _library_scores(fl, cl, feats_real, labels_real)
        _, _, _, sf1, sd1 = _library_scores(fl, cl, feats_real, labels_real,
                                            PREVIOUS_LOCAL_NOVELTY.radius_weight)
        labs, li = cl + list(labels_real), np.arange(len(fl))
        cal = calibrate_library(cl, ranked_neighbours(stack_features(fl)))
        nn = sum(labs[int(li[np.argmin(m[i, li])])] == labs[i] for i in fam)
        row = {"per_category": n, "demos": len(fl), "nn_correct": int(nn), "familiar": len(fam),
               "calibration": cal.to_json(), "thresholds": {}}
        for kind, th, f_, d_ in (
                ("previous", PREVIOUS_LOCAL_NOVELTY.threshold, sf1, sd1),
                ("fixed", DEFAULT_LOCAL_NOVELTY.threshold, sf, sd),
                ("library", cal.threshold, sf, sd)):
            sf_, sd_ = f_, d_
            row["thresholds"][kind] = {
                "threshold": th, "familiar_flagged": int((sf_ > th).sum()),
                "distractors_flagged": int((sd_ > th).sum()), "distractors": len(sd_),
                "flagged_familiar": [names_real[i - len(fl)] for i, v in zip(fam, sf_,
                                                                             strict=True)
                                     if v > th]}
        rows.append(row)
    return {"rows": rows}


def novelty_seed_composition_markdown(n: dict) -> list[str]:
    if not n:
        return []
    out = ["**Seed library composition: more generated demos per category** (seed_data/"
           "generate.py's PER_CATEGORY raised; the first n of family_instances(category, n, "
           "seed=2007), so n = 3 is the shipped library; the 19 real meshes of its categories "
           "and the 11 real distractors against it; NN = the best demo is of the query's "
           "category)", "",
           "| per category | demos | real NN | threshold | value | in-category flagged | "
           "distractors flagged | in-category flagged |", "|---|---|---|---|---|---|---|---|"]
    for r in n["rows"]:
        for kind, t in r["thresholds"].items():
            label = {"previous": "before: fixed 0.748, radius weight 1",
                     "fixed": "fixed (DEFAULT_LOCAL_NOVELTY)"}.get(
                kind, f"library ({r['calibration']['method']}, {r['calibration']['n']} scores)")
            fw = _wilson(t["familiar_flagged"], r["familiar"])
            out.append(f"| {r['per_category']} | {r['demos']} | {r['nn_correct']}/"
                       f"{r['familiar']} | {label} | {t['threshold']:.3f} | "
                       f"{t['familiar_flagged']}/{r['familiar']} [{fw[0]:.1%}, {fw[1]:.1%}] | "
                       f"{t['distractors_flagged']}/{t['distractors']} | "
                       f"{', '.join(t['flagged_familiar']) or '-'} |")
    return out + [""]


def novelty_seed_markdown(n: dict) -> list[str]:
    if not n:
        return []
    out = [f"**Novelty as the service ships: the per-library threshold on seed_data/library** "
           f"({n['demos']} generated household demos, 3 per category; real meshes of its "
           "categories and the 11 real distractors, each against the whole seed library; 95 % "
           "Wilson intervals)", "",
           "| threshold | value | calibrated on | in-category flagged | distractors flagged | "
           "in-category flagged | distractors missed |", "|---|---|---|---|---|---|---|"]
    for r in n["rows"]:
        fw, dw = r["familiar_wilson"], r["distractors_wilson"]
        kind = r["threshold_kind"] + (f" ({r['method']}, min_n {r['min_n']})"
                                       if "method" in r else "")
        out.append(f"| {kind} | {r['threshold']:.3f} | {r['n']} scores | "
                   f"{r['familiar_flagged']}/{r['familiar']} [{fw[0]:.1%}, {fw[1]:.1%}] | "
                   f"{r['distractors_flagged']}/{r['distractors']} [{dw[0]:.1%}, {dw[1]:.1%}] | "
                   f"{', '.join(r['flagged_familiar']) or '-'} | "
                   f"{', '.join(r['missed']) or '-'} |")
    return out + [""]


def _synthetic_rows(base: list, pick: np.ndarray, rng: np.random.Generator
                    ) -> dict[str, np.ndarray]:
    """Stored feature columns for ``len(pick)`` synthetic demos: the features of ``base[pick]``
    with noise (the rows calibration_times and combined_times time the ranking over)."""
    n = len(pick)
    sh = np.stack([f.sh for f in base])[pick]
    st = np.stack([f.stats for f in base])[pick]
    sil = np.stack([f.silhouettes for f in base])[pick]
    return {"sh": np.abs(sh + rng.normal(0, 0.02, (n, sh.shape[1]))).astype(np.float32),
            "stats": np.abs(st * np.exp(rng.normal(0, 0.1, (n, st.shape[1])))
                            ).astype(np.float32),
            "silhouettes": np.abs(sil + rng.normal(0, 0.5, (n, *sil.shape[1:]))
                                  ).astype(np.float32)}


def calibration_times(ns: tuple[int, ...] = (1_000, 10_000, 100_000)) -> list[dict]:
    """Seconds of the service's per-library novelty calibration
    (graspcore.novelty.calibrate_library: two rankings for each of at most 200 demos), once per
    library version, on the synthetic rows of combined_times."""
    from graspcore.novelty import CALIBRATION_LIMIT, calibrate_library, ranked_neighbours
    from graspcore.rerank import compute_features

    rng = np.random.default_rng(1)
    items = family_meshes(1, seed=5)
    base = [compute_features(mm) for _, mm in items]
    cats0 = [c for c, _ in items]
    rows = []
    for n in ns:
        pick = rng.integers(0, len(base), n)
        stored = _synthetic_rows(base, pick, rng)
        t, c = time.perf_counter(), time.process_time()
        cal = calibrate_library([cats0[i] for i in pick], ranked_neighbours(stored))
        rows.append({"stored": n, "wall_s": time.perf_counter() - t,
                     "cpu_s": time.process_time() - c, "n": cal.n, "limit": CALIBRATION_LIMIT,
                     "method": cal.method})
    return rows


def combined_times(queries: int) -> list[dict]:
    """Seconds per query of the combined ranking over 1k/10k/100k stored demos (synthetic rows:
    real features with noise), stage 1 over every row and stage 2 over the top 10; the default
    rule and the previous one (stage 2 over the whole shortlist) alternated query by query,
    each going first every other query."""
    from graspcore.rerank import DEFAULT_RULE, FULL_SHORTLIST_RULE, compute_features, rank

    rng = np.random.default_rng(0)
    base = [compute_features(m) for _, m in family_meshes(1, seed=5)]
    rows = []
    for n in (1_000, 10_000, 100_000):
        pick = rng.integers(0, len(base), n)
        stored = _synthetic_rows(base, pick, rng)
        ids = list(range(n))
        t1, t2, tot, cpu, prev = [], [], [], [], []
        for j in range(queries):
            q = base[j % len(base)]
            for arm in ((0, 1) if j % 2 == 0 else (1, 0)):  # who goes first alternates
                if arm == 0:
                    t, c = time.perf_counter(), time.process_time()
                    r = rank(q, ids, stored, DEFAULT_RULE, k=10)
                    tot.append(time.perf_counter() - t)
                    cpu.append(time.process_time() - c)
                    t1.append(r.timings["stage1"])
                    t2.append(r.timings["stage2"])
                else:
                    t = time.perf_counter()
                    rank(q, ids, stored, FULL_SHORTLIST_RULE, k=10)
                    prev.append(time.perf_counter() - t)
        rows.append({"stored": n, "total_median_ms": 1e3 * float(np.median(tot)),
                     "total_p95_ms": 1e3 * float(np.percentile(tot, 95)),
                     "cpu_median_ms": 1e3 * float(np.median(cpu)),
                     "stage1_median_ms": 1e3 * float(np.median(t1)),
                     "stage2_median_ms": 1e3 * float(np.median(t2)),
                     "previous_median_ms": 1e3 * float(np.median(prev)),
                     "previous_p95_ms": 1e3 * float(np.percentile(prev, 95))})
    return rows


def novelty_library_markdown(n: dict) -> list[str]:
    def cell(r: dict, kind: str) -> str:
        if r["familiar" if kind == "fp" else "novel"] == 0:
            return "-"
        if kind == "fp":
            lo, hi = r["false_novel_wilson"]
            return (f"{r['false_novel']}/{r['familiar']} = {r['false_novel_rate']:.1%} "
                    f"[{lo:.1%}, {hi:.1%}] (<= {r['false_novel_upper95']:.1%})")
        lo, hi = r["flagged_novel_wilson"]
        return (f"{r['missed_novel']}/{r['novel']} = {r['missed_novel_rate']:.1%} (flagged "
                f"[{lo:.1%}, {hi:.1%}])")

    out = []
    for key, title in (("library", "the larger library: 20 non-distractor real meshes + 50 "
                                   "household-family instances (categories merged by name)"),
                       ("real_only", "the real-only library (20 non-distractor real meshes; "
                                     "the earlier evaluation)")):
        e = n[key]
        out += [f"**Novelty, local score, on {title}** ({e['queries']} in-category queries "
                f"each against the library without it, {e['distractors']} real distractors; "
                "false-novel = in-category flagged, with the two-sided 95 % Wilson interval "
                "and the one-sided 95 % Clopper-Pearson upper bound; missed-novel = "
                "distractors not flagged, with the Wilson interval of the flagged rate)", "",
                "| threshold | false-novel, all | false-novel, real queries | false-novel, "
                "household queries | missed-novel | in-category flagged | distractors missed "
                "| fold thresholds |", "|---|---|---|---|---|---|---|---|"]
        for name, r in e["methods"].items():
            a = r["all"]
            out.append(f"| {name} | {cell(a, 'fp')} | {cell(r['real'], 'fp')} | "
                       f"{cell(r['household'], 'fp')} | {cell(a, 'miss')} | "
                       f"{', '.join(a['flagged_familiar']) or '-'} | "
                       f"{', '.join(a['missed']) or '-'} | "
                       f"{', '.join(str(t) for t in a['fold_thresholds'])} |")
        fo = e["fit_on_all"]
        out += ["", f"Conformal threshold fitted on the whole library: {fo['conformal']:.3f} "
                f"({fo['calibration_scores']} leave-one-out scores; inf = fewer than "
                f"(1 - alpha) / alpha = {(1 - n['alpha']) / n['alpha']:.0f} familiar demos, "
                "too few to promise alpha).", ""]
    out += novelty_seed_markdown(n.get("seed_library", {}))
    out += novelty_seed_composition_markdown(n.get("seed_composition", {}))
    v = n.get("variants")
    if v:
        def w(r: dict, key: str, tot: str, ci: str) -> str:
            if r[tot] == 0:
                return "-"
            lo, hi = r[ci]
            return f"{r[key]}/{r[tot]} = {r[key] / r[tot]:.1%} [{lo:.1%}, {hi:.1%}]"

        out += ["**Novelty scores compared** (larger library; in-category queries against the "
                "library without them, real distractors against the whole library; rates with "
                "two-sided 95 % Wilson intervals; Youden = threshold fitted on the other folds' "
                "queries and distractors, conformal = alpha "
                f"{n['alpha']:g} over the library's own leave-one-out scores of the same score "
                "without the held-out category; nested = in each fold the score with the best "
                "Youden J on the other folds)", "",
                "| score | threshold | false-novel, all | false-novel, real | distractors "
                "flagged | in-category flagged |", "|---|---|---|---|---|---|"]
        for kind, row in v["rows"].items():
            label = (f"{kind}: {v['about'][kind]}" if kind in v["about"]
                     else f"nested (chose {', '.join(row['chosen'])})")
            for th in ("youden", "conformal"):
                r = row[th]
                fp = ("false_novel", "familiar", "false_novel_wilson")
                out.append(f"| {label} | {th} | {w(r['all'], *fp)} | {w(r['real'], *fp)} | "
                           f"{w(r['all'], 'flagged', 'novel', 'flagged_wilson')} | "
                           f"{', '.join(r['flagged_familiar']) or '-'} |")
        g = v.get("graspit_glass")
        if g:
            out += ["", f"The one real in-category query every score flags, glass/graspit_glass "
                    f"(an 18 cm straight tumbler; the library's other glasses are goblets): its "
                    f"best demo {g['best']} scores {g['score']:.3f}, above every other library "
                    f"demo's own nearest-neighbour score (max {g['library_nn_max_others']:.3f}, "
                    f"95th percentile {g['library_nn_q95_others']:.3f}), while that demo's own "
                    f"radius is {g['best_radius']:.3f}. Rank of its score among the "
                    f"{v['rows']['diff1']['youden']['all']['familiar']} in-category queries "
                    "(1 = most novel) and distractors scoring below it: "
                    + ", ".join(f"{k} {g['rank_among_familiar'][k]} / "
                                f"{g['distractors_below'][k]}" for k in v["about"]) + "."]
        out.append("")
    h = n["held_out_category"]
    out += [f"Members of each category queried against the larger library without their "
            f"category (a kind it lacks, often near one it has): {h['flagged_conformal']}/"
            f"{h['members']} flagged by the conformal threshold, {h['flagged_fixed']}/"
            f"{h['members']} by the fixed one; per category (conformal): "
            + ", ".join(f"{k} {v}" for k, v in h["per_category"].items())
            + f". The full-matrix local score's best candidate differs from the two-stage "
            f"ranking's for {n['best_differs_from_two_stage']} queries.", ""]
    return out


def combined_markdown(res: dict) -> list[str]:
    c = res["combined"]
    fr = c["fitted_rule"]
    out = ["### Combined two-stage retrieval (issue 20)", "",
           "Rule (graspcore.rerank): score = d_sh / s_sh + sum_t w_t d_t / s_t. Previous "
           "rule: stage 1 ranks every stored demo by SH + size, stage 2 adds the light-field "
           "silhouette distance for the top 10. Default rule now: the same weights, but the "
           "size term is added in stage 2 with the silhouettes, so stage 1 is SH alone and "
           "size only re-orders its top 10 -- and (stage2_ratio, new) only those of its top 10 "
           "whose SH score is at most "
           f"{c['default_rule'].get('stage2_ratio', float('inf')):g} times the best's; the "
           "rest keep their SH order. Weights searched in {0, 0.5, 1, 2} "
           f"for {', '.join(SIGNALS)}. LOCO = each category's queries scored with weights fitted "
           "without that category (in the real and the household set alike). Fitted on all of "
           f"real + household: weights {fr['weights']}, scales "
           f"{ {k: round(v, 4) for k, v in fr['scales'].items()} } (graspcore.rerank.DEFAULT_RULE"
           f": {c['default_rule']['weights']}, stage 2: {c['default_rule']['stage2']}).", ""]
    titles = {"real": "Real meshes (../shared/meshes)",
              "household": "Household families (graspcore.datasets.families, 5 per category)",
              "generated_upright": "Generated primitive families, upright (never fitted on)",
              "generated_rotated": "Generated primitive families, rotated (never fitted on)"}
    for key, table in c["tables"].items():
        out += [f"**{titles.get(key, key)}**", "", "| ranking | NN | first tier | second tier "
                "| queries |", "|---|---|---|---|---|"]
        for name, r in table.items():
            if name.startswith("_"):
                continue
            out.append(f"| {name} | {r['nn']:.1%} | {r['first_tier']:.1%} | "
                       f"{r['second_tier']:.1%} | {r['queries']} |")
        fr_ = table["_first_same_category_rank"]
        out += ["", f"Mean rank of the first same-category candidate (proxy for fallback "
                f"attempts): SH {fr_['sh']:.2f}, previous rule (size in stage 1) "
                f"{fr_['combined_previous']:.2f}, size in stage 2 over the whole shortlist "
                f"{fr_.get('combined_full_shortlist', float('nan')):.2f}, default rule "
                f"{fr_['combined_default']:.2f}.", ""]
    old = "combined, size in stage 1 (previous rule; LOCO)"
    if "real" in c["tables"] and old in c["tables"]["real"]:
        out += ["LOCO weights per held-out category (real): "
                + "; ".join(f"{k}: {v}" for k, v in
                            c["tables"]["real"][old]["fold_weights"].items()), ""]
    if c.get("placement_folds"):
        out += ["Placement of the size term chosen per held-out category (graspcore.crossval."
                "choose_stage2: the weights fitted on real + household without the category, "
                "then the placement with the best mean objective (NN + first tier) / 2 over "
                "the other categories of all four sets; objectives: size in stage 1 / in "
                "stage 2):", ""]
        for key, folds in c["placement_folds"].items():
            n2 = sum("size" in f["stage2"] for f in folds.values())
            out.append(f"- {key}: stage 2 in {n2}/{len(folds)} folds; " + ", ".join(
                f"{cat} {f['objectives'][0]:.3f} / {f['objectives'][1]:.3f}"
                for cat, f in folds.items()))
        out.append("")
    if c.get("ratio_folds"):
        out += ["Stage-2 ratio chosen per held-out category (choose_stage2 over the placements x "
                f"ratios {list(STAGE2_RATIOS)}, the same weights and objective; the first of "
                "equal objectives):", ""]
        for key, folds in c["ratio_folds"].items():
            got: dict[str, int] = {}
            for f in folds.values():
                k = f"{'size in stage 2' if 'size' in f['stage2'] else 'size in stage 1'}, " \
                    f"ratio {f['ratio']:g}"
                got[k] = got.get(k, 0) + 1
            out.append(f"- {key}: " + ", ".join(f"{k} in {v}/{len(folds)} folds"
                                                for k, v in got.items()))
        out.append("")
    if "novelty" in c:
        n = c["novelty"]
        out += [f"**Novelty** ({n['in_category']} in-category queries against the 20 "
                f"non-distractor real meshes, {n['distractors']} distractors; threshold and "
                "weights chosen leaving out each category / each distractor in turn)", "",
                "| score | distractors flagged (TPR) | in-category flagged (FPR) | in-category "
                "flagged | distractors missed |", "|---|---|---|---|---|"]
        for name, r in n.items():
            if isinstance(r, dict) and "tpr" in r:
                out.append(f"| {name} | {r['tpr']:.1%} | {r['fpr']:.1%} | "
                           f"{', '.join(r['in_category_flagged']) or '-'} | "
                           f"{', '.join(r['distractors_missed']) or '-'} |")
        out.append("")
    if "novelty_radius" in c:
        out += novelty_radius_markdown(c["novelty_radius"])
    if "novelty_library" in c:
        out += novelty_library_markdown(c["novelty_library"])
    if "query_feature_ms" in c:
        q = c["query_feature_ms"]
        out += [f"Per-query feature cost (median over the real meshes, wall ms on the shared "
                f"machine; computed once per stored demo, and once per query): SH "
                f"{q['sh']:.0f}, shape stats {q['stats']:.0f}, silhouettes "
                f"{q['silhouettes']:.0f}.", ""]
    out += ["**Seconds per query of the combined ranking** (features of the query given; "
            "stage 1 over every stored row, stage 2 over the top 10; wall ms; the default rule "
            "and the previous one (stage 2 over the whole shortlist) alternated query by query "
            "in the same run, each first every other query)", "",
            "| stored | default: total median (CPU) | p95 | stage 1 median | stage 2 median | "
            "previous (whole shortlist): median | p95 |", "|---|---|---|---|---|---|---|"]
    for r in res["combined_times"]:
        out.append(f"| {r['stored']} | {r['total_median_ms']:.2f} ({r['cpu_median_ms']:.2f}) | "
                   f"{r['total_p95_ms']:.2f} | "
                   f"{r['stage1_median_ms']:.2f} | {r['stage2_median_ms']:.2f} | "
                   f"{r['previous_median_ms']:.2f} | {r['previous_p95_ms']:.2f} |")
    if res.get("calibration_times"):
        out += ["", "**The service's novelty calibration** (graspcore.novelty.calibrate_library, "
                "once per library version, at the first novelty check after a change; POST "
                "/demos only invalidates it)", "",
                "| stored | wall s (CPU s) | calibration scores |", "|---|---|---|"]
        for r in res["calibration_times"]:
            out.append(f"| {r['stored']} | {r['wall_s']:.2f} ({r['cpu_s']:.2f}) | "
                       f"{r['n']} (limit {r['limit']}; {r['method']}) |")
    return out + [""]


# -- output -------------------------------------------------------------------------------------
def quality_table(title: str, q: dict) -> list[str]:
    lines = [f"**{title}**", "", "| descriptor | NN | first tier | second tier | queries |"
             " s/mesh |", "|---|---|---|---|---|---|"]
    for name, r in q.items():
        lines.append(f"| {name} | {r['nn']:.1%} | {r['first_tier']:.1%} | "
                     f"{r['second_tier']:.1%} | {r['queries']} | {r['seconds_per_mesh']:.3f} |")
    return lines + [""]


def markdown(res: dict, command: str) -> str:
    m = res["machine"]
    out = ["## Shape retrieval (bench/retrieval.py)", "",
           f"Date {m['date_utc']}; {m['platform']}; Python {m['python']}; CPU {m['cpu']}, "
           f"{m['cores']} cores (shared with other jobs: load average {m['loadavg_start']} at "
           f"start, {m['loadavg_end']} at end).", "", f"Command: `{command}`", "",
           "### Seconds per descriptor (torus meshes; median of repeats)", "",
           "Wall seconds, and in brackets the process CPU seconds (all single-threaded, so CPU "
           "time is what one idle core would take; wall time includes waiting for the shared "
           "CPU).", "",
           "| faces | SH subvoxel (default) | SH voxel (reference) | D2 | bbox | SH stages, wall "
           "(rasterise / distance / spheres / harmonics, ms) |", "|---|---|---|---|---|---|"]

    def cell(x: dict, digits: int = 4) -> str:
        return f"{x['median_s']:.{digits}f} ({x['cpu_median_s']:.{digits}f})"

    for r in res["descriptor_seconds"]:
        st = r["sh_subvoxel"]["stages_median_s"]
        out.append(f"| {r['faces']} | {cell(r['sh_subvoxel'])} | {cell(r['sh_voxel'])} | "
                   f"{cell(r['d2'])} | {cell(r['bbox'], 5)} | "
                   + " / ".join(f"{1e3 * v:.1f}" for v in st.values()) + " |")
    out += ["", "### Top-10 query latency (DemoIndex vs naive numpy brute force)", "",
            "| stored | DemoIndex median ms (CPU) | p95 ms | naive median ms (CPU) | p95 ms "
            "| same top-10 |", "|---|---|---|---|---|---|"]
    for r in res["query_latency"]:
        out.append(f"| {r['stored']} | {r['index_median_ms']:.2f} "
                   f"({r['index_cpu_median_ms']:.2f}) | {r['index_p95_ms']:.2f} | "
                   f"{r['naive_median_ms']:.2f} ({r['naive_cpu_median_ms']:.2f}) | "
                   f"{r['naive_p95_ms']:.2f} | {r['same_top10_as_naive']:.0%} |")
    out += ["", "### Retrieval quality (Princeton Shape Benchmark measures)", ""]
    for key, title in (("generated_upright", "Generated primitive families, upright"),
                       ("generated_rotated", "Generated primitive families, randomly rotated"),
                       ("household", "Household families (graspcore.datasets.families)"),
                       ("real", "Real meshes (/work/shared/meshes)")):
        if key in res["quality"]:
            out += quality_table(f"{title} — {res['quality'][key]['_about']}",
                                 {k: v for k, v in res["quality"][key].items()
                                  if not k.startswith("_")})
    ref = res["reference_values"]
    out += ["### Reference values (issue: Kazhdan's ShapeSPH on trimesh meshes)", "",
            "| quantity | ShapeSPH (issue) | subvoxel (default) | voxel (reference EDT) |",
            "|---|---|---|---|"]
    quoted = {"sphere_band0": ">= 0.999", "sphere_peak_radius": "16", "box_band0": "~0.85",
              "box_band4": "~0.12", "box_odd": "~0", "box_vs_sphere": "~0.47",
              "box_vs_cuboid": "~0.77", "cuboid_vs_rotated": "~0.06"}
    for k, q in quoted.items():
        a, b = ref["subvoxel"][k], ref["voxel"][k]
        fmt = (lambda v: str(v)) if isinstance(a, int) else (lambda v: f"{v:.4f}")
        out.append(f"| {k} | {q} | {fmt(a)} | {fmt(b)} |")
    out.append("")
    inv = res["invariance"]
    out += ["### Rotation invariance (random rotation of each generated instance)", "",
            "| SH distance mode | median distance between objects | rotation distance mean | "
            "max | max / median |", "|---|---|---|---|---|"]
    for mode, r in inv.items():
        out.append(f"| {mode} | {r['median_between']:.3f} | {r['rotation_mean']:.4f} | "
                   f"{r['rotation_max']:.4f} | {r['max_over_median']:.3f} |")
    if "combined" in res:
        out += [""] + combined_markdown(res)
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and instances")
    ap.add_argument("--write-results", action="store_true",
                    help="also write bench/results/retrieval.md")
    ap.add_argument("--combined-only", action="store_true",
                    help="run only the combined two-stage section (issue 20); with "
                         "--write-results it replaces that section of bench/results/retrieval.md")
    args = ap.parse_args()
    repeats, queries, per_family = (3, 50, 5) if args.quick else (7, 200, 10)
    res: dict = {"machine": machine()}
    print(f"machine: {res['machine']}")
    command = "/work/venv/bin/python bench/retrieval.py" + (" --quick" if args.quick else "") \
        + (" --write-results" if args.write_results else "") \
        + (" --combined-only" if args.combined_only else "")
    res["combined"] = combined_quality(per_family)
    res["combined_times"] = combined_times(20 if args.quick else 50)
    res["calibration_times"] = calibration_times((1_000, 10_000) if args.quick
                                                 else (1_000, 10_000, 100_000))
    if args.combined_only:
        res["machine"]["loadavg_end"] = list(os.getloadavg())
        m = res["machine"]
        section = combined_markdown(res)
        section.insert(2, f"Run: {m['date_utc']}; CPU {m['cpu']}, {m['cores']} cores shared "
                       f"(load average {m['loadavg_start']} at start, {m['loadavg_end']} at end)"
                       f"; command `{command}`.")
        section.insert(3, "")
        md = "\n".join(section) + "\n"
        print(md)
        out = ROOT / "bench" / "out"
        out.mkdir(parents=True, exist_ok=True)
        (out / "retrieval_combined.json").write_text(json.dumps(res, indent=2, default=str))
        if args.write_results:
            path = ROOT / "bench" / "results" / "retrieval.md"
            old = path.read_text() if path.exists() else ""
            head = old.split("### Combined two-stage retrieval (issue 20)")[0].rstrip("\n")
            path.write_text((head + "\n\n" if head else "") + md)
        return

    res["descriptor_seconds"] = descriptor_times(repeats)
    res["query_latency"] = query_times(queries)

    res["quality"] = {}
    for rotate, key in ((False, "generated_upright"), (True, "generated_rotated")):
        meshes, labels = generated_set(per_family, rotate)
        q = quality(meshes, labels, np.arange(len(meshes)))
        q["_about"] = f"{len(set(labels))} families x {per_family}, every model a query"
        res["quality"][key] = q
    meshes, labels = household_set(max(4, per_family // 2))
    q = quality(meshes, labels, np.arange(len(meshes)))
    q["_about"] = f"{len(set(labels))} categories x {max(4, per_family // 2)}"
    res["quality"]["household"] = q
    real = real_set()
    if real is not None:
        meshes, labels, names, queries_idx = real
        q = quality(meshes, labels, queries_idx,
                    extra={"bbox extents (metres, not scale invariant)": (bbox_metres, l2)})
        q["_about"] = (f"{len(meshes)} meshes; queries = the {len(queries_idx)} models of the "
                       "categories with >= 2 models; 'distractor' files, can, flask and hat stay "
                       "in the database, each its own class, never queries")
        q["_names"] = names
        res["quality"]["real"] = q
    res["invariance"] = invariance(max(2, per_family // 4))
    res["reference_values"] = reference_values()
    res["machine"]["loadavg_end"] = list(os.getloadavg())

    md = markdown(res, command)
    print(md)
    out = ROOT / "bench" / "out"
    out.mkdir(parents=True, exist_ok=True)
    (out / "retrieval.json").write_text(json.dumps(res, indent=2, default=str))
    if args.write_results:
        (ROOT / "bench" / "results").mkdir(parents=True, exist_ok=True)
        (ROOT / "bench" / "results" / "retrieval.md").write_text(md)


if __name__ == "__main__":
    main()
