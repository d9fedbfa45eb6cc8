"""The pure realism models: config checks, the sensor model's statistics, the plants
against closed forms and fine-step solutions, disturbances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm.formation.config import parse_config
from swarm.formation.dynamics import Disturbance, SingleIntegrator, Unicycle, VelocityLoop
from swarm.formation.errors import ConfigError
from swarm.formation.realism_config import DisturbanceConfig, SensingConfig
from swarm.formation.sensing import SensorModel, frame_errors, sample_ticks
from swarm.tools.flags.overlay import sensing_from_flags

BASE = {"name": "t", "d": 1.0, "K": 20.0, "triangles": [[1, 2, 3]]}


def _errors(**sections) -> list[str]:
    with pytest.raises(ConfigError) as caught:
        parse_config({**BASE, **sections})
    return caught.value.lines


@pytest.mark.parametrize(
    "sections, line",
    [
        (
            {"sensing": {"noise": {"sigma": -0.1}}},
            "sensing.noise.sigma: must be a finite number >= 0",
        ),
        (
            {"sensing": {"noise": {"rel": float("nan")}}},
            "sensing.noise.rel: must be a finite number >= 0",
        ),
        ({"sensing": {"sensor_hz": 100}}, "sensing.sensor_hz: 100 must not exceed rate_hz (50)"),
        ({"sensing": {"outliers": {"p": 1.5}}}, "sensing.outliers.p: must be in [0, 1]"),
        ({"sensing": {"range": 0}}, "sensing: range must be a finite number > 0"),
        ({"sensing": {"nosie": {}}}, "sensing.nosie: unknown key; did you mean 'noise'?"),
        ({"plant": {"model": "unicycle"}}, "plant: unicycle needs l"),
        ({"plant": {"model": "first_order", "tau": -1}}, "plant: tau must be a finite number > 0"),
        (
            {"plant": {"model": "first_order", "tau": 1, "k_v": 2}},
            "plant: k_v is not a parameter of first_order",
        ),
        (
            {"disturbance": {"random_walk": -1}},
            "disturbance.random_walk: must be a finite number >= 0",
        ),
    ],
)
def test_bad_realism_values_are_one_line_naming_the_field(sections, line):
    assert _errors(**sections) == [line]


def test_an_unknown_plant_is_named():
    (line,) = _errors(plant={"model": "boat"})
    assert line.startswith("plant.model: ") and "unicycle" in line


def test_a_sensor_rate_that_would_go_stale_is_an_error():
    (line,) = _errors(sensing={"sensor_hz": 2})
    assert line.startswith("sensing.sensor_hz: ") and "stale_after" in line


def test_without_the_sections_the_config_is_the_ideal_world():
    config = parse_config(BASE)
    assert config.sensing is None and config.plant.is_default and config.disturbance is None


def test_flags_override_the_sensing_section():
    base = SensingConfig.model_validate({"noise": {"sigma": 0.1, "rel": 0.2}, "range": 4.0})
    changed = sensing_from_flags(base, noise=0.01, range_=2.0)
    assert (changed.noise.sigma, changed.noise.rel, changed.range) == (0.01, 0.2, 2.0)
    assert sensing_from_flags(None) is None
    with pytest.raises(ValueError, match="--noise: -1 must be"):
        sensing_from_flags(None, noise=-1.0)


def _model(links: int, seed: int = 3, **config) -> SensorModel:
    return SensorModel(SensingConfig.model_validate(config), links=links, seed=seed)


def test_noise_bias_and_outliers_have_the_configured_statistics():
    links, ticks = 400, 50
    sigma, p, size = 0.05, 0.04, 3.0
    model = _model(
        links, noise={"sigma": sigma}, bias={"offset": [0.1, -0.2]}, outliers={"p": p, "size": size}
    )
    true = np.random.default_rng(0).uniform(-2, 2, (links, 2))
    errors = np.concatenate([model.apply(tick, true)[0] - true for tick in range(ticks)])
    n = len(errors)
    norm = np.hypot(*(errors - [0.1, -0.2]).T)
    outlier = norm > size / 2
    assert abs(outlier.mean() - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert model.outliers == outlier.sum()
    inliers = errors[~outlier]
    assert np.allclose(inliers.mean(axis=0), [0.1, -0.2], atol=4 * sigma / math.sqrt(len(inliers)))
    assert np.allclose(inliers.std(axis=0), sigma, rtol=4 / math.sqrt(2 * len(inliers)))
    assert np.allclose(np.hypot(*errors[outlier].T), size)  # the true vector moved by `size`


def test_noise_grows_with_range():
    links = 20000
    model = _model(links, noise={"sigma": 0.01, "rel": 0.1})
    true = np.zeros((links, 2))
    true[:, 0] = np.where(np.arange(links) % 2 == 0, 1.0, 5.0)
    error = model.apply(0, true)[0] - true
    near, far = error[0::2].std(), error[1::2].std()
    assert near == pytest.approx(0.11, rel=0.05) and far == pytest.approx(0.51, rel=0.05)


def test_per_link_bias_is_constant_and_quantisation_and_range_apply():
    model = _model(50, bias={"offset_sigma": 0.3}, quantization=0.25, range=2.0)
    true = np.column_stack([np.linspace(0, 4, 50), np.zeros(50)])
    first, visible = model.apply(0, true)
    second, _ = model.apply(1, true)
    assert np.array_equal(first, second)  # no noise: the per-link offset is all there is
    assert np.allclose(first / 0.25, np.round(first / 0.25))
    assert np.array_equal(visible, np.hypot(*true.T) <= 2.0)
    assert np.std(model.offsets) > 0.1


def test_draws_depend_on_seed_and_tick_only():
    true = np.ones((10, 2))
    a, b = _model(10, seed=1, noise={"sigma": 1.0}), _model(10, seed=1, noise={"sigma": 1.0})
    b.apply(0, true)  # another history of calls
    assert np.array_equal(a.apply(5, true)[0], b.apply(5, true)[0])
    assert not np.array_equal(a.apply(5, true)[0], a.apply(6, true)[0])
    assert not np.array_equal(
        _model(10, seed=2, noise={"sigma": 1.0}).apply(5, true)[0], a.apply(5, true)[0]
    )
    config = SensingConfig.model_validate({"bias": {"frame_deg": 10, "frame_sigma_deg": 1}})
    assert np.array_equal(frame_errors(config, 4, 7), frame_errors(config, 4, 7))


def test_a_slower_sensor_samples_at_its_own_rate():
    is_sample = sample_ticks(20.0, 50.0)
    assert sum(is_sample(k) for k in range(500)) == 200
    assert all(sample_ticks(None, 50.0)(k) for k in range(10))


# ---- plants ---------------------------------------------------------------------------------


def _fine(f, state, dt, steps=4000):
    """RK4 over dt in `steps` steps of the ODE state' = f(state)."""
    h = dt / steps
    for _ in range(steps):
        k1 = f(state)
        k2 = f(state + 0.5 * h * k1)
        k3 = f(state + 0.5 * h * k2)
        k4 = f(state + h * k3)
        state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return state


