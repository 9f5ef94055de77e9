"""Domain randomisation of the batched simulation: each randomised car is the single env under its scenario."""

from __future__ import annotations

import numpy as np
import pytest
from test_vector import STARTS, drive_side_by_side

import mpc_gym.native as native
from mpc_gym.env import TrackFollowEnv, speed_bound
from mpc_gym.kernels import CarParams, PhysicsKernel
from mpc_gym.randomization import Randomization, add_sensor_noise
from mpc_gym.scenarios import SCENARIOS, GripPatch, Scenario, SensorNoise
from mpc_gym.delay import VariableDelayLine
from mpc_gym.vector import BatchedTrackSim, JitterCommandLine
from mpc_gym.vehicle import SCALAR_OPS, VehicleParams, dynamic_step

needs_cc = pytest.mark.skipif(native.compiler() is None, reason="no C compiler")

WIDE = Randomization(mu=(0.6, 1.0), mass_scale=(1.0, 1.25), delay_offsets=(-0.05, 0.0, 0.05, 0.1),
                     patch_share=0.5, patch_length=(0.05, 0.2), patch_mu=(0.4, 0.7))
"""Every plant draw at once (the training ranges of issue 13)."""


def scenario_of(sim: BatchedTrackSim, i: int) -> Scenario:
    """The single env's scenario that is car ``i`` of ``sim``: its friction, mass scale, delay error and patch."""
    patch = sim.grip_patches
    grip = (GripPatch(float(patch.start[i]), float(patch.length[i]), float(patch.mu[i]))
            if patch.length[i] > 0 else None)
    return Scenario(f"car {i}", mu=float(sim.mu[i]), mass_scale=float(sim.mass_scale[i]),
                    delay_error=round(float(sim.plant_delays[i] - sim.delays[i]), 10), grip_patch=grip)


# The kernels take each car's friction and mass ------------------------------------------------------
def test_car_params_are_the_vehicle_with_that_friction_and_mass() -> None:
    """`CarParams` derives every value through `VehicleParams`' own properties: a scalar car is the replaced car."""
    base = VehicleParams()
    car, ref = CarParams(base, 0.7, 1.2), VehicleParams(mu=0.7, mass=1500.0 * 1.2, yaw_inertia=2250.0 * 1.2)
    for name in ("mu", "mass", "yaw_inertia", "max_lateral_accel", "normal_load_front", "normal_load_rear", "lr",
                 "drag_coefficient", "max_steer"):
        assert getattr(car, name) == getattr(ref, name), name
    state = (3.0, -2.0, 0.4, 22.0, 0.8, 0.3)
    assert dynamic_step(state, 0.1, 0.5, 0.01, car, SCALAR_OPS) == dynamic_step(state, 0.1, 0.5, 0.01, ref, SCALAR_OPS)


@needs_cc
@pytest.mark.parametrize("plant", ["kinematic", "dynamic"])
def test_per_car_kernel_is_the_numpy_model_car_by_car(plant: str) -> None:
    """The compiled per-car kernel, the NumPy path with arrays and each car alone in floats agree (1e-9)."""
    p = VehicleParams()
    rng = np.random.default_rng(0)
    n = 37
    car = np.stack([rng.uniform(0.4, 1.1, n), rng.uniform(0.8, 1.3, n)])
    d = 4 if plant == "kinematic" else 6
    state = np.zeros((d, n))
    state[2], state[3] = rng.uniform(-3, 3, n), rng.uniform(0, 40, n)
    if d == 6:
        state[4], state[5] = rng.normal(0, 0.5, n), rng.normal(0, 0.3, n)
    steer, throttle = rng.uniform(-1, 1, (10, n)), rng.uniform(-1, 1, (10, n))
    compiled = PhysicsKernel(plant, p, 0.01, per_car=True)
    assert compiled.mode != "numpy"
    a = compiled(state, steer, throttle, car)
    b = PhysicsKernel(plant, p, 0.01, compiled=False, per_car=True)(state, steer, throttle, car)
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    for i in (0, 5, 36):
        one = PhysicsKernel(plant, Scenario(mu=car[0, i], mass_scale=car[1, i]).plant_vehicle(p), 0.01, compiled=False)
        np.testing.assert_allclose(a[:, i], one(state[:, i:i + 1], steer[:, i:i + 1], throttle[:, i:i + 1])[:, 0],
                                   rtol=0, atol=1e-9)
    # Friction and mass matter to the tyre model (the kinematic plant has none).
    changed = np.abs(a - compiled(state, steer, throttle, np.ones((2, n)))).max()
    assert changed > 1e-3 if plant == "dynamic" else changed == 0.0
    with pytest.raises(ValueError, match="per_car"):
        compiled(state, steer, throttle)
    with pytest.raises(ValueError, match="shape"):
        compiled(state, steer, throttle, car[:, :5])


