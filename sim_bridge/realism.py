"""Deployment realism in the bridge: the sensor model, robot dynamics and disturbances.

`build(config, formation, seed, sensors, dt)` returns the plant and the sensing
stage for a run. With no `sensing:`, `plant:` or `disturbance:` section these are
the ideal world's `Plant` and `None`, and the bridge runs exactly as it did before
(docs/realism.md). The pure models live in `formation.sensing` and `formation.dynamics`.
"""

from __future__ import annotations

import numpy as np

from swarm.formation.dynamics import Disturbance
from swarm.formation.plant_models import plant_by_name
from swarm.formation.sensing import SensorModel, frame_errors, sample_ticks
from swarm.runtime.messages import MAX_ABS, encode_sense
from swarm.sim_bridge.plant import Plant


def needs_plant_topic(config) -> bool:
    """Does a run of this config record `/plant`?"""
    return not config.plant.is_default or (
        config.disturbance is not None and not config.disturbance.empty
    )


def build(config, formation, seed: int, sensors, dt: float):
    """(plant, sensing stage or None) for a run seeded with `seed`."""
    positions = formation.initial_positions()[0]
    sensing = config.sensing
    frame_error = None
    if sensing is not None and sensing.bias.has_frame:
        frame_error = frame_errors(sensing, formation.n, _seed(sensing, seed))
    stage = (
        None
        if sensing is None
        else SensingStage(sensing, formation, _seed(sensing, seed), sensors, config.rate_hz)
    )
    if needs_plant_topic(config):
        plant = DynamicPlant(config, positions, seed, sensors, frame_error, dt)
    else:
        plant = Plant(positions)
        if frame_error is not None:
            sensors.set_angles(sensors.angles + frame_error)
    return plant, stage


def _seed(section, seed: int) -> int:
    return seed if section.seed is None else section.seed


class DynamicPlant(Plant):
    """The bridge's plant (hold, watchdog, zero) driving a model of `formation.plant_models`.

    The model takes each command as it arrives (clipped to its actuator limits, or turned
    into a body command); a model that turns frames (a unicycle) turns its agent's frame
    (in `sensors`) with its heading after every step. `clipped_steps` counts, per agent,
    the plant steps in which a limit bound: a command clipped, or an acceleration limit.
    """

    def __init__(self, config, positions, seed: int, sensors, frame_error, dt: float):
        super().__init__(positions)
        self.spec = plant_by_name(config.plant.model)
        self.model = self.spec.build(config.plant.parameters(), positions, sensors.angles)
        disturbance = config.disturbance
        self.disturbance = None
        if disturbance is not None and not disturbance.empty:
            self.disturbance = Disturbance(disturbance, self.n, _seed(disturbance, seed), dt)
        self.w = np.zeros((self.n, 2))
        self.sensors = sensors
        self.frame_error = np.zeros(self.n) if frame_error is None else frame_error
        self.clipped = np.zeros(self.n, dtype=bool)  # the held command was clipped
        self.clipped_steps = np.zeros(self.n, dtype=np.int64)
        self.p = self.model.position().copy()
        self._turn_frames()

    def _turn_frames(self) -> None:
        if self.spec.turns_frames:
            self.sensors.set_angles(self.model.headings() + self.frame_error)
        elif self.frame_error.any():
            self.sensors.set_angles(self.sensors.angles + self.frame_error)
            self.frame_error = np.zeros(self.n)  # a fixed frame turns once

    def hold(self, index: int, ux: float, uy: float, t: float) -> None:
        super().hold(index, ux, uy, t)
        self.clipped[index] = self.model.command(index, ux, uy)

    def zero(self, index: int) -> None:
        super().zero(index)
        self.model.held[index] = 0.0
        self.clipped[index] = False

    def place(self, index: int, x: float, y: float) -> None:
        self.model.place(index, x, y)  # models that can be driven (formation/leader.py)
        super().place(index, x, y)

    def displace(self, rows, dx: float, dy: float) -> None:
        super().displace(rows, dx, dy)
        for index in np.atleast_1d(rows).tolist():
            self.model.place(index, *self.p[index].tolist())

    def watchdog(self, t: float, cmd_timeout: float) -> np.ndarray:
        zeroed = super().watchdog(t, cmd_timeout)
        if self._any_silent:
            self.model.held[self._silent] = 0.0
            self.clipped[self._silent] = False
        return zeroed

    def step(self, dt: float, steps: int = 1) -> None:
        model = self.model
        for _ in range(steps):
            w = None
            if self.disturbance is not None:
                w = self.w = self.disturbance.step()
            bound = model.step(model.held, dt, w)
            self.clipped_steps += self.clipped if bound is None else self.clipped | bound
        self.p[:] = model.position()
        if self.spec.turns_frames:
            self._turn_frames()

    def headings(self):
        return self.model.headings() if self.spec.turns_frames else None

    def record(self, t: float, ids) -> dict:
        """The `/plant` record: the model's recorded state and the disturbance, per agent."""
        recorded = self.model.recorded()
        agents = {}
        for i, agent in enumerate(ids):
            row = {"disturbance": self.w[i].tolist()}
            for name, values in recorded.items():
                value = values[i]
                row[name] = float(value) if np.ndim(value) == 0 else value.tolist()
            agents[str(agent)] = row
        return {"t": t, "model": self.model.name, "agents": agents}

    def verdict_fields(self, per_agent: dict) -> dict:
        """The verdict's actuator fields; adds `clipped_steps` to each agent's row."""
        for i, steps in enumerate(self.clipped_steps.tolist()):
            per_agent[str(i + 1)]["clipped_steps"] = steps
        return {"clipped_steps": int(self.clipped_steps.sum())}


