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


"""Path on the sphere: shape, arc length, curvature, projection and crossing guard, CSV."""

import math
from pathlib import Path

from hypothesis import given, settings, strategies as st
from kite_mpc.local_model import KiteParams
from kite_mpc.path import (check_flyable, from_cartesian, kite_turn_radius_min, local_basis,
                           make_path, PathParams, read_csv_table, to_cartesian, UnflyablePathError,
                           write_csv_table)
from kite_mpc.tracking import PathTracker, Projection
import numpy as np
import pytest

R = 200.0
SHIPPED_CSV = Path(__file__).resolve().parents[1] / 'config' / 'paths' / \
    'ocp_like_figure_eight.csv'
EIGHT = make_path(PathParams(), R)
ELLIPSE = make_path(PathParams(shape='ellipse', height=math.radians(30)), R)
CIRCLE = make_path(PathParams(shape='great_circle'), R)


def _station_view(phi, beta):
    """Screen coordinates seen from the ground station looking downwind."""
    return -np.asarray(phi), np.asarray(beta)


def _signed_area(x, y):
    return 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)


def test_lemniscate_spans_the_full_width_and_height_and_crosses_at_the_centre():
    p = PathParams()
    phi, beta = EIGHT.sample(4000)
    assert np.ptp(phi) == pytest.approx(p.width, rel=1e-5)
    assert np.ptp(beta) == pytest.approx(p.height, rel=1e-5)
    assert 0.5 * (beta.max() + beta.min()) == pytest.approx(p.center_elevation, abs=1e-7)
    # the centre is on the path twice: s = 0 and s = length / 2
    for s in (0.0, 0.5 * EIGHT.length):
        assert np.allclose(EIGHT.point(s), (p.center_azimuth, p.center_elevation), atol=1e-9)


@pytest.mark.parametrize('path', [EIGHT, ELLIPSE, CIRCLE], ids=['eight', 'ellipse', 'circle'])
def test_parameter_is_arc_length_in_metres_on_the_sphere(path):
    s = np.linspace(0.0, path.length, 40001)
    xyz = to_cartesian(*path.point(s), R)
    chords = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    speed = chords / np.diff(s)
    assert np.max(np.abs(speed - 1.0)) < 1e-4
    assert np.sum(chords) == pytest.approx(path.length, rel=1e-6)


def test_great_circle_length_is_two_pi_r_and_it_does_not_bend():
    assert CIRCLE.length == pytest.approx(2.0 * math.pi * R, rel=1e-9)
    s = np.linspace(0.0, CIRCLE.length, 997)
    assert np.max(np.abs(CIRCLE.curvature(s))) < 1e-7
    # all points in the plane through the ground station normal to x0 x t0
    normal = np.cross(CIRCLE.point_xyz(0.0), CIRCLE.tangent_xyz(0.0))
    assert np.max(np.abs(CIRCLE.point_xyz(s) @ normal)) < 1e-9


@given(st.floats(-2000.0, 2000.0))
@settings(max_examples=40, deadline=None)
def test_point_tangent_and_curvature_are_periodic_in_arc_length(s):
    for path in (EIGHT, ELLIPSE):
        for f in (path.point, path.tangent, path.curvature):
            assert np.allclose(f(s), f(s + path.length), atol=1e-9)


@pytest.mark.parametrize('path', [EIGHT, ELLIPSE], ids=['eight', 'ellipse'])
def test_tangent_is_the_unit_derivative_of_the_point(path):
    s = np.linspace(0.0, path.length, 301)
    h = 1e-4
    (p0, b0), (p1, b1) = path.point(s - h), path.point(s + h)
    east = R * np.cos(path.point(s)[1]) * (p1 - p0) / (2 * h)
    north = R * (b1 - b0) / (2 * h)
    te, tn = path.tangent(s)
    assert np.allclose(np.hypot(te, tn), 1.0)
    assert np.allclose(te, east, atol=1e-6) and np.allclose(tn, north, atol=1e-6)


@pytest.mark.parametrize('path', [EIGHT, ELLIPSE], ids=['eight', 'ellipse'])
def test_geodesic_curvature_equals_the_turning_of_the_heading_against_a_great_circle(path):
    # Along a great circle dchi/ds = tan(beta) sin(chi) / r (Clairaut); a path turning
    # LEFT (kappa > 0) has its heading chi (clockwise) fall behind that.
    s = np.linspace(0.0, path.length, 401)
    h = 1e-3
    dchi = np.angle(np.exp(1j * (path.heading(s + h) - path.heading(s - h)))) / (2 * h)
    _, beta = path.point(s)
    kappa_fd = np.tan(beta) * np.sin(path.heading(s)) / R - dchi
    assert np.allclose(path.curvature(s), kappa_fd, atol=1e-5)