# A randomised car is the single env under its scenario ------------------------------------------------
@pytest.mark.parametrize("compiled", [True, False])
def test_each_randomised_car_matches_the_single_env_under_its_scenario(compiled: bool) -> None:
    """Friction, mass, patch and delay offset drawn per car: car i is `TrackFollowEnv(scenario=...)` with car
    i's values, step for step (observations, rewards, episode ends at 1e-9, as the nominal agreement test)."""
    sim = BatchedTrackSim(3, "lakeside", plant="dynamic", delay=0.1, randomize_start=False, randomization=WIDE,
                          compiled=compiled, observe_widths=True)
    sim.reset(options=STARTS, seed=86)  # seed 86: three different delay offsets, two cars cross their patches
    singles = [TrackFollowEnv("lakeside", plant="dynamic", delay=0.1, scenario=scenario_of(sim, i)) for i in range(3)]
    for i, env in enumerate(singles):
        assert env.task.delay == pytest.approx(sim.delays[i]) and env.delay == pytest.approx(sim.plant_delays[i])
    assert len(set(np.round(sim.plant_delays, 9))) == 3
    on_patch = np.zeros(3, dtype=int)

    def count_patch(k: int, i: int) -> None:
        on_patch[i] += sim.grip_patches.contains(sim.s, sim.track_length)[i]

    sim.rng = np.random.default_rng(86)  # drive_side_by_side resets: the same seed draws the same cars again
    assert drive_side_by_side(sim, singles, 300, count_patch).all(), "the test drives should stay on the track"
    assert 0 < on_patch.max() < 300, "a car should drive on and off its patch"


@pytest.mark.parametrize("name, randomization", [
    ("wet", Randomization(mu=(0.7, 0.7))),
    ("heavy", Randomization(mass_scale=(1.2, 1.2))),
    ("mismatch", Randomization(delay_offsets=(0.05,))),
    ("puddle", Randomization(patch_share=1.0, patch_length=(0.1, 0.1), patch_mu=(0.5, 0.5))),
])
def test_a_degenerate_range_is_the_named_scenario(name: str, randomization: Randomization) -> None:
    """A range of one value sets every car like the named scenario (the puddle's start is still drawn: the
    single env gets the car's)."""
    sim = BatchedTrackSim(3, "lakeside", plant="dynamic", delay=0.1, randomize_start=False,
                          randomization=randomization, observe_widths=True)
    sim.reset(options=STARTS, seed=2)
    named = {"wet": Scenario("wet", mu=0.7), "heavy": Scenario("heavy", mass_scale=1.2),
             "mismatch": Scenario("mismatch", delay_error=0.05)}
    singles = []
    for i in range(3):
        sc = named.get(name) or Scenario("puddle", grip_patch=GripPatch(float(sim.grip_patches.start[i]), 0.1, 0.5))
        singles.append(TrackFollowEnv("lakeside", plant="dynamic", delay=0.1, scenario=sc))
    sim.rng = np.random.default_rng(2)
    assert drive_side_by_side(sim, singles, 200).all()


