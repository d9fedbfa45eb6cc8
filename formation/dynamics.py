"""Robot dynamics of the `plant:` section and the `disturbance:` section (pure numpy).

Every model takes each agent's velocity command `u` (world frame, held constant over
a step, as the bridge's zero-order hold does) and integrates one step exactly:

- `VelocityLoop`: the velocity `v` tracks `u` through `v' = sat(k (u - v), a_max)`,
  `p' = v`. `first_order` is the case `k = 1 / tau` with no limit. While the limit
  binds, `v` moves along the straight line towards `u` at `a_max`; once
  `|u - v| <= a_max / k` it is the linear lag. Both phases have a closed form.
- `Unicycle`: axle centre `c`, heading `theta`; forward speed `v`, turn rate `w`.
  The controlled point `q = c + l (cos theta, sin theta)` obeys `q' = R(theta) (v, l w)`,
  so a world-frame command `u` for `q` is the body command `(v, l w) = R(-theta) u`
  (the near-identity transformation), then `v` clipped to `v_max` and `w` to `w_max`.
  With constant `(v, w)` over a step the centre moves along an exact arc.

The position of an agent (in `/state`, for sensing and for the formation's error) is
`p` for the first two and the controlled point `q` for the unicycle.
"""

from __future__ import annotations

import math

import numpy as np

DISTURBANCE_STREAM = 0xD157


def clip_speed(u: np.ndarray, index: int, ux: float, uy: float, v_max: float) -> bool:
    """Write (ux, uy) into row `index` of `u`, scaled down to speed `v_max` (its direction
    kept, as an actuator's limit would); True if it was clipped."""
    speed = math.hypot(ux, uy)
    if speed > v_max:
        scale = v_max / speed
        ux, uy = ux * scale, uy * scale
        u[index, 0], u[index, 1] = ux, uy
        return True
    u[index, 0], u[index, 1] = ux, uy
    return False


class SingleIntegrator:
    name = "single_integrator"

    def __init__(self, positions: np.ndarray, v_max: float = math.inf):
        self.p = np.array(positions, dtype=float, copy=True)
        self.v_max = float(v_max)
        self.held = np.zeros_like(self.p)

    def position(self) -> np.ndarray:
        return self.p

    def command(self, index: int, ux: float, uy: float) -> bool:
        return clip_speed(self.held, index, ux, uy, self.v_max)

    def place(self, index: int, x: float, y: float) -> None:
        self.p[index] = x, y

    def step(self, u: np.ndarray, dt: float, w: np.ndarray | None = None) -> None:
        self.p += dt * (u if w is None else u + w)

    def extra(self) -> dict:
        return {}

    def recorded(self) -> dict:
        return {}


class VelocityLoop:
    """`v' = sat(k (u - v), a_max)`, `p' = v + w`; starts at rest."""

    def __init__(
        self,
        positions: np.ndarray,
        k: float,
        a_max: float = math.inf,
        name: str = "double_integrator",
        v_max: float = math.inf,
    ):
        self.name = name
        self.p = np.array(positions, dtype=float, copy=True)
        self.v = np.zeros_like(self.p)
        self.k = float(k)
        self.a_max = float(a_max)
        self.v_max = float(v_max)  # on the command: v tracks it, so |v| stays below too
        self.held = np.zeros_like(self.p)

    def position(self) -> np.ndarray:
        return self.p

    def command(self, index: int, ux: float, uy: float) -> bool:
        return clip_speed(self.held, index, ux, uy, self.v_max)

    def step(self, u: np.ndarray, dt: float, w: np.ndarray | None = None):
        """One step; the agents whose acceleration limit bound in it (None: no limit)."""
        k, a_max = self.k, self.a_max
        p, v = self.p, self.v
        # phase 1: the limit binds, constant acceleration a_max towards u
        gap = u - v
        size = np.hypot(gap[:, 0], gap[:, 1])
        if math.isfinite(a_max):
            t_sat = np.clip((size - a_max / k) / a_max, 0.0, dt)
            with np.errstate(invalid="ignore", divide="ignore"):
                direction = np.where(size[:, None] > 0.0, gap / size[:, None], 0.0)
            accel = a_max * direction
            p += v * t_sat[:, None] + 0.5 * accel * (t_sat**2)[:, None]
            v += accel * t_sat[:, None]
        else:
            t_sat = np.zeros(len(p))
        # phase 2: the linear lag for the rest of the step
        rest = (dt - t_sat)[:, None]
        decay = np.exp(-k * rest)
        gap = v - u
        p += u * rest + gap * (1.0 - decay) / k
        v[:] = u + gap * decay
        if w is not None:
            p += dt * w
        return t_sat > 0.0 if math.isfinite(a_max) else None

    def extra(self) -> dict:
        return {"velocity": self.v}

    def recorded(self) -> dict:
        return {"velocity": self.v}


