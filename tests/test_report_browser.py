"""The report in a real browser: headless Chromium renders it, the DOM holds the KPI table and the map,
and the page requests nothing from the network (skipped without Chromium; .ci/run installs it)."""

from __future__ import annotations

import json

import pytest

from grid.study.html_report import write_report
from tests import browser
from tests.report_fixtures import area_run_dir

pytestmark = pytest.mark.skipif(browser.chromium() is None, reason="no chromium on PATH (.ci/run installs it)")

#: what the page's DOM holds, read in the browser
PROBE = """JSON.stringify({
  kpiRows: document.querySelectorAll('table#kpis tbody tr').length,
  kpiFirst: document.querySelector('table#kpis tbody tr td') && document.querySelector('table#kpis tbody tr td').textContent,
  map: !!document.querySelector('#map svg'),
  mapWidth: document.querySelector('#map svg') ? document.querySelector('#map svg').getBoundingClientRect().width : 0,
  wells: document.querySelectorAll('#map svg [id^="well-"]').length,
  buildings: Array.from(document.querySelectorAll('#map svg [id^="building-"]')).map(e => e.id.slice(9)),
  images: Array.from(document.images).filter(i => i.complete && i.naturalWidth > 0).length,
  field: !!document.querySelector('#map svg image'),
})"""

LOCAL = ("file:", "data:", "about:", "blob:")


def test_the_report_renders_in_chromium_without_a_network_request(tmp_path):
    run = area_run_dir(tmp_path / "run")
    report = write_report(run, tmp_path / "report.html")
    page = browser.render(report.resolve().as_uri(), PROBE)
    (tmp_path / "report.png").write_bytes(page.png)
    dom = json.loads(page.value)
    assert not browser.is_blank(page.png)
    assert dom["kpiRows"] >= 10 and dom["kpiFirst"] == "periods simulated"
    assert dom["map"] and dom["mapWidth"] > 500 and dom["field"]
    assert dom["wells"] == 6 and dom["buildings"] == [f"B{i:02d}" for i in range(1, 26)]
    assert dom["images"] >= 2  # the KPI figure and the colour scale decoded from data: URIs
    assert page.requests and page.requests[0] == report.resolve().as_uri()
    assert [u for u in page.requests if not u.startswith(LOCAL)] == []


def test_the_request_check_sees_a_request(tmp_path):
    """The control: a page that fetches from another host is caught (port 9 on loopback: nothing answers)."""
    page_file = tmp_path / "control.html"
    page_file.write_text('<html><body><p>control</p><img src="http://127.0.0.1:9/x.png"></body></html>')
    page = browser.render(page_file.as_uri(), "document.body.textContent")
    assert "control" in page.value
    assert [u for u in page.requests if not u.startswith(LOCAL)] == ["http://127.0.0.1:9/x.png"]


@pytest.mark.processes
def test_the_report_of_a_real_run_renders_in_chromium(tmp_path, smoke_run_once):
    """`grid run smoke` (3 buildings, 8 weeks, real processes) and its report in the browser."""
    assert smoke_run_once.rc == 0, smoke_run_once.stdout[-3000:]
    report = write_report(smoke_run_once.out, tmp_path / "smoke.html")
    page = browser.render(report.resolve().as_uri(), PROBE)
    dom = json.loads(page.value)
    sites = json.loads((smoke_run_once.out / "scenario.json").read_text())["sites"]
    assert not browser.is_blank(page.png)
    assert dom["kpiRows"] >= 10 and dom["map"] and dom["wells"] == 2 * len(sites)
    assert dom["buildings"] == [s["building_id"] for s in sites]
    assert [u for u in page.requests if not u.startswith(LOCAL)] == []