@pytest.mark.parametrize("name", ["nominal", "wet", "heavy", "mismatch", "puddle"])
def test_from_scenario_is_the_named_scenario_on_every_car(name: str) -> None:
    """`Randomization.from_scenario`: every car is the single env under that very scenario (the puddle's
    start included), step for step."""
    sim = BatchedTrackSim(3, "lakeside", plant="dynamic", delay=0.1, randomize_start=False,
                          randomization=Randomization.from_scenario(name), observe_widths=True)
    sim.reset(options=STARTS, seed=5)
    if name == "puddle":
        np.testing.assert_allclose(sim.grip_patches.start, SCENARIOS["puddle"].grip_patch.start)
    singles = [TrackFollowEnv("lakeside", plant="dynamic", delay=0.1, scenario=name) for _ in range(3)]
    sim.rng = np.random.default_rng(5)
    assert drive_side_by_side(sim, singles, 200).all()


def test_from_scenario_carries_noise_and_jitter_and_refuses_realtime() -> None:
    noise = Randomization.from_scenario("noise")
    assert noise.noise == SCENARIOS["noise"].noise and noise.noise_scale == (1.0, 1.0) and noise.has_noise
    jitter = Randomization.from_scenario(SCENARIOS["jitter"])
    assert jitter.jitter == (0.04,) and jitter.jitters and not jitter.varies_car
    assert not Randomization.from_scenario("nominal").active
    with pytest.raises(ValueError, match="compute time"):
        Randomization.from_scenario("realtime")
    with pytest.raises(ValueError, match="unknown scenario|known"):
        Randomization.from_scenario("dry")


def test_patch_start_range_is_checked_and_drawn_within() -> None:
    r = Randomization(patch_share=1.0, patch_start=(0.2, 0.3))
    draws = r.draw(np.random.default_rng(0), 500, 1.0)
    assert draws.patch_start.min() >= 0.2 and draws.patch_start.max() <= 0.3
    with pytest.raises(ValueError, match="patch_start"):
        Randomization(patch_start=(0.5, 1.5))