def test_first_order_matches_its_closed_form():
    tau, u = 0.3, np.array([[1.0, -2.0]])
    plant = VelocityLoop(np.zeros((1, 2)), k=1 / tau, name="first_order")
    for _ in range(200):
        plant.step(u, 0.005)
    t = 1.0
    assert plant.v == pytest.approx(u * (1 - math.exp(-t / tau)), abs=1e-12)
    assert plant.p == pytest.approx(u * (t - tau * (1 - math.exp(-t / tau))), abs=1e-12)


def test_double_integrator_with_its_limit_matches_a_fine_step_solution():
    k, a_max = 8.0, 3.0
    u = np.array([[2.0, 1.0], [0.05, 0.0]])  # the first saturates, the second does not

    def f(x):  # x = [px, py, vx, vy] of one agent; the limit is on the norm
        v = x[2:]
        a = k * (u_now - v)
        size = np.linalg.norm(a)
        if size > a_max:
            a = a * a_max / size
        return np.concatenate([v, a])

    plant = VelocityLoop(np.zeros((2, 2)), k=k, a_max=a_max)
    for _ in range(100):
        plant.step(u, 0.01)
    for i in range(2):
        u_now = u[i]
        expected = _fine(f, np.zeros(4), 1.0, steps=4000)
        assert plant.p[i] == pytest.approx(expected[:2], abs=1e-5)
        assert plant.v[i] == pytest.approx(expected[2:], abs=1e-5)


def test_unicycle_arcs_match_a_fine_step_solution_and_the_point_follows_the_command():
    l = 0.2  # noqa: E741 (the offset's usual name)
    plant = Unicycle(np.array([[1.0, 2.0]]), headings=np.array([0.7]), l=l, v_max=1.5, w_max=2.0)
    plant.body[0] = plant.body_command(0.3, 0.1, 0)
    # unsaturated: the controlled point moves at the commanded world velocity at once
    q0 = plant.position().copy()
    plant.step(plant.body, 1e-6)
    assert (plant.position() - q0) / 1e-6 == pytest.approx(np.array([[0.3, 0.1]]), abs=1e-5)
    # saturated turn: v and w clipped, then an exact arc
    plant = Unicycle(np.array([[0.0, 0.0]]), headings=np.array([0.0]), l=l, v_max=1.5, w_max=2.0)
    v, w = plant.body_command(3.0, 1.0, 0)
    assert (v, w) == (1.5, 2.0)
    plant.body[0] = (v, w)
    centre = plant.c[0].copy()
    for _ in range(100):
        plant.step(plant.body, 0.01)
    expected = _fine(
        lambda x: np.array([v * math.cos(x[2]), v * math.sin(x[2]), w]),
        np.array([centre[0], centre[1], 0.0]),
        1.0,
    )
    assert plant.c[0] == pytest.approx(expected[:2], abs=1e-9)
    assert plant.theta[0] == pytest.approx(expected[2], abs=1e-12)


def test_disturbance_drift_adds_and_the_walk_spreads_like_a_random_walk():
    n, dt, steps = 2000, 0.01, 100
    dist = Disturbance(
        DisturbanceConfig.model_validate({"drift": [0.5, 0.0], "random_walk": 0.2}),
        n,
        seed=1,
        dt=dt,
    )
    plant = SingleIntegrator(np.zeros((n, 2)))
    for _ in range(steps):
        plant.step(np.zeros((n, 2)), dt, dist.step())
    assert dist.walk.std() == pytest.approx(0.2 * math.sqrt(steps * dt), rel=0.05)
    assert plant.p[:, 0].mean() == pytest.approx(0.5, abs=0.01)
    config = DisturbanceConfig.model_validate({"random_walk": 0.2})
    first, second = Disturbance(config, 3, seed=1, dt=dt), Disturbance(config, 3, seed=1, dt=dt)
    assert np.array_equal(first.step(), second.step())  # seeded