def test_clockwise_ellipse_runs_clockwise_seen_from_the_ground_station():
    for clockwise in (True, False):
        path = make_path(PathParams(shape='ellipse', clockwise=clockwise), R)
        x, y = _station_view(*path.sample(500))
        assert (_signed_area(x, y) < 0.0) == clockwise  # negative area: clockwise
        # at the top it moves to the ground station's right (towards -phi)
        s_top = np.argmax(y) * path.length / 500
        assert (path.tangent(s_top)[0] < 0.0) == clockwise


def test_clockwise_eight_flies_up_through_the_crossing_and_its_right_lobe_clockwise():
    for clockwise in (True, False):
        path = make_path(PathParams(clockwise=clockwise), R)
        assert (path.tangent(0.0)[1] > 0.0) == clockwise
        assert (path.tangent(0.5 * path.length)[1] > 0.0) == clockwise
        x, y = _station_view(*path.sample(1000))
        right = x > 0.0
        y = y - PathParams().center_elevation
        lobe_area = _signed_area(np.where(right, x, 0.0), np.where(right, y, 0.0))
        assert (lobe_area < 0.0) == clockwise


def test_cartesian_frame_is_rep103_and_local_basis_is_east_north_up():
    xyz = to_cartesian(0.0, 0.0, R)
    assert np.allclose(xyz, [R, 0.0, 0.0])                       # downwind
    assert np.allclose(to_cartesian(0.5 * math.pi, 0.0), [0.0, 1.0, 0.0])  # left
    phi, beta = 0.3, 0.5
    assert np.allclose(from_cartesian(to_cartesian(phi, beta, 7.0)), (phi, beta))
    east, north, normal = local_basis(phi, beta)
    assert np.allclose(np.cross(east, north), normal)
    assert np.allclose(normal, to_cartesian(phi, beta))
    h = 1e-6
    assert np.allclose((to_cartesian(phi + h, beta) - to_cartesian(phi - h, beta)) / (2 * h),
                       math.cos(beta) * east, atol=1e-8)


# --------------------------------------------------------------------- projection


def _away_from_crossings(path, s, margin):
    half = 0.5 * path.length
    return min(abs(path.wrap_s(s)), abs(path.wrap_s(s - half))) > margin


@given(st.floats(0.0, 1.0), st.floats(-9.0, 9.0).filter(lambda x: abs(x) > 1e-3))
@settings(max_examples=60, deadline=None)
def test_points_beside_the_path_project_back_with_the_sign_of_their_side(frac, d):
    path = EIGHT
    s = frac * path.length
    if not _away_from_crossings(path, s, 40.0):
        s = s + 80.0
    phi, beta, _ = path.offset_point(s, d)
    proj = PathTracker(path, reacquire_distance=10.0).project(phi, beta)   # global
    assert proj.d == pytest.approx(d, abs=1e-7)
    assert abs(path.wrap_s(proj.s_q - s)) < 1e-6
    # left of travel seen from outside: d > 0 <=> kite on the n x t side of Q
    left = np.cross(proj.q_xyz, proj.t_xyz)
    assert np.sign(np.dot(proj.k_xyz - proj.q_xyz, left)) == np.sign(d)


def test_left_of_travel_on_a_clockwise_ellipse_is_outside_it():
    # clockwise seen from the ground station = counter-clockwise seen from outside,
    # where left is measured (local_model): the inside is on the left, d > 0.
    path = ELLIPSE
    p = path.params
    inside = PathTracker(path, 10.0).project(p.center_azimuth, p.center_elevation + 0.1 * p.height)
    assert inside.d > 0.0


@given(st.floats(0.0, 1.0), st.floats(1.0, 40.0))
@settings(max_examples=30, deadline=None)
def test_reference_point_is_lookahead_ahead_along_the_path(frac, lookahead):
    s = frac * EIGHT.length
    phi, beta, _ = EIGHT.offset_point(s, 2.0)
    tracker = PathTracker(EIGHT, 10.0, lookahead=lookahead)
    proj = tracker.project(phi, beta)
    assert EIGHT.wrap_s(proj.s_r - proj.s_q) == pytest.approx(lookahead, abs=1e-9)
    assert np.allclose((proj.phi_r, proj.beta_r), EIGHT.point(proj.s_q + lookahead))


def _sweep_through_crossing(delta, guarded):
    """Project points parallel to branch A at offset delta through the crossing at s = 0."""
    s = np.linspace(-30.0, 30.0, 241)
    phi, beta, heading = EIGHT.offset_point(s, delta)
    tracker = PathTracker(EIGHT, reacquire_distance=10.0, lookahead=15.0)
    d, s_q = [], []
    for i in range(len(s)):
        if guarded:
            pr = tracker.project(phi[i], beta[i], math.sin(heading[i]), math.cos(heading[i]))
        else:   # naive: global nearest point every time
            pr = PathTracker(EIGHT, 10.0).project(phi[i], beta[i])
        d.append(pr.d)
        s_q.append(pr.s_q)
    return np.array(d), np.array(s_q), s


