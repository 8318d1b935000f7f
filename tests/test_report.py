"""grid report: one self-contained HTML page of a run or a study."""

from __future__ import annotations

import re

import pytest

from grid.cli.main import main
from grid.errors import ConfigError
from grid.study.html_report import write_report
from tests.report_fixtures import area_run_dir, fig5_study_dir

#: an attribute that would make the browser fetch something (the SVG namespace is a name, not a request)
FETCHING = re.compile(r"""(?:src|href|action|poster|data)\s*=\s*["']?(?:https?:|//|ws)""", re.I)


def test_a_run_report_holds_the_map_the_tables_and_every_building_and_is_self_contained(tmp_path, capsys):
    run = area_run_dir(tmp_path / "run")
    out = tmp_path / "report.html"
    assert main(["report", str(run), "--out", str(out)]) == 0
    assert f"report: {out}" in capsys.readouterr().out
    html = out.read_text()
    assert 'id="map"' in html and "<svg" in html and 'id="kpis"' in html and 'id="wells"' in html
    for i in range(1, 26):  # each building by its id, in the map and in the table
        assert f'id="building-B{i:02d}"' in html and f"<td>B{i:02d}</td>" in html
    assert 'id="well-B07-warm"' in html and 'id="well-B01-warm"' in html
    assert "EPSG:28992" in html and "120 000" in html  # the area's own coordinates
    assert "data:image/png;base64," in html and "recorded at period 3" in html  # the field and the figure inline
    assert re.search(r"grid run \S*city-block.toml --out run", html) and "grid report run --out report.html" in html
    assert "Hospital (existing ATES)" in html
    assert not FETCHING.search(html), FETCHING.search(html)
    assert "<script" not in html and "@import" not in html and "url(" not in html


def test_a_study_report_holds_the_policies_the_checks_in_words_and_the_experiments(tmp_path):
    study = fig5_study_dir(tmp_path / "study")
    html = write_report(study, tmp_path / "study.html").read_text()
    assert 'id="kpis"' in html and "2.25-admm" in html and "3-off" in html
    # median (range) over the seeds
    assert "12 (11–13)" in html
    # ADMM at d = 2.25 against d = 3 without coordination: (11/6, 13/8) -> median +73 %; the limit 0.5 K held
    assert "With ADMM at d = 2.25, 73 % more wells than d = 3 without coordination" in html
    assert "the limit of 0.5 K held in 2 of 2 seeds" in html
    assert 'id="experiments"' in html and "2.25-admm-s1" in html and 'id="effects"' in html
    assert not FETCHING.search(html)


def test_a_folder_that_is_neither_is_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="RUN_DIR|STUDY_DIR"):
        write_report(tmp_path, tmp_path / "r.html")
    assert main(["report", str(tmp_path)]) == 2
