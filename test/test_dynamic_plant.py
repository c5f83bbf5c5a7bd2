# Copyright 2026 kite_mpc developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The dynamic plant (point mass on the tether, forces): closed forms, actuator, sensor, failures.

Each physics test switches off what its closed form leaves out (gravity, shear, tether
drag, gusts, noise) with the plant's own parameters, so a wrong sign or factor in one
force of kite_mpc.dynamic_plant fails the test that isolates it.
"""

from dataclasses import replace
import math

from kite_mpc.dynamic_plant import DynamicPlant
from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.local_model import KiteParams
from kite_mpc.path import to_cartesian
from kite_mpc.plant import KitePlant, PlantFailure, PlantParams
from kite_mpc.plants import make_plant
from kite_mpc.sphere import local_basis
import numpy as np
import pytest

#: the plant node stops on a crash or a bad parameter: no timing
#: (untimed: by file, beside the real-time group: conftest.py)
pytestmark = pytest.mark.untimed

KITE = KiteParams()
R = 200.0
#: the dynamic plant with nothing random and nothing the closed forms leave out
IDEAL = dict(fidelity='dynamic', tether_length=R, gravity=0.0, shear_exponent=0.0,
             tether_drag_coefficient=0.0, tether_diameter=0.0, gust_intensity=0.0,
             position_noise=0.0, velocity_noise=0.0, position_bias=0.0,
             actuator_dead_time=0.0, actuator_rate_limit=100.0, roll_time_constant=0.01)


def _plant(kite=KITE, **kw):
    return make_plant(PlantParams(**dict(IDEAL, **kw)), kite)


def test_factory_builds_the_plant_of_the_fidelity_and_kiteplant_refuses_dynamic():
    assert isinstance(make_plant(PlantParams(fidelity='dynamic'), KITE), DynamicPlant)
    assert isinstance(make_plant(PlantParams(fidelity='realistic'), KITE), KitePlant)
    assert make_plant(PlantParams(fidelity='dynamic'), KITE).noisy
    assert not make_plant(PlantParams(), KITE).noisy
    with pytest.raises(ValueError, match='make_plant'):
        KitePlant(PlantParams(fidelity='dynamic'), KITE)
    with pytest.raises(ValueError, match='actuator_rate_limit'):
        make_plant(PlantParams(fidelity='dynamic', actuator_rate_limit=0.0), KITE)
    with pytest.raises(ValueError, match='tether_density'):
        make_plant(PlantParams(fidelity='dynamic', tether_density=-1.0), KITE)


def _wind_parts(plant, m):
    """Return (W cos(beta) cos(phi) - v_r, w along the velocity, w across it) [m/s]."""
    east, north, normal = local_basis(m.phi, m.beta)
    w = plant.wind_at(m.beta) * np.array([1.0, 0.0, 0.0])
    t = math.sin(m.heading) * east + math.cos(m.heading) * north
    along = float(w @ t)
    tangential = w - float(w @ normal) * normal
    across = math.sqrt(max(0.0, float(tangential @ tangential) - along ** 2))
    return float(w @ normal) - plant.reel_out_speed, along, across


def test_straight_crosswind_flight_settles_at_loyds_speed_and_pulls_loyds_force():
    # no gravity, shear or tether: a light kite at zero roll flies at the speed where the
    # aerodynamic force is radial, |w_t - v| = E (w_n - v_r), i.e. Loyd's
    # v = E v_w (cos(beta) cos(phi) - f) for large E; the tether takes that force.
    # (the kite's inertia makes it lag the moving equilibrium by ~ its mass: 0.2 % at 0.5 kg)
    kite = replace(KITE, mass=0.5)
    c_d = KITE.lift_coefficient / 10.0                      # E = 10
    plant = _plant(kite, drag_coefficient=c_d, wind_speed=10.0, step_size=5e-4)
    plant.reset(phi=0.0, beta=math.radians(30.0), heading=math.radians(90.0), roll=0.0)
    E = KITE.lift_coefficient / c_d
    k_lift = 0.5 * kite.air_density * kite.wing_area * kite.lift_coefficient
    for _ in range(3):
        plant.advance(0.0, 0.3)
        m = plant.true_state()
        radial, along, across = _wind_parts(plant, m)
        exact = along + math.sqrt(E ** 2 * radial ** 2 - across ** 2)
        assert m.speed == pytest.approx(exact, rel=2.5e-3)
        # Loyd's formula leaves out the wind's tangential part: here up to 5 m/s
        loyd = E * 10.0 * (math.cos(m.beta) * math.cos(m.phi) - 1.0 / 3.0)
        assert m.speed == pytest.approx(loyd + along, rel=0.01)
        assert m.speed == pytest.approx(loyd, abs=math.hypot(along, across))
        # tension = |aerodynamic force| + centripetal term (the force is radial)
        aero = k_lift * (1.0 + E ** 2) * radial ** 2 * math.sqrt(1.0 + 1.0 / E ** 2)
        assert m.tension == pytest.approx(aero + kite.mass * m.speed ** 2 / R, rel=5e-3)
        assert m.tension == pytest.approx(k_lift * E ** 2 * radial ** 2, rel=0.03)  # Loyd
        assert not m.slack


@pytest.mark.parametrize('roll_deg', [5.0, 15.0])
def test_constant_roll_without_gravity_or_wind_flies_a_circle_of_radius_m_over_lift(roll_deg):
    # lift the only force: speed constant, geodesic curvature 1 / R_turn with
    # R_turn = m / (1/2 rho A C_L sin(psi)) (eq. (1)'s radius); on the sphere of radius r
    # the circle's radius in space is a = 1 / sqrt(1 / R_turn^2 + 1 / r^2).
    psi = math.radians(roll_deg)
    plant = _plant(wind_speed=0.0, drag_coefficient=0.0)
    v = 25.0
    plant.reset(phi=0.0, beta=math.radians(40.0), heading=0.0, roll=psi, speed=v)
    k_lift = 0.5 * KITE.air_density * KITE.wing_area * KITE.lift_coefficient
    r_turn = KITE.mass / (k_lift * math.sin(psi))
    a = 1.0 / math.sqrt(1.0 / r_turn ** 2 + 1.0 / R ** 2)
    period = 2.0 * math.pi * a / v
    p0 = to_cartesian(plant.true_state().phi, plant.true_state().beta, R)
    dt = period / 400.0
    chord, speeds, tension = [], [], []
    for _ in range(400):
        plant.advance(psi, dt)
        m = plant.true_state()
        chord.append(np.linalg.norm(to_cartesian(m.phi, m.beta, R) - p0))
        speeds.append(m.speed)
        tension.append(m.tension)
    assert max(chord) == pytest.approx(2.0 * a, rel=1e-4)      # diameter
    assert chord[-1] < 1e-3 * a                                 # closed after one period
    assert np.ptp(speeds) < 1e-6 * v
    # radial balance: T = lift cos(psi) + m v^2 / r
    np.testing.assert_allclose(tension, k_lift * v ** 2 * math.cos(psi)
                               + KITE.mass * v ** 2 / R, rtol=1e-6)
    assert 2.0 * a == pytest.approx(2.0 * r_turn, rel=(r_turn / R) ** 2)   # flat limit


def test_positive_roll_turns_right():
    plant = _plant(wind_speed=0.0, drag_coefficient=0.0)
    plant.reset(phi=0.0, beta=0.5, heading=0.0, roll=0.2, speed=25.0)   # flying north
    plant.advance(0.2, 0.5)
    m = plant.true_state()
    assert m.heading > 0.1 and m.phi > 0.0                    # towards east = right


def test_energy_on_the_sphere_without_lift_and_wind_is_conserved_and_the_tether_goes_slack():
    # no aerodynamic force: a bead on the sphere under gravity, with a straight rigid
    # tether turning about the ground station (weight: half of it, inertia: a third)
    kite = replace(KITE, lift_coefficient=0.0)
    plant = _plant(kite, wind_speed=0.0, drag_coefficient=0.0, gravity=9.81,
                   tether_diameter=0.01, tether_density=724.0)
    m_t = 724.0 * math.pi * 0.25e-4 * R
    assert plant.mass == pytest.approx(KITE.mass + m_t / 3.0)
    assert plant.weight_mass == pytest.approx(KITE.mass + m_t / 2.0)
    plant.reset(phi=0.3, beta=math.radians(50.0), heading=1.0, roll=0.0, speed=15.0)

    def energy():
        m = plant.true_state()
        return (0.5 * plant.mass * m.speed ** 2
                + plant.weight_mass * 9.81 * R * math.sin(m.beta)), m
    e0, _ = energy()
    slack = []
    for _ in range(40):
        plant.advance(0.0, 0.05)
        e, m = energy()
        assert e == pytest.approx(e0, rel=1e-7)
        slack.append(m.slack)
        # T = m_i v^2 / r - m_g g sin(beta): negative (a pushing tether) at these speeds
        assert m.tension == pytest.approx(plant.mass * m.speed ** 2 / R - plant.weight_mass
                                          * 9.81 * math.sin(m.beta), rel=1e-9)
    assert all(slack) and plant.slack_seen
    with pytest.raises(PlantFailure) as failure:               # it falls to the ground
        plant.advance(0.0, 30.0)
    assert failure.value.reason == 'ground'
    assert 'min_elevation' in str(failure.value)


def test_non_finite_state_raises_plant_failure():
    plant = _plant(wind_speed=10.0, drag_coefficient=0.1)
    plant.reset(phi=0.0, beta=0.5, heading=1.0, speed=1e200)
    with pytest.raises(PlantFailure) as failure:
        plant.advance(0.0, 0.05)
    assert failure.value.reason == 'non_finite'


def test_command_acts_after_the_dead_time_only():
    plant = _plant(wind_speed=10.0, drag_coefficient=0.1, actuator_dead_time=0.05,
                   roll_time_constant=0.2)
    plant.reset(phi=0.0, beta=0.45, heading=1.0, roll=0.0)
    rolls, times = [], []
    for _ in range(20):
        plant.advance(0.2, 0.01)                                 # step at t = 0
        m = plant.true_state()
        rolls.append(m.roll)
        times.append(m.time)
    rolls, times = np.array(rolls), np.array(times)
    assert np.all(rolls[times <= 0.05 + 1e-9] == 0.0)
    assert np.all(rolls[times > 0.06] > 0.0)
    # the lag afterwards: first order with tau = 0.2 s (RK4 over 0.01 s steps)
    after = times - 0.05
    expected = 0.2 * (1.0 - np.exp(-after[after > 0] / 0.2))
    np.testing.assert_allclose(rolls[after > 0], expected, rtol=1e-6)


def test_roll_rate_never_exceeds_the_actuator_limit():
    limit = 0.7
    plant = _plant(wind_speed=10.0, drag_coefficient=0.1, actuator_rate_limit=limit,
                   roll_time_constant=0.1, actuator_dead_time=0.03)
    plant.reset(phi=0.0, beta=0.45, heading=1.0, roll=0.0)
    dt = 0.01
    rolls = [0.0]
    for k in range(200):
        plant.advance(KITE.psi_max * (1.0 if (k // 20) % 2 == 0 else -1.0), dt)
        rolls.append(plant.true_state().roll)
    rates = np.abs(np.diff(rolls)) / dt
    assert rates.max() <= limit * (1.0 + 1e-9)
    assert rates.max() > 0.99 * limit                            # the limit was active


def _noise_run(seed, n=400, duration=110.0):
    # kites at rest in still air, no gravity: the measurement error is the sensor's alone
    p = PlantParams(**dict(IDEAL, wind_speed=0.0, drag_coefficient=0.0, position_noise=0.3,
                           velocity_noise=0.2, position_bias=0.5,
                           position_bias_time_constant=20.0, step_size=0.1, seed=seed))
    plant = make_plant(p, KITE)
    plant.reset(phi=np.linspace(-0.5, 0.5, n), beta=0.4, heading=0.0, speed=0.0)
    east, north, ve = [], [], []
    for _ in range(int(duration)):
        plant.advance(0.0, 1.0)
        m, t = plant.measure(), plant.true_state()
        east.append((m.phi - t.phi) * R * np.cos(t.beta))
        north.append((m.beta - t.beta) * R)
        ve.append(m.phi_dot * R * np.cos(m.beta))
    return np.array(east), np.array(north), np.array(ve), p


def test_sensor_has_white_noise_and_a_wandering_bias_of_the_stated_statistics():
    east, north, ve, p = _noise_run(seed=3)
    for err in (east, north):
        # white part: a one-second difference is the white noise twice (the bias moves
        # by sigma_b sqrt(2 (1 - exp(-dt / tau_b))) = 0.16 m in 1 s)
        white = np.std(np.diff(err, axis=0)) / math.sqrt(2.0)
        drift = p.position_bias * math.sqrt(1.0 - math.exp(-1.0 / 20.0))
        assert white == pytest.approx(math.sqrt(p.position_noise ** 2 + drift ** 2), rel=0.05)
        # the bias: the error averaged over 5 s, across kites, has the bias' std
        assert np.std(err[:5].mean(axis=0)) == pytest.approx(
            math.sqrt(p.position_bias ** 2 + p.position_noise ** 2 / 5.0), rel=0.12)
    # it wanders: 5 s means 20 s apart correlate as ~exp(-20 / 20) = 0.37 (0.34 with the
    # white part), 100 s apart not at all (both axes pooled: 800 kite-axes)
    both = np.concatenate([east, north], axis=1)
    window = both[:5].mean(axis=0)
    rho = np.corrcoef(window, both[20:25].mean(axis=0))[0, 1]
    assert 0.22 < rho < 0.5
    assert abs(np.corrcoef(window, both[100:105].mean(axis=0))[0, 1]) < 0.15
    assert np.std(ve) == pytest.approx(p.velocity_noise, rel=0.05)


def test_same_seed_same_numbers_other_seed_other_numbers():
    def run(seed):
        plant = make_plant(PlantParams(fidelity='dynamic', seed=seed), KITE)
        out = []
        for k in range(60):
            plant.advance(0.1 * math.sin(0.3 * k), 0.05)
            m = plant.measure()
            out.append((m.phi, m.beta, m.phi_dot, m.beta_dot, m.speed, m.tension))
        return np.array(out)
    a, b, c = run(4), run(4), run(5)
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-4


def test_an_array_of_kites_flies_as_the_same_kites_one_by_one():
    starts = [(0.0, 0.45, 1.0), (0.2, 0.35, -2.0), (-0.3, 0.6, 2.5)]
    quiet = PlantParams(**dict(IDEAL, gravity=9.81, shear_exponent=0.14,
                               tether_drag_coefficient=1.0, tether_diameter=0.01,
                               actuator_dead_time=0.05, actuator_rate_limit=0.7))
    many = make_plant(quiet, KITE)
    many.reset(*(np.array(x) for x in zip(*starts)))
    for k in range(40):
        many.advance(np.array([0.1, -0.2, 0.05]) * math.cos(0.2 * k), 0.05)
    for i, (phi, beta, chi) in enumerate(starts):
        one = make_plant(quiet, KITE)
        one.reset(phi, beta, chi)
        for k in range(40):
            one.advance(np.array([0.1, -0.2, 0.05])[i] * math.cos(0.2 * k), 0.05)
        a, b = many.true_state(), one.true_state()
        for name in ('phi', 'beta', 'speed', 'heading', 'roll', 'tension'):
            assert getattr(a, name)[i] == pytest.approx(getattr(b, name), rel=1e-9, abs=1e-12)


def test_one_kite_costs_less_than_the_kinematic_realistic_plant():
    # 10 s of flight at 0.01 s steps in 0.05 s ticks with a measurement per tick, both
    # plants in the same run (the machine is shared: a ratio, not a wall-clock bound)
    import time

    def cost(fidelity):
        plant = make_plant(PlantParams(fidelity=fidelity, seed=1), KITE)
        start = time.perf_counter()
        for k in range(200):
            try:
                plant.advance(0.1 * math.sin(0.05 * k), 0.05)
            except PlantFailure:          # flown without a controller: it may crash
                plant.reset()
            plant.measure()
        return time.perf_counter() - start
    # interleaved, the best of five each: a burst of load elsewhere hits both alike
    pairs = [(cost('realistic'), cost('dynamic')) for _ in range(5)]
    kinematic, dynamic = min(p[0] for p in pairs), min(p[1] for p in pairs)
    assert dynamic < 0.6 * kinematic, (dynamic, kinematic)


def test_the_shipped_kite_speed_varies_strongly_around_the_eight_under_the_guidance_law():
    setup = sc.load_setup()
    scenario = replace(sc.scenarios_by_name(['eight_dynamic'])[0], duration=12.0)
    controller = ctl.make_controller('guidance', setup.kite, 12.0, setup.sample_period,
                                     setup.budget)
    setup = replace(setup, guidance=replace(setup.guidance, lookahead=12.0))
    tr = sc.simulate(setup, scenario, controller, seed=1)
    assert tr.meta['failure'] is None and tr.meta['fidelity'] == 'dynamic'
    assert tr.meta['slack'] is False                                   # the tether pulls
    assert len(tr.time) == int(round(12.0 / setup.sample_period)) + 1
    # noisy: the law sees the measurement, the metrics the true state
    assert np.nanmax(np.abs(tr.d - tr.d_true)) > 0.05
    assert np.nanmax(np.abs(tr.d_true[tr.time > 6.0])) < 15.0          # it tracks
    speed = tr.speed[tr.time > 3.0]
    assert speed.max() - speed.min() > 10.0                            # 14-34 m/s


def test_a_crashing_kite_ends_the_evaluation_run_with_the_reason():
    setup = sc.load_setup()
    # no wind, hardly any lift, 3 g: the tether goes slack and the kite falls
    setup = replace(setup, kite=replace(setup.kite, lift_coefficient=0.05),
                    dynamic=replace(setup.dynamic, wind_speed=0.1, gravity=30.0))
    scenario = replace(sc.scenarios_by_name(['eight_dynamic'])[0], duration=30.0)
    tr = sc.simulate(setup, scenario, ctl.make_controller(
        'guidance', setup.kite, setup.lookahead, setup.sample_period, setup.budget), seed=1)
    assert tr.meta['failure'].startswith('ground') and tr.meta['slack'] is True
    assert tr.time[-1] < 29.0 and np.all(np.isfinite(tr.phi_true))


@pytest.mark.integration
def test_plant_node_stops_on_a_crash_with_one_error_and_publishes_nothing_more(ros):
    import time
    from ros_processes import diag_level, Probe, RosProcess
    namespace = '/it_dynamic_crash'
    probe = Probe(namespace)
    # no wind, hardly any lift, low: the tether goes slack at once and the kite falls to
    # the ground within about 5 s of simulated time
    process = RosProcess('plant', namespace, {
        'plant.fidelity': 'dynamic', 'plant.wind_speed': 0.1, 'kite.lift_coefficient': 0.05,
        'plant.initial_elevation': 0.25, 'plant.wait_for_command': False})
    try:
        status = probe.wait_for(lambda: (lambda s: s if s is not None and diag_level(s) == 2
                                         else None)(probe.last_status('plant')), 40.0)
        assert status is not None, process.output()[-3000:]
        assert 'ground' in status.message
        with probe.lock:
            count = len(probe.states)
        time.sleep(1.5)
        with probe.lock:
            assert len(probe.states) == count              # nothing new after the crash
        assert count >= 1 and process.alive()
        errors = [line for line in process.output().splitlines() if '[ERROR]' in line]
        assert len(errors) == 1 and 'ground' in errors[0], errors
        slack = [line for line in process.output().splitlines() if 'went slack' in line]
        assert len(slack) == 1 and '[WARN]' in slack[0], slack     # said once
    finally:
        process.stop()
        probe.close()


@pytest.mark.integration
def test_a_bad_dynamic_plant_parameter_stops_the_node_naming_it(ros):
    from ros_processes import run_to_exit
    code, output = run_to_exit('plant', {'plant.fidelity': 'dynamic',
                                         'plant.actuator_rate_limit': 0.0},
                               timeout=60.0, namespace='/it_dynamic_bad')
    assert code == 2 and 'plant.actuator_rate_limit' in output, output
