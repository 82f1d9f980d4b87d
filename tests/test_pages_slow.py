"""The demo's and the study's pages in a real browser (slow: a short demo with its tiny study, minutes)."""

from __future__ import annotations

import json

import pytest

from test_view import CHROMIUM, check_page

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")]


def test_demo_and_study_pages_read_well_in_chromium(tmp_path):
    from softtrack.demo import DemoConfig, run_demo
    from softtrack.study.report import write_report

    out = tmp_path / "demo"
    run_demo(DemoConfig(out=out, duration=2.0, soil_segment_s=0.1))
    shots = out / "screenshots"
    demo = check_page(out / "report.html", shots)
    assert "Verdict." in demo["text"] and "windows of one 131 s dance" in demo["text"]
    assert len(demo["videos"]) >= 4  # one per family at least: ground + three soil families
    assert any(link.endswith("study/report.html") for link in demo["links"])
    for sub in ("report_ground.html", "surrogate/report.html", "surrogate_policy/report.html"):
        check_page(out / sub, shots)
    study = check_page(write_report(out / "study"), shots)
    text = study["text"]
    # readable cells: no doubly escaped JSON, no Python repr, no 16-digit floats, the plan's own words
    assert "&quot;" not in text and "{'revision'" not in text and "None tests" not in text
    assert "not that a policy improved" in text
    prereg = json.loads((out / "study" / "preregistration.json").read_text())
    assert prereg["plan_text"].splitlines()[0] in text
    import re

    assert not re.search(r"\d\.\d{10,}", text), re.findall(r"\d\.\d{10,}", text)[:5]