class SensingStage:
    """What each agent's sensor reports at a control tick, with the true vectors beside it."""

    def __init__(self, config, formation, seed: int, sensors, rate_hz: float):
        self.config = config
        self.sensors = sensors
        self.model = SensorModel(config, links=sensors.links, seed=seed)
        self.is_sample = sample_ticks(config.sensor_hz, rate_hz)
        self.rows = sensors.rows
        self.blind_now: set[int] = set()  # agents whose latest measurement lacks a neighbour
        self.out_of_range = {a: 0 for a in formation.ids}  # control ticks blind, per agent
        self.samples = 0

    def encode_all(
        self, tick: int, t: float, p: np.ndarray, agents
    ) -> dict[int, tuple[bytes, bytes]]:
        """agent -> (sense payload, `"true_rel":{...}` for the recording); nothing between the
        sensor's samples (the agents keep their last measurement)."""
        if not self.is_sample(tick):
            for agent in agents:
                if agent in self.blind_now:
                    self.out_of_range[agent] += 1
            return {}
        self.samples += 1
        true = self.sensors.measure(p).reshape(-1, 2)
        measured, visible = self.model.apply(tick, true)
        ok = np.abs(measured).max(axis=1, initial=0.0) <= MAX_ABS
        ok &= np.abs(true).max(axis=1, initial=0.0) <= MAX_ABS
        out = {}
        for agent in agents:
            lo, hi = self.rows[agent]
            if not ok[lo:hi].all():
                continue  # a blown-up plant: no message, as in the ideal world
            neighbours = self.sensors.neighbours[agent]
            seen = visible[lo:hi]
            values = measured[lo:hi].tolist()
            truth = true[lo:hi].tolist()
            if seen.all():
                payload = self.sensors.encoders[agent].encode(
                    tick, t, [x for pair in values for x in pair]
                )
                self.blind_now.discard(agent)
            else:
                rel = {nb: values[i] for i, nb in enumerate(neighbours) if seen[i]}
                unseen = [nb for i, nb in enumerate(neighbours) if not seen[i]]
                payload = encode_sense(tick, t, rel, unseen)
                self.blind_now.add(agent)
                self.out_of_range[agent] += 1
            note = ",".join(
                '"%d":[%r,%r]' % (nb, truth[i][0], truth[i][1]) for i, nb in enumerate(neighbours)
            )
            out[agent] = (payload, b'"true_rel":{' + note.encode() + b"}")
        return out


def sensing_verdict(stage: SensingStage, per_agent: dict) -> dict:
    """The verdict's sensing fields; adds `out_of_range_ticks` to each agent's row."""
    for agent, ticks in stage.out_of_range.items():
        per_agent[str(agent)]["out_of_range_ticks"] = ticks
    blind = sorted(agent for agent, ticks in stage.out_of_range.items() if ticks)
    return {
        "out_of_range_ticks": sum(stage.out_of_range.values()),
        "agents_out_of_range": blind,
        "sensor_samples": stage.samples,
        "outliers_applied": stage.model.outliers,
    }