@pytest.mark.parametrize('delta', [3.0, -3.0, 8.0, -8.0])
def test_crossing_guard_keeps_d_where_the_naive_nearest_point_jumps_branch(delta):
    d, s_q, s = _sweep_through_crossing(delta, guarded=True)
    assert np.allclose(d, delta, atol=1e-7)
    assert np.max(np.abs(EIGHT.wrap_s(s_q - s))) < 1e-6
    d_naive, s_naive, _ = _sweep_through_crossing(delta, guarded=False)
    # the naive projection picks the other branch near the crossing and flips d
    assert np.any(np.sign(d_naive) != np.sign(delta))
    assert np.max(np.abs(EIGHT.wrap_s(s_naive - s))) > 0.4 * EIGHT.length


def test_global_search_prefers_the_branch_that_needs_the_smaller_heading_change():
    phi, beta = EIGHT.point(0.0)       # the crossing: both branches at distance 0
    for s_branch in (0.0, 0.5 * EIGHT.length):
        te, tn = EIGHT.tangent(s_branch)
        tracker = PathTracker(EIGHT, 10.0)
        proj = tracker.project(phi + 1e-6, beta, 0.9 * te + 0.1 * tn, 0.9 * tn - 0.1 * te)
        assert abs(EIGHT.wrap_s(proj.s_q - s_branch)) < 1e-3
        assert proj.global_search


def test_tracker_searches_globally_again_beyond_the_reacquisition_distance():
    tracker = PathTracker(EIGHT, reacquire_distance=5.0)
    phi, beta, _ = EIGHT.offset_point(100.0, 1.0)
    assert tracker.project(phi, beta).global_search
    assert not tracker.project(phi, beta).global_search
    phi, beta, _ = EIGHT.offset_point(100.0, 7.0)      # beyond 5 m: look globally
    proj = tracker.project(phi, beta)
    assert proj.global_search and proj.d == pytest.approx(7.0, abs=1e-6)
    tracker.reset()
    assert tracker.project(phi, beta).global_search


def test_tracker_projects_arrays_of_kites_like_single_kites():
    s = np.linspace(5.0, EIGHT.length - 5.0, 37)
    d = np.linspace(-9.0, 9.0, 37)
    phi, beta, heading = EIGHT.offset_point(s, d)
    batch = PathTracker(EIGHT, 10.0, 15.0).project(phi, beta, np.sin(heading), np.cos(heading))
    for i in range(0, 37, 6):
        one = PathTracker(EIGHT, 10.0, 15.0).project(phi[i], beta[i], math.sin(heading[i]),
                                                     math.cos(heading[i]))
        assert batch.d[i] == pytest.approx(one.d, abs=1e-9)
        assert batch.s_q[i] == pytest.approx(one.s_q, abs=1e-9)
    assert np.allclose(batch.d, d, atol=1e-7)


# ------------------------------------------------------------------- CSV and checks


def test_csv_table_round_trip_gives_the_same_path(tmp_path):
    phi, beta = EIGHT.sample(200)
    file = tmp_path / 'eight.csv'
    write_csv_table(file, phi, beta, comment='round trip\nsecond line')
    assert file.read_text().startswith('# round trip\n# second line\nphi_deg,beta_deg\n')
    back = make_path(PathParams(shape='csv', csv_file=str(file)), R)
    assert back.length == pytest.approx(EIGHT.length, rel=1e-6)
    s = np.linspace(0.0, EIGHT.length, 2000, endpoint=False)
    gap = R * np.linalg.norm(back.point_xyz(s) - EIGHT.point_xyz(s), axis=-1)
    assert np.max(gap) < 1e-2       # [m]


def test_csv_in_radians_with_a_closing_point_reads_the_same(tmp_path):
    phi, beta = EIGHT.sample(64)
    file = tmp_path / 'eight_rad.csv'
    rows = ['phi_rad,beta_rad'] + [f'{float(p)!r},{float(b)!r}' for p, b in zip(phi, beta)]
    rows.append(f'{float(phi[0])!r},{float(beta[0])!r}')        # closed explicitly
    file.write_text('\n'.join(rows) + '\n')
    p2, b2 = read_csv_table(str(file))
    assert np.array_equal(p2, phi) and np.array_equal(b2, beta)


