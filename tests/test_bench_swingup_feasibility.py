"""bench/swingup_feasibility.py: a feasible board is shown feasible, the infeasible example is rejected,
and a board that does not come out as its name expects fails the bench."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import load_bench

DEVICES = Path(__file__).resolve().parent.parent / "config" / "devices"


@pytest.fixture(scope="module")
def bench():
    yield from load_bench("swingup_feasibility.py")


def test_a_feasible_board_passes_and_the_infeasible_example_is_rejected(bench, tmp_path):
    out = tmp_path / "feasibility.json"
    boards = [DEVICES / "virtual_qube_weak_unit.yaml", DEVICES / "virtual_qube_infeasible_example.yaml"]
    assert bench.main(["--devices", *map(str, boards), "--starts", "1", "--json", str(out)]) == 0
    verdicts = json.loads(out.read_text())["verdicts"]
    assert verdicts["virtual_qube_weak_unit"]["feasible"]
    assert not verdicts["virtual_qube_infeasible_example"]["feasible"]
    # what "stops short" means: the largest swing on the infeasible board is far from upright (180 deg)
    rows = [r for r in json.loads(out.read_text())["rows"] if r["board"] == "virtual_qube_infeasible_example"]
    assert max(r["max_swing_deg"] for r in rows) < 150


def test_a_board_that_is_not_as_its_name_says_fails_the_bench(bench, tmp_path):
    renamed = tmp_path / "virtual_qube_infeasible_example_copy.yaml"
    renamed.write_text((DEVICES / "virtual_qube_weak_unit.yaml").read_text())  # feasible, named infeasible
    assert bench.main(["--devices", str(renamed), "--starts", "1", "--json", str(tmp_path / "out.json")]) == 1