# Draws ---------------------------------------------------------------------------------------------
def test_draws_lie_in_their_ranges_and_follow_the_seed() -> None:
    sims = [BatchedTrackSim(512, "circle", delay_choices=[0.0, 0.1, 0.2], randomization=WIDE, seed=s)
            for s in (5, 5, 6)]
    for sim in sims:
        sim.reset()
    a, b, c = sims
    assert np.all((a.mu >= 0.6) & (a.mu <= 1.0)) and a.mu.std() > 0.08  # U(0.6, 1): std 0.115
    assert np.all((a.mass_scale >= 1.0) & (a.mass_scale <= 1.25))
    patch = a.grip_patches
    on = patch.length > 0
    assert 0.4 < on.mean() < 0.6
    assert np.all((patch.length[on] >= 0.05) & (patch.length[on] <= 0.2))
    assert np.all((patch.mu[on] >= 0.4) & (patch.mu[on] <= 0.7)) and np.all((patch.start >= 0) & (patch.start < 1))
    offset = np.round(a.plant_delays - a.delays, 9)
    assert set(offset[a.delays > 0.05]) == {-0.05, 0.0, 0.05, 0.1}
    assert np.all(a.plant_delays >= 0.0) and set(np.round(a.delays, 9)) == {0.0, 0.1, 0.2}
    assert np.all(offset[a.delays == 0.0] >= 0.0)  # a told delay of 0 is never shortened below 0
    for key in ("mu", "mass_scale", "plant_delays", "delays"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert not np.array_equal(a.mu, c.mu)
    # A partial reset redraws only its cars.
    mask = np.zeros(512, dtype=bool)
    mask[:10] = True
    before = a.mu.copy()
    a.reset(mask)
    np.testing.assert_array_equal(a.mu[10:], before[10:])
    assert not np.array_equal(a.mu[:10], before[:10])


def test_off_draws_nothing_and_randomisation_draws_after_the_starts() -> None:
    """``Randomization()`` (and None) is the nominal simulation: the same observations and the same random
    stream; with randomisation the starts (drawn first) are the nominal ones too."""
    def sim(randomization: Randomization | None) -> BatchedTrackSim:
        return BatchedTrackSim(16, ["circle", "oval"], seed=3, resample_tracks=True, delay_choices=[0.0, 0.1],
                               randomization=randomization)
    nominal, off, wide = sim(None), sim(Randomization()), sim(WIDE)
    assert not Randomization().active and not off.physics.per_car and wide.physics.per_car
    first = [s.reset() for s in (nominal, off, wide)]
    for key in first[0]:
        np.testing.assert_array_equal(first[0][key], first[1][key])
        np.testing.assert_array_equal(first[0][key], first[2][key])
    np.testing.assert_array_equal(nominal.delays, wide.delays)
    actions = np.tile([0.1, 0.5], (16, 1))
    for _ in range(30):
        outs = [s.step(actions) for s in (nominal, off)]
        for key in outs[0][0]:
            np.testing.assert_array_equal(outs[0][0][key], outs[1][0][key])
        done = outs[0][2] | outs[0][3]
        nominal.reset(done | (np.arange(16) < 3))
        off.reset(done | (np.arange(16) < 3))
    assert nominal.rng.bit_generator.state == off.rng.bit_generator.state
    np.testing.assert_array_equal(off.mu, np.full(16, off.vehicle.mu))
    np.testing.assert_array_equal(off.plant_delays, off.delays)


# Jitter -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("largest", [4, 12])
def test_jitter_line_is_the_variable_delay_line_car_by_car(largest: int) -> None:
    """`JitterCommandLine` applies what a `VariableDelayLine` per car and channel applies, extras up to
    ``largest`` steps (12: beyond the 5-step period, so commands would overtake and are held back), per-car
    lags changed and cars reset on the way."""
    rng = np.random.default_rng(largest)
    n, repeat, capacity = 6, 5, 15
    lags = rng.integers(0, capacity + 1, n)
    line = JitterCommandLine(lags, n, capacity, largest, repeat)
    singles = [[VariableDelayLine(int(lag)) for _ in range(2)] for lag in lags]
    for k in range(300):
        if k == 150:  # new lags and a reset for two cars, as a simulation's reset does
            rows = np.array([1, 4])
            new = rng.integers(0, capacity + 1, 2)
            line.set_steps(new, rows)
            line.reset(rows)
            for i, lag in zip(rows, new):
                singles[i] = [VariableDelayLine(int(lag)) for _ in range(2)]
        actions = rng.uniform(-1, 1, (n, 2))
        extra = rng.integers(0, largest + 1, n)
        applied = line.feed(actions, repeat, extra)
        for i in range(n):
            for c in range(2):
                expected = singles[i][c].feed(float(actions[i, c]), repeat, int(extra[i]))
                np.testing.assert_array_equal(applied[:, c * n + i], expected)


def test_jitter_draws_an_extra_per_command_with_the_documented_mean() -> None:
    """Jitter of 40 ms: each command's extra is uniform on {0, ..., 4} steps (mean 2, in info["added_delay"]),
    commands keep their order and none acts before its nominal delay; reproducible from the seed."""
    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        sim = BatchedTrackSim(8, "circle", delay=0.1, control_dt=0.05, randomize_start=False, max_time=1e4,
                              randomization=Randomization(jitter=(0.04,)), seed=seed)
        sim.reset()
        added, labels = [], []
        for k in range(500):
            actions = np.zeros((8, 2))
            actions[:, 0] = (k + 1) / 10000.0  # the command's label
            obs, _, _, _, info = sim.step(actions)
            added.append(info["added_delay"])
            labels.append(np.round(obs["steering"][:, 0] * 10000.0).astype(int))
        return np.round(np.array(added) / 0.01).astype(int), np.array(labels)

    steps, labels = run(3)
    np.testing.assert_array_equal(run(3)[0], steps)
    assert set(steps.ravel()) == {0, 1, 2, 3, 4}
    assert abs(steps.mean() - 2.0) < 5 * np.sqrt(2.0 / steps.size)
    assert np.all(np.abs(np.bincount(steps.ravel(), minlength=5) / steps.size - 0.2) < 0.03)
    assert np.all(np.diff(labels, axis=0) >= 0)  # never reordered
    # 100-140 ms at 50 ms periods: at each step's end the command of two steps before acts.
    np.testing.assert_array_equal(labels[2:], np.arange(1, 499)[:, None] * np.ones((1, 8), dtype=int))
    # Each car draws its largest extra from the choices at reset; a car without jitter gets no extra.
    sim = BatchedTrackSim(256, "circle", randomization=Randomization(jitter=(0.0, 0.02, 0.04)), seed=1)
    sim.reset()
    assert set(np.round(sim.jitter, 9)) == {0.0, 0.02, 0.04}
    added = np.array([sim.step(np.zeros((256, 2)))[4]["added_delay"] for _ in range(20)])
    assert np.all(added <= sim.jitter + 1e-12) and np.all(added[:, sim.jitter == 0.0] == 0.0)
    assert added[:, sim.jitter == 0.04].max() == pytest.approx(0.04)


# Bad input ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"mu": (1.0, 0.6)}, "lo <= hi"),
    ({"mu": (0.0, 1.0)}, "positive"),
    ({"mu": 0.7}, "range"),
    ({"mass_scale": (1.0, float("nan"))}, "finite"),
    ({"patch_share": 1.5}, r"\[0, 1\]"),
    ({"patch_length": (0.1, 1.5)}, "within"),
    ({"delay_offsets": ()}, "non-empty"),
    ({"delay_offsets": (0.005,)}, "multiple of the physics step"),
    ({"delay_offsets": ("0.05",)}, "number"),
    ({"noise": {"position": 0.1}}, "SensorNoise"),
    ({"noise_scale": (-1.0, 1.0)}, "non-negative"),
    ({"jitter": (-0.01,)}, "non-negative multiple"),
    ({"jitter": (0.015,)}, "non-negative multiple"),
])
def test_bad_randomisation_is_a_clear_value_error(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Randomization(**kwargs)


def test_from_config_reads_yaml_and_refuses_typos() -> None:
    r = Randomization.from_config({"mu": [0.6, 1.0], "delay_offsets": [0, 0.05], "noise": {"position": 0.1}})
    assert r.mu == (0.6, 1.0) and r.delay_offsets == (0.0, 0.05) and r.noise == SensorNoise(position=0.1)
    assert Randomization.from_config(None) == Randomization() and Randomization.from_config(r) is r
    assert Randomization.from_config(r.params()) == r
    with pytest.raises(ValueError, match="unknown randomization keys"):
        Randomization.from_config({"friction": [0.6, 1.0]})
    with pytest.raises(ValueError, match="unknown randomization.noise keys"):
        Randomization.from_config({"noise": {"pos": 0.1}})
    with pytest.raises(ValueError, match="Randomization"):
        BatchedTrackSim(2, "circle", randomization={"mu": [0.6, 1.0]})
    with pytest.raises(ValueError, match="steer_delay"):
        BatchedTrackSim(2, "circle", steer_delay=0.05, randomization=Randomization(delay_offsets=(0.0, 0.05)))


# Sensor noise ------------------------------------------------------------------------------------------
NOISE = SensorNoise(position=0.1, heading=0.01, speed=0.1, waypoints=0.05)
"""The noise scenario's standard deviations."""


def test_noise_has_the_documented_std_per_car_and_leaves_the_truth() -> None:
    """The observation's error is N(0, std x the car's noise_scale); info, the state and the next step's
    physics are the noise-free twin's; the same seed gives the same noise."""
    n = 4096
    def sim(noise: SensorNoise, seed: int = 9) -> BatchedTrackSim:
        return BatchedTrackSim(n, "lakeside", seed=seed, randomization=Randomization(noise=noise,
                                                                                     noise_scale=(0.5, 2.0)))
    noisy, clean, again, other = sim(NOISE), sim(SensorNoise()), sim(NOISE), sim(NOISE, seed=10)
    assert noisy.randomization.has_noise and not clean.randomization.has_noise
    obs, truth, same, diff = noisy.reset(), clean.reset(), again.reset(), other.reset()
    scale = noisy.noise_scale
    assert np.all((scale >= 0.5) & (scale <= 2.0)) and scale.std() > 0.3
    for key in obs:
        np.testing.assert_array_equal(obs[key], same[key])
    assert not np.array_equal(obs["pose"], diff["pose"])
    actions = np.tile([0.02, 0.3], (n, 1))
    for _ in range(3):
        obs, _, _, _, info = noisy.step(actions)
        truth, _, _, _, info_clean = clean.step(actions)
    for key in info:
        np.testing.assert_array_equal(info[key], info_clean[key], err_msg=key)
    np.testing.assert_array_equal(noisy._state, clean._state)
    errors = {"position": (obs["pose"][:, :2] - truth["pose"][:, :2]), "speed": obs["speed"] - truth["speed"],
              "heading": (obs["pose"][:, 2:] - truth["pose"][:, 2:] + np.pi) % (2 * np.pi) - np.pi,
              "waypoints": (obs["waypoints"] - truth["waypoints"]).reshape(n, -1)}
    for name, err in errors.items():
        sd = getattr(NOISE, name)
        z = err / (sd * scale[:, None])  # unit normal when the car's std is sd x its scale
        assert abs(z.mean()) < 0.05 and z.std() == pytest.approx(1.0, rel=0.05), name
    assert np.all(obs["pose"][:, 2] >= -np.pi) and np.all(obs["pose"][:, 2] < np.pi)
    np.testing.assert_array_equal(noisy._last_waypoints, truth["waypoints"])  # the kept waypoints are exact
    # A partial reset gives its cars a new reading; the others keep the step's (their state did not change).
    mask = np.arange(n) < 100
    after = noisy.reset(mask)
    for key in obs:
        np.testing.assert_array_equal(after[key][~mask], obs[key][~mask], err_msg=key)
    z = (after["pose"][mask, :2] - noisy._state[:2, mask].T) / (NOISE.position * noisy.noise_scale[mask, None])
    assert z.std() == pytest.approx(1.0, rel=0.15)


def test_batched_noise_is_the_single_envs_noise_scenario() -> None:
    """`add_sensor_noise` of one car with scale 1 draws the single env's noise: the same numbers from the same
    stream (the env's np_random seeded as Gymnasium does, from ``reset(seed=)``)."""
    noisy, clean = (TrackFollowEnv("lakeside", scenario=sc) for sc in ("noise", "nominal"))
    start = {"s": 200.0, "n": 1.0, "heading": 0.05, "speed": 15.0}
    obs, _ = noisy.reset(seed=5, options=start)
    truth, _ = clean.reset(seed=5, options=start)
    batch = {k: v[None].copy() for k, v in truth.items()}
    add_sensor_noise(batch, SCENARIOS["noise"].noise, np.random.default_rng(5), np.ones(1), speed_bound(clean.task.vehicle))
    for key in obs:
        np.testing.assert_allclose(batch[key][0], obs[key], rtol=0, atol=1e-12, err_msg=key)
    assert np.abs(batch["pose"][0] - truth["pose"]).max() > 1e-3


# The training plumbing ---------------------------------------------------------------------------------
def test_the_policy_is_told_the_nominal_delay() -> None:
    """The SB3 adapter's delay feature is each car's told delay, not its plant's."""
    from mpc_gym.sb3_vec_env import BatchedSB3VecEnv
    from mpc_gym.wrappers import DELAY_SCALE

    venv = BatchedSB3VecEnv(64, ["circle"], delay_choices=[0.1, 0.2], slots=4, delay_feature=True, seed=1,
                            randomization=Randomization(delay_offsets=(0.05, 0.1)))
    features = venv.reset()
    sim = venv.sim
    assert sim.delay == pytest.approx(0.2) and np.all(sim.plant_delays >= sim.delays + 0.05 - 1e-12)
    np.testing.assert_allclose(features[:, -1] * DELAY_SCALE, sim.delays, rtol=1e-6)


def test_train_ppo_builds_the_randomised_training_env() -> None:
    from agents.train_ppo import load_config, make_training_env

    sets = ["run.randomization.mu=[0.6,1.0]", "run.randomization.delay_offsets=[0,0.05]",
            "run.randomization.noise.position=0.1"]
    cfg = load_config(task="smoke", sets=sets)
    venv = make_training_env(cfg)
    assert venv.venv.venv.sim.randomization == Randomization(mu=(0.6, 1.0), delay_offsets=(0.0, 0.05),
                                                             noise=SensorNoise(position=0.1))
    assert not make_training_env(load_config(task="smoke")).venv.venv.sim.randomization.active
    with pytest.raises(ValueError, match="vec_env: batched"):
        make_training_env(load_config(task="smoke", sets=sets + ["run.vec_env=dummy"]))