class Unicycle:
    """Differential drive with the near-identity transformation at offset `l`."""

    name = "unicycle"

    def __init__(
        self,
        positions: np.ndarray,
        headings: np.ndarray,
        l: float,  # noqa: E741 (the offset's usual name)
        v_max: float = math.inf,
        w_max: float = math.inf,
    ):
        self.theta = np.array(headings, dtype=float, copy=True)
        self.l = float(l)
        self.v_max = float(v_max)
        self.w_max = float(w_max)
        self.c = np.array(positions, dtype=float, copy=True) - self.l * self._heading_vectors()
        self.body = np.zeros_like(self.c)  # held (v, w) per agent
        self.held = self.body  # the command it steps with (formation/plant_models.py)

    def _heading_vectors(self) -> np.ndarray:
        return np.stack([np.cos(self.theta), np.sin(self.theta)], -1)

    def position(self) -> np.ndarray:
        return self.c + self.l * self._heading_vectors()

    def body_command(self, ux: float, uy: float, index: int) -> tuple[float, float]:
        """A world-frame velocity for agent `index`'s controlled point -> clipped (v, w)."""
        c, s = math.cos(self.theta[index]), math.sin(self.theta[index])
        forward, lateral = c * ux + s * uy, -s * ux + c * uy
        v = min(max(forward, -self.v_max), self.v_max)
        w = min(max(lateral / self.l, -self.w_max), self.w_max)
        return v, w

    def command(self, index: int, ux: float, uy: float) -> bool:
        v, w = self.body_command(ux, uy, index)
        self.body[index] = v, w
        c, s = math.cos(self.theta[index]), math.sin(self.theta[index])
        return v != c * ux + s * uy or w != (-s * ux + c * uy) / self.l

    def headings(self) -> np.ndarray:
        return self.theta

    def step(self, body: np.ndarray, dt: float, w_dist: np.ndarray | None = None) -> None:
        v, w = body[:, 0], body[:, 1]
        theta0 = self.theta
        theta1 = theta0 + w * dt
        turning = np.abs(w * dt) > 1e-12
        safe_w = np.where(turning, w, 1.0)
        arc_x = np.where(
            turning, v / safe_w * (np.sin(theta1) - np.sin(theta0)), v * dt * np.cos(theta0)
        )
        arc_y = np.where(
            turning, v / safe_w * (np.cos(theta0) - np.cos(theta1)), v * dt * np.sin(theta0)
        )
        self.c[:, 0] += arc_x
        self.c[:, 1] += arc_y
        self.theta = theta1
        if w_dist is not None:
            self.c += dt * w_dist

    def extra(self) -> dict:
        return {"heading": self.theta, "body": self.body}

    def recorded(self) -> dict:
        return {"heading": self.theta, "v": self.body[:, 0], "w": self.body[:, 1]}


def make_model(plant, positions: np.ndarray, headings: np.ndarray):
    """The model of a `plant:` section, starting at `positions` (headings: for models that
    turn frames), built by its entry in `formation.plant_models`."""
    from swarm.formation.plant_models import plant_by_name

    return plant_by_name(plant.model).build(plant.parameters(), positions, headings)


class Disturbance:
    """A constant drift plus a per-agent random walk of velocity, stepped once per plant step."""

    def __init__(self, config, n: int, seed: int, dt: float):
        self.drift = np.asarray(config.drift, dtype=float)
        self.scale = config.random_walk * math.sqrt(dt)
        self.walk = np.zeros((n, 2))
        self._rng = np.random.default_rng(
            np.random.SeedSequence([seed & 0xFFFFFFFF, DISTURBANCE_STREAM])
        )

    def step(self) -> np.ndarray:
        """The disturbance velocity (n, 2) for the next step."""
        if self.scale > 0.0:
            self.walk += self.scale * self._rng.standard_normal(self.walk.shape)
        return self.drift + self.walk
