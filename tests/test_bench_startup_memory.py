"""The `startup_s` and `bridge_rss_growth_mb_per_hour` benchmarks: their arithmetic, and one
short measurement of each through real processes."""

from __future__ import annotations

import pytest

import harness
from swarm.tools.bench.bridge_rss import fit_slope, measure
from swarm.tools.bench.importtime import parse, summary


def test_the_slope_is_a_least_squares_fit_with_its_standard_error():
    line = [(t, 2.0 + 0.5 * t) for t in range(10)]
    assert fit_slope(line) == pytest.approx((0.5, 0.0), abs=1e-12)
    noisy = [(t, 0.5 * t + (0.1 if t % 2 else -0.1)) for t in range(10)]
    slope, error = fit_slope(noisy)
    assert slope == pytest.approx(0.5, abs=0.03) and 0 < error < 0.03
    with pytest.raises(ValueError):
        fit_slope(line[:2])


def test_importtime_lines_give_the_modules_and_the_total():
    lines = [
        "import time: self [us] | cumulative | imported package",
        "import time:       100 |        100 |   zenoh._ext",
        "import time:       300 |        400 | zenoh",
        "some other output",
        "import time:      1000 |       1000 | numba",
    ]
    imports = parse(lines)
    assert [(i.name, i.depth) for i in imports] == [("zenoh._ext", 1), ("zenoh", 0), ("numba", 0)]
    assert summary(imports) == {
        "import_ms": 1.4,
        "modules": 3,
        "top_ms": {"numba": 1.0, "zenoh": 0.4},
    }


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(180)
def test_swarm_up_is_timed_to_the_plants_first_state(tmp_path):
    from swarm.tools.bench.startup import up_to_first_step

    run = up_to_first_step(tmp_path, 0, config=harness.CONFIGS / "triangle.yaml")
    assert run["first_state_t"] == pytest.approx(1 / 200.0)  # the first plant step's sample
    assert 0 < run["up_s"] < run["up_total_s"]


@pytest.mark.slow
@pytest.mark.network
@pytest.mark.timeout(180)
def test_the_bridges_resident_memory_is_sampled_and_fitted():
    spec = {"config": harness.CONFIGS / "triangle.yaml", "lockstep": True, "hosts": 1}
    row = measure("triangle", warmup=1.0, window=3.0, spec=spec)
    assert row["samples"] >= 4 and row["window_s"] >= 2.0
    assert 20 < row["rss_mb_window_start"] <= row["rss_mb_max"] < 1000
    assert row["plant_s_in_window"] > 0 and row["control_ticks"] > 0
    assert row["mode"] == "lockstep" and row["hosts"] == 1
