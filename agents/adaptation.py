"""Online estimates of what the task contract may have wrong: the delay and the grip.

An agent is told the delay and the car (`mpc_gym.task.TaskSpec`); the robustness scenarios of
`mpc_gym.scenarios` make the plant differ. Two estimators learn the truth from what the car does:

* :class:`DelayEstimator`: the observation's ``steering``/``throttle`` are the commands acting
  on the car now, so matching them against the commands sent tells how many control periods
  ago the acting one was sent (the lag). A lag the told delay cannot produce moves the estimate to
  the nearest delay that produces it; while the told delay explains what is seen it is kept.
* :class:`GripEstimator`: which friction coefficient explains the steering it takes to corner as
  the car does (speed times the yaw rate fitted to the observed headings): each candidate ``mu``
  has the nominal car's steady-state understeer with that grip, and the candidate whose
  understeer fits the recent hard cornering best is the estimate (the nominal one until the car
  says otherwise).
* :class:`ModelGripEstimator`: which friction coefficient explains the heading change of the last
  control period: each candidate ``mu`` runs the nominal single-track model
  (:func:`mpc_gym.vehicle.dynamic_step`, the plant's own equations) with that grip on the commands
  seen acting, so braking, driving and yaw transients are in the comparison (not only steady
  cornering), and the grip is read within a few control periods of the tyres saturating. It
  learns how noisy the heading it is given is (where every candidate agrees, what is left is
  noise) and weighs the evidence against that, so sensor noise does not read as lost grip.

Units: seconds, radians, m/s, m/s^2; commands normalised as the environment's actions.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import fields
from types import SimpleNamespace

import numpy as np

from mpc_gym.geometry import wrap_angle
from mpc_gym.vehicle import NUMPY_OPS, VehicleParams, dynamic_step
from mpc_gym.task import TaskSpec

from .mpc_model import SlipModel, slip_model

__all__ = ["DelayEstimator", "GripEstimator", "ModelGripEstimator", "default_grip_grid"]


def default_grip_grid(mu0: float) -> tuple[float, ...]:
    """The candidate friction coefficients of the grip estimates: 0.4, 0.45, ..., ``mu0``."""
    return tuple(float(m) for m in np.round(np.arange(0.4, mu0 + 1e-9, 0.05), 4)) or (float(mu0),)


class _SlipTable:
    """The steady-state slip of the nominal car at each candidate grip, built once (an understeer
    feedforward asks for it at every control step)."""

    def __init__(self, vehicle: VehicleParams, grid: np.ndarray) -> None:
        from dataclasses import replace

        self.grid = grid
        self.slips = [slip_model(replace(vehicle, mu=float(m))) for m in grid]
        """One slip model per candidate, in the grid's order."""

    def at(self, mu: float) -> SlipModel:
        """The slip of the highest candidate grip at or below ``mu``."""
        return self.slips[max(int(np.searchsorted(self.grid, mu + 1e-9)) - 1, 0)]


