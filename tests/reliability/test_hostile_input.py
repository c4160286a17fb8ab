"""Hostile and broken input against a real server: every answer a 4xx problem, memory bounded."""

from __future__ import annotations

import httpx

from tests.reliability import corpus, hostile
from tests.reliability.conftest import AUTH, PEAK_RSS_BOUND


def _assert_clean(outcome: hostile.Outcome) -> None:
    assert outcome.violations == [], outcome.violations[:10]
    assert sum(n for s, n in outcome.statuses.items() if s >= 500 or s == 0) == 0


def test_every_hand_made_case_is_a_4xx_problem(server):
    cases = corpus.every_fixed_case(tiny_faces=30_000)  # > the server's 20,000-face limit
    out = hostile.run(server.base, cases, concurrency=2, time_limit=60, headers=AUTH)
    _assert_clean(out)
    assert out.tried == len(cases) and out.accepted_mutants == 0
    assert httpx.get(server.base + "/livez").status_code == 200
    assert server.rss_bytes() < PEAK_RSS_BOUND


def test_generated_corpus_slice_is_all_4xx(server):
    cases = corpus.cases(300, seed=7, tiny_faces=30_000)
    out = hostile.run(server.base, cases, concurrency=2, time_limit=60, headers=AUTH)
    _assert_clean(out)
    assert out.tried == 300
    assert len(out.families) >= 20  # the slice really spans the families
    assert httpx.get(server.base + "/livez").status_code == 200
    assert httpx.get(server.base + "/readyz").status_code == 200
    assert server.peak_rss < PEAK_RSS_BOUND, server.peak_rss
    assert "database is locked" not in server.log()