def test_csv_table_listed_the_other_way_round_is_flown_in_the_requested_sense(tmp_path):
    phi, beta = EIGHT.sample(128)
    file = tmp_path / 'reversed.csv'
    write_csv_table(file, phi[::-1], beta[::-1])
    for clockwise in (True, False):
        path = make_path(PathParams(shape='csv', csv_file=str(file), clockwise=clockwise), R)
        phi_s, beta_s = path.sample(512)
        centre = PathParams().center_elevation
        s = np.argmin(np.abs(phi_s) + np.abs(beta_s - centre)) * path.length / 512
        assert (path.tangent(s)[1] > 0.0) == clockwise


@pytest.mark.parametrize('text, message', [
    ('phi,beta\n1,2\n', 'header must be'),
    ('phi_deg,beta_deg\n1,2\n3,4\n', 'at least 8'),
    ('phi_deg,beta_deg\n1,2\n3,x\n', ':3: expected two numbers'),
    ('phi_deg,beta_deg\n1,nan\n', 'non-finite'),
    ('# only a comment\n', 'empty table'),
])
def test_bad_csv_tables_are_refused_with_file_and_line(tmp_path, text, message):
    file = tmp_path / 'bad.csv'
    file.write_text(text)
    with pytest.raises(ValueError, match=message):
        make_path(PathParams(shape='csv', csv_file=str(file)), R)


def test_shipped_ocp_like_table_loads_and_is_flyable_with_the_default_kite():
    path = make_path(PathParams(shape='csv', csv_file=str(SHIPPED_CSV)), R)
    check_flyable(path, KiteParams())
    assert 400.0 < path.length < 480.0
    assert path.tangent(0.0)[1] > 0.0             # clockwise: up through the crossing


def test_default_path_is_flyable_with_the_default_kite():
    check_flyable(EIGHT, KiteParams())
    assert EIGHT.curvature_radius_min() > 1.25 * kite_turn_radius_min(KiteParams())


def test_kite_turn_radius_is_mass_over_lift_per_speed_squared_times_sin_psi_max():
    kite = KiteParams()
    v = 25.0
    lateral = kite.lift_force(v) * math.sin(kite.psi_max) / kite.mass      # eq. (1)
    assert kite_turn_radius_min(kite) == pytest.approx(v * v / lateral)


def test_unflyable_path_is_refused_with_both_radii_and_what_to_change():
    tight = make_path(PathParams(height=math.radians(4)), R)
    with pytest.raises(UnflyablePathError) as err:
        check_flyable(tight, KiteParams())
    text = str(err.value)
    assert f'{tight.curvature_radius_min():.1f} m' in text
    assert f'{kite_turn_radius_min(KiteParams()):.1f} m' in text
    assert 'height' in text and 'psi_max' in text and 'tether' in text
    # the same shape on a longer tether is larger in metres and flyable
    check_flyable(make_path(PathParams(height=math.radians(4)), 3000.0), KiteParams())


def test_path_below_the_horizon_is_refused():
    with pytest.raises(ValueError, match='kite domain'):
        make_path(PathParams(center_elevation=math.radians(5)), R)


@pytest.mark.parametrize('path', [EIGHT, ELLIPSE, make_path(PathParams(shape='great_circle'), R)],
                         ids=['eight', 'ellipse', 'great_circle'])
def test_one_tracked_kite_takes_the_scalar_path_and_equals_the_array_path(path, monkeypatch):
    # a kite weaving +-9 m about the path, twice round (through the eight's crossing)
    s = np.arange(0.0, 2.0 * path.length, 0.7)
    phi, beta, heading = path.offset_point(s, 9.0 * np.sin(s / 23.0))
    he, hn = np.sin(heading + 0.2 * np.cos(s / 17.0)), np.cos(heading + 0.2 * np.cos(s / 17.0))
    fields = Projection.__dataclass_fields__
    array, scalar = PathTracker(path, 10.0, 15.0), PathTracker(path, 10.0, 15.0)
    reference = [array.project(phi[i:i + 1], beta[i:i + 1], he[i:i + 1], hn[i:i + 1])
                 for i in range(len(s))]
    calls = []
    vectorised = path.local_candidate
    monkeypatch.setattr(path, 'local_candidate', lambda *a: calls.append(1) or vectorised(*a))
    for i, ref in enumerate(reference):
        out = scalar.project(phi[i], beta[i], he[i], hn[i])
        assert isinstance(out.s_q, float) and out.global_search == (i == 0)
        for name in fields:
            tol = 1e-9 if name in ('s_q', 's_r', 'd') else 1e-12
            assert np.allclose(getattr(out, name), np.asarray(getattr(ref, name))[0],
                               rtol=0.0, atol=tol), (i, name)
    assert len(calls) == 0      # after the first (global) call: the scalar path only