class DelayEstimator:
    """The plant's actuation delay, from the commands sent and the commands seen acting.

    ``task`` is the contract (its delay is the prior; both channels are assumed to share one lag
    error); lags up to ``max_extra`` control periods beyond the told one are considered; a lag is
    believed once it explains at least ``votes`` of the last ``window`` steps on which the
    candidate lags disagree (a constant command tells nothing) and more of them than the told one.
    """

    def __init__(self, task: TaskSpec, max_extra: int = 4, window: int = 40, votes: int = 5) -> None:
        self.task = task
        self.substeps = task.substeps
        self.told_lag = self.lag_of(task.steer_steps)
        self.max_lag = self.told_lag + int(max_extra)
        self.window, self.votes = int(window), int(votes)
        self.reset()

    def lag_of(self, steps: int) -> int:
        """Control periods ago the command acting at the end of a period was sent, for a delay of ``steps``."""
        return max(0, -(-(steps - self.substeps + 1) // self.substeps))

    def reset(self) -> None:
        """Forget the episode (the estimate goes back to the told delay)."""
        self._sent: deque[np.ndarray] = deque(maxlen=self.max_lag + 1)
        self._hits: deque[np.ndarray] = deque(maxlen=self.window)
        self.lag = self.told_lag

    def sent(self, action: np.ndarray) -> None:
        """Record the command just sent (normalised, as the env receives it)."""
        self._sent.append(np.clip(np.asarray(action, dtype=float).reshape(2), -1.0, 1.0))

    def observe(self, acting: np.ndarray) -> None:
        """The commands acting now (the observation's steering, throttle), seen after the last send."""
        sent = self._sent
        if len(sent) < self.max_lag + 1:
            return
        acting = np.asarray(acting, dtype=float).reshape(2)
        # sent[-1] is the command of the step just taken: lag L means sent[-1 - L] acts now.
        hit = np.array([np.all(np.abs(sent[-1 - lag] - acting) < 1e-5) for lag in range(self.max_lag + 1)])
        if hit.any() and not hit.all():  # only steps on which the lags disagree say something
            self._hits.append(hit)
        if not self._hits:
            return
        score = np.sum(self._hits, axis=0)
        best = int(np.argmax(score))
        if score[best] >= self.votes and score[best] > score[self.told_lag]:
            self.lag = best
        elif score[self.told_lag] >= score[best]:
            self.lag = self.told_lag

    @property
    def steps(self) -> int:
        """The delay estimate, physics steps: the told one while it explains the lag seen, else the
        nearest delay with the lag seen (a lag L covers delays of L * substeps to L * substeps + substeps - 1)."""
        told = self.task.steer_steps
        if self.lag == self.told_lag:
            return told
        s = self.substeps
        return self.lag * s if self.lag > self.told_lag else self.lag * s + s - 1

    @property
    def delay(self) -> float:
        """The delay estimate, s."""
        return self.steps * self.task.physics_dt


class GripEstimator:
    """The plant's friction coefficient ``mu``, from the steering it takes to corner (a grid filter).

    Candidates ``mu`` = ``grid`` (default 0.4, 0.45, ..., the nominal car's); each has the nominal
    car's steady-state understeer with that friction (:func:`agents.mpc_model.slip_model`). Per
    observation the lateral acceleration achieved, ``a`` = speed x the yaw rate (least-squares slope
    of the last ``window`` headings, which averages heading noise), is compared with what the
    steering acting (mean over the same window) gives on each candidate: the steering candidate
    ``mu`` needs for ``a``, ``atan(L a / v^2) + understeer_mu(a)``, against the one acting; a
    candidate that cannot reach ``a`` at all (``a`` above 0.97 ``mu g``) is penalised as far off.
    Only steps with ``|a| >= min_accel`` m/s^2, a speed of at least ``min_speed`` m/s and a
    longitudinal acceleration (slope of the speeds) within ``max_long_accel`` m/s^2 count (at gentle
    cornering every candidate fits; in slow hairpins yaw transients dominate; braking or driving
    takes grip from cornering, the friction ellipse, which the steady-state model leaves out), and
    a steering that held within ``max_steer_spread`` (std, normalised) over the window (a weaving
    steering, e.g. a controller reacting to sensor noise, gets less from the tyres on average
    than its mean asks: it would read as less grip).
    Each candidate's squared error over ``sigma`` (rad) is summed with forgetting ``forget`` per
    step (a 0.05 s step: 0.98 forgets in about 2.5 s); the best candidate, ties (within ``tie``)
    going to the higher grip, is the step's measurement (the nominal grip without evidence).
    Losing grip is dangerous and finding it is not, so the estimate drops at once to a
    measurement below it that held for ``persist`` informative steps in a row, and climbs towards
    a higher measurement by at most ``recovery`` per informative step (default 0: within an
    episode grip once lost stays lost). :attr:`scale`, what a planner should use, is the estimate
    less ``margin`` (once below the nominal: the estimate is a candidate that fits, and the
    grid's spacing and the forgetting bias it high) over the nominal ``mu``; :attr:`slip` the
    steady-state slip of the car with the estimated grip (for an understeer feedforward).
    """

    def __init__(self, task: TaskSpec, grid: tuple[float, ...] | None = None, window: int = 12,
                 min_accel: float = 3.0, sigma: float = 0.01, forget: float = 0.98, tie: float = 2.0,
                 persist: int = 6, recovery: float = 0.0, margin: float = 0.1, min_speed: float = 17.0,
                 max_long_accel: float = 1.5, max_steer_spread: float = 0.03) -> None:
        self.vehicle = task.vehicle
        self.control_dt = task.control_dt
        self.grid = np.array(sorted(default_grip_grid(self.vehicle.mu) if grid is None else grid))
        self._slip_table = _SlipTable(self.vehicle, self.grid)
        self.window, self.min_accel, self.sigma = int(window), float(min_accel), float(sigma)
        self.forget, self.tie = float(forget), float(tie)
        self.persist, self.recovery, self.min_speed = int(persist), float(recovery), float(min_speed)
        self.margin, self.max_long_accel = float(margin), float(max_long_accel)
        self.max_steer_spread = float(max_steer_spread)
        t = np.arange(self.window) * self.control_dt
        self._t = t - t.mean()
        self._den = float(np.sum(self._t ** 2))
        self.reset()

    def reset(self) -> None:
        """Forget the episode; the estimate goes back to the nominal car's grip."""
        self._psi: deque[float] = deque(maxlen=self.window)
        self._v: deque[float] = deque(maxlen=self.window)
        self._steer: deque[float] = deque(maxlen=self.window)
        self._cost = np.zeros(len(self.grid))
        self._measured: deque[float] = deque(maxlen=self.persist)
        self.mu = float(self.vehicle.mu)
        """The estimate of the plant's friction coefficient."""
        self.achieved = 0.0
        """The last achieved lateral acceleration, m/s^2."""

    @property
    def scale(self) -> float:
        """The estimate, less ``margin`` once below the nominal, over the nominal car's ``mu`` (1 without evidence)."""
        mu0 = self.vehicle.mu
        return 1.0 if self.mu >= mu0 else max(self.mu - self.margin, self.grid[0]) / mu0

    @property
    def slip(self) -> "SlipModel":
        """The steady-state slip of the nominal car with the highest candidate grip at or below the estimate."""
        return self._slip_table.at(self.mu)

    def observe(self, psi: float, v: float, steering: float) -> float:
        """One observation: heading (rad), speed (m/s), steering acting (normalised); returns :attr:`scale`."""
        if self._psi:  # unwrap the heading onto the previous one
            psi = self._psi[-1] + wrap_angle(psi - self._psi[-1])
        self._psi.append(float(psi))
        self._v.append(max(float(v), 0.0))
        self._steer.append(float(steering))
        if len(self._psi) < self.window:
            return self.scale
        v_mean = float(np.mean(self._v))
        a = v_mean * float(np.dot(self._t, np.asarray(self._psi))) / self._den
        self.achieved = a
        a_x = float(np.dot(self._t, np.asarray(self._v))) / self._den
        if (abs(a) < self.min_accel or v_mean < self.min_speed or abs(a_x) > self.max_long_accel
                or float(np.std(self._steer)) > self.max_steer_spread):
            return self.scale
        veh = self.vehicle
        delta = float(np.mean(self._steer)) * veh.max_steer
        kinematic = math.atan(veh.wheelbase * a / v_mean ** 2)
        err = np.empty(len(self.grid))
        for i, slip in enumerate(self._slip_table.slips):
            if abs(a) > slip.a_max:
                err[i] = 10.0  # this grip cannot corner that hard: far off
            else:
                err[i] = min((delta - kinematic - float(slip.understeer(a))) / self.sigma, 10.0)
        self._cost = self.forget * self._cost + err ** 2
        best = float(np.min(self._cost))
        measured = float(self.grid[np.flatnonzero(self._cost <= best + self.tie)[-1]])
        self._measured.append(measured)
        held = max(self._measured)  # the highest of the last ``persist``: below mu only if all were
        if len(self._measured) == self.persist and held < self.mu:
            self.mu = held
        elif measured > self.mu:
            self.mu = min(measured, self.mu + self.recovery)
        return self.scale


def _candidate_params(vehicle: VehicleParams, mu: np.ndarray) -> SimpleNamespace:
    """``vehicle``'s parameters with ``mu`` (K,) an array (and ``max_lateral_accel`` with it), so
    that one :func:`mpc_gym.vehicle.dynamic_step` call with NumPy ops advances K candidate cars."""
    ns = SimpleNamespace(**{f.name: getattr(vehicle, f.name) for f in fields(vehicle)})
    ns.lr, ns.drag_coefficient = vehicle.lr, vehicle.drag_coefficient
    ns.normal_load_front, ns.normal_load_rear = vehicle.normal_load_front, vehicle.normal_load_rear
    ns.mu = np.asarray(mu, dtype=float)
    ns.max_lateral_accel = ns.mu * vehicle.gravity
    return ns


class ModelGripEstimator:
    """The plant's friction coefficient ``mu``, from the heading change each candidate grip predicts.

    Candidates ``mu`` = ``grid`` (default 0.4, 0.45, ..., the nominal car's ``mu``). Each candidate
    is the nominal car (``task.vehicle``) with that grip, simulated with the plant's own model
    (:func:`mpc_gym.vehicle.dynamic_step`, ``task.substeps`` physics steps of ``task.physics_dt``
    per control period) on the commands the observation says acted over the period (its
    ``steering`` and ``throttle``). Its longitudinal speed is set to the observed speed at every
    observation; its lateral velocity and yaw rate are its own (started kinematic). The innovation
    of candidate k is the observed heading change over the last ``span`` control periods less the
    candidate's predictions for them, per period:

        e_k = (wrap(psi_t - psi_{t-span}) - sum of dpsi_k over the span) / span     (rad)

    (over a span the heading noise of the periods in between cancels: the noise of ``e_k`` is that
    of two headings over ``span``, while a grip error adds up period after period). Below the
    tyres' limit every candidate predicts the same (the tyre's initial slope, the cornering
    stiffness, does not depend on ``mu``), so the costs move together and nothing is learned; near
    and beyond the limit a candidate with more grip than the plant predicts more yaw than the car
    makes.

    **Sensor noise, learned.** The agent is not told how noisy its heading is; it measures it: in
    periods where every candidate predicts the same heading change (within ``agree`` rad per
    period) the innovation is noise (and model error) only, and its mean square, averaged over
    about ``noise_window`` such periods, is the noise variance ``s^2`` (:attr:`noise`). The
    innovation is weighed against ``sigma_eff = sqrt(sigma^2 + s^2)`` (``sigma`` rad, what the
    model alone gets wrong), so noise is not taken for lost grip: without noise ``s`` is nearly 0
    and ``sigma`` alone decides; with more noise more evidence is needed for the same decision.
    No cost is added before ``noise_min`` such periods have been seen (the sensor's noise is not
    yet known).

    The cost ``J_k = forget * J_k + min((e_k / sigma_eff)^2, cap)`` (``cap`` bounds what one
    period can say, e.g. a kerb or a spin) is compared across candidates: the estimate :attr:`mu`
    moves to the best candidate when its cost is below the current estimate's by more than ``tie``
    (hysteresis: evidence, not noise, moves it). Falling is immediate; rising is rate-limited to
    ``recovery`` per control period (grip found again is used gradually).

    :attr:`scale` (what a planner multiplies its grip limits by) is ``(mu - margin) / mu_nominal``
    once the estimate is below the nominal grip (the grid spacing and the forgetting bias the
    estimate high), else 1. Units: rad, m/s; ``sigma`` and ``agree`` rad; ``forget`` per control
    period; ``span``, ``noise_window`` and ``noise_min`` control periods.
    The plant is assumed dynamic (the kinematic plant has no tyres: there is nothing to estimate).
    """

    def __init__(self, task: TaskSpec, grid: tuple[float, ...] | None = None, sigma: float = 0.002,
                 forget: float = 0.9, tie: float = 4.0, cap: float = 25.0, recovery: float = 0.01,
                 margin: float = 0.05, min_speed: float = 5.0, span: int = 5, agree: float = 0.0005,
                 noise_window: int = 200, noise_min: int = 20) -> None:
        self.vehicle = task.vehicle
        self.substeps, self.physics_dt = int(task.substeps), float(task.physics_dt)
        mu0 = float(self.vehicle.mu)
        grid_arr = np.array(sorted(float(g) for g in (default_grip_grid(mu0) if grid is None else grid)))
        if grid_arr.size == 0 or not np.all(np.isfinite(grid_arr)) or grid_arr[0] <= 0:
            raise ValueError(f"ModelGripEstimator grid must be positive friction coefficients, got {grid!r}")
        for name, value in (("sigma", sigma), ("tie", tie), ("cap", cap), ("agree", agree)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ModelGripEstimator.{name} must be a finite number > 0, got {value!r}")
        if not 0.0 <= forget < 1.0:
            raise ValueError(f"ModelGripEstimator.forget must be in [0, 1), got {forget!r}")
        if not (recovery >= 0 and margin >= 0 and min_speed >= 0):
            raise ValueError("ModelGripEstimator recovery, margin and min_speed must be >= 0")
        for name, value in (("span", span), ("noise_window", noise_window), ("noise_min", noise_min)):
            if int(value) != value or value < 1:
                raise ValueError(f"ModelGripEstimator.{name} must be a whole number of control periods >= 1, got {value!r}")
        self.grid = grid_arr
        self._params = _candidate_params(self.vehicle, self.grid)
        self._slip_table = _SlipTable(self.vehicle, self.grid)
        self.sigma, self.forget, self.tie, self.cap = float(sigma), float(forget), float(tie), float(cap)
        self.recovery, self.margin, self.min_speed = float(recovery), float(margin), float(min_speed)
        self.span, self.agree = int(span), float(agree)
        self.noise_window, self.noise_min = int(noise_window), int(noise_min)
        self._nominal = int(np.argmin(np.abs(self.grid - mu0)))
        self.reset()

    def reset(self) -> None:
        """Forget the episode; the estimate goes back to the nominal car's grip (the noise level
        is learned again: a new episode may be a new sensor)."""
        k = len(self.grid)
        self._cost = np.zeros(k)
        self._vy = np.zeros(k)
        self._r = np.zeros(k)
        self._prev: tuple[float, float] | None = None  # (psi, speed) of the last observation
        self._seen: deque[float] = deque(maxlen=self.span)  # observed heading changes of the span, rad
        self._pred: deque[np.ndarray] = deque(maxlen=self.span)  # the candidates' predictions (K,), rad
        self._noise_var = 0.0
        self._noise_n = 0
        self.mu = float(self.vehicle.mu)
        """The estimate of the plant's friction coefficient."""
        self.innovation = np.zeros(k)
        """The last innovations e_k (per period, over the span), rad (for traces and tests)."""

    @property
    def noise(self) -> float:
        """The learned standard deviation of the innovation's noise, rad per period (0 before any evidence)."""
        return math.sqrt(self._noise_var)

    @property
    def sigma_eff(self) -> float:
        """What an innovation is weighed against: ``sqrt(sigma^2 + noise^2)``, rad."""
        return math.sqrt(self.sigma ** 2 + self._noise_var)

    @property
    def scale(self) -> float:
        """``(mu - margin) / mu_nominal`` once the estimate is below the nominal grip, else 1."""
        mu0 = float(self.vehicle.mu)
        return 1.0 if self.mu >= mu0 - 1e-9 else max(self.mu - self.margin, 0.5 * float(self.grid[0])) / mu0

    @property
    def slip(self) -> SlipModel:
        """The steady-state slip of the nominal car with the highest candidate grip at or below the estimate."""
        return self._slip_table.at(self.mu)

    def observe(self, psi: float, v: float, steering: float, throttle: float) -> float:
        """One observation: heading (rad), speed (m/s) and the commands that acted over the period
        just ended (normalised, as the observation's ``steering``/``throttle``); returns :attr:`scale`."""
        psi, v = float(psi), max(float(v), 0.0)
        steering, throttle = float(np.clip(steering, -1, 1)), float(np.clip(throttle, -1, 1))
        if not (math.isfinite(psi) and math.isfinite(v)):
            return self.scale
        veh = self.vehicle
        delta = steering * veh.max_steer
        if self._prev is None:
            self._r[:] = v * math.tan(delta) / veh.wheelbase
            self._vy[:] = veh.lr * self._r
            self._prev = (psi, v)
            return self.scale
        psi_prev, v_prev = self._prev
        k = len(self.grid)
        state = (np.zeros(k), np.zeros(k), np.zeros(k), np.full(k, v_prev), self._vy, self._r)
        for _ in range(self.substeps):
            state = dynamic_step(state, delta, throttle, self.physics_dt, self._params, NUMPY_OPS)
        self._vy = np.clip(np.nan_to_num(state[4]), -v - 1.0, v + 1.0)
        self._r = np.clip(np.nan_to_num(state[5]), -5.0, 5.0)
        self._prev = (psi, v)
        self._seen.append(float(wrap_angle(psi - psi_prev)))
        self._pred.append(np.asarray(state[2], dtype=float))
        n = len(self._seen)
        pred = np.sum(self._pred, axis=0) / n
        self.innovation = sum(self._seen) / n - pred
        if n < self.span:
            return self.scale
        cur = int(np.argmin(np.abs(self.grid - self.mu)))
        if float(np.ptp(pred)) < self.agree:
            # Every candidate says the same: what is left is the sensor's noise (and model error).
            sample = min(float(self.innovation[cur]) ** 2, self.cap * self.sigma_eff ** 2)
            self._noise_n += 1
            self._noise_var += (sample - self._noise_var) / min(self._noise_n, self.noise_window)
        if v_prev < self.min_speed or self._noise_n < self.noise_min:
            return self.scale  # slip is ill-defined at walking pace; the noise is not known yet
        self._cost = self.forget * self._cost + np.minimum((self.innovation / self.sigma_eff) ** 2, self.cap)
        best = int(np.argmin(self._cost))
        if self._cost[best] < self._cost[cur] - self.tie:
            target = float(self.grid[best])
            self.mu = target if target < self.mu else min(target, self.mu + self.recovery)
        return self.scale
