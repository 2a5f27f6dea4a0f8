"""The model's accelerations on hand-derived cases, its parameters and its integrators."""

import math

import numpy as np
import pytest
from swarm_control import model
from swarm_control.errors import ModelError
from swarm_control.model import accelerations, MorseParams, SwarmState

PAPER = MorseParams()


def pair_coefficient(r, p=PAPER):
    """f(r) = -U'(r) / r for U = Cr e^{-r/lr} - Ca e^{-r/la}, written out by hand."""
    return (p.Cr / p.lr * math.exp(-r / p.lr) - p.Ca / p.la * math.exp(-r / p.la)) / r


def test_defaults_are_the_papers_constants():
    assert (PAPER.C0, PAPER.Cl, PAPER.Cr, PAPER.Ca, PAPER.lr, PAPER.la, PAPER.alpha,
            PAPER.beta) == (0.01, 0.005, 9, 5, 2, 12, 0, 0.2)


@pytest.mark.parametrize(('field', 'value', 'match'), [
    ('lr', 0.0, 'lr must be > 0'),
    ('la', -1.0, 'la must be >= 0'),
    ('C0', math.nan, 'C0 must be finite'),
    ('beta', math.inf, 'beta must be finite'),
    ('Cr', 'nine', 'Cr must be a number'),
    ('Cl', True, 'Cl must be a number'),
])
def test_invalid_params_are_rejected(field, value, match):
    with pytest.raises(ModelError, match=match):
        MorseParams(**{field: value})


def test_replace_validates_and_rejects_unknown_fields():
    assert PAPER.replace(C0=0.5).C0 == 0.5
    with pytest.raises(ModelError, match='unknown MorseParams fields'):
        PAPER.replace(gamma=1.0)
    with pytest.raises(ModelError, match='lr must be > 0'):
        PAPER.replace(lr=0.0)


@pytest.mark.parametrize('r', [0.5, 1.0, 3.0, 10.0, 40.0])
def test_two_robots_at_rest_feel_the_morse_force_along_their_axis(r):
    positions = np.array([[0.0, 0.0], [r, 0.0]])
    a = accelerations(positions, np.zeros((2, 2)), None, PAPER)
    # Force on robot 0: f(r) (x_0 - x_1) = -f(r) r e_x; robot 1 the opposite.
    expected = -pair_coefficient(r) * r
    np.testing.assert_allclose(a[0], [expected, 0.0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a[1], [-expected, 0.0], rtol=1e-12, atol=1e-15)


def test_two_robots_at_one_unit_repel_with_the_hand_computed_value():
    # 9/2 e^{-1/2} - 5/12 e^{-1/12} = 2.729388 - 0.383352 = 2.346036 (repulsion).
    a = accelerations(np.array([[0.0, 0.0], [1.0, 0.0]]), np.zeros((2, 2)), None, PAPER)
    assert a[0, 0] == pytest.approx(-2.346036, abs=1e-6)
    assert a[1, 0] == pytest.approx(2.346036, abs=1e-6)


def test_two_robots_at_the_equilibrium_distance_feel_no_force():
    # Cr/lr e^{-r/lr} = Ca/la e^{-r/la}  <=>  r = ln((Cr la) / (Ca lr)) / (1/lr - 1/la).
    r_eq = math.log(PAPER.Cr * PAPER.la / (PAPER.Ca * PAPER.lr)) / (1 / PAPER.lr - 1 / PAPER.la)
    a = accelerations(np.array([[0.0, 0.0], [r_eq, 0.0]]), np.zeros((2, 2)), None, PAPER)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)
    assert r_eq == pytest.approx(5.711, abs=1e-3)


@pytest.mark.parametrize(('n', 'radius'), [(3, 1.0), (6, 4.0), (12, 10.0), (20, 30.0)])
def test_symmetric_ring_accelerates_radially_with_the_derived_magnitude(n, radius):
    angles = 2 * math.pi * np.arange(n) / n
    positions = radius * np.column_stack((np.cos(angles), np.sin(angles)))
    a = accelerations(positions, np.zeros((n, 2)), None, PAPER)
    # Robot k away: chord r_k = 2 R sin(pi k / N); radial part of (x_i - x_j) is r_k^2 / (2 R).
    radial = sum(pair_coefficient(2 * radius * math.sin(math.pi * k / n))
                 * (2 * radius * math.sin(math.pi * k / n)) ** 2 / (2 * radius)
                 for k in range(1, n))
    outward = positions / radius
    tangential = np.column_stack((-outward[:, 1], outward[:, 0]))
    np.testing.assert_allclose(np.einsum('ij,ij->i', a, outward), radial, rtol=1e-10)
    np.testing.assert_allclose(np.einsum('ij,ij->i', a, tangential), 0.0, atol=1e-10)


def test_velocity_terms_alignment_friction_and_self_propulsion():
    params = MorseParams(Cr=0.0, Ca=0.0, C0=0.5, beta=0.2, alpha=0.3)
    positions = np.array([[0.0, 0.0], [5.0, 0.0]])
    velocities = np.array([[1.0, 0.0], [0.0, 2.0]])
    a = accelerations(positions, velocities, None, params)
    # (alpha - beta |v|^2) v + C0 (v_other - v).
    np.testing.assert_allclose(a[0], [(0.3 - 0.2) * 1.0 + 0.5 * (0.0 - 1.0), 0.5 * 2.0])
    np.testing.assert_allclose(a[1], [0.5 * 1.0, (0.3 - 0.2 * 4.0) * 2.0 + 0.5 * (0.0 - 2.0)])


def test_leader_attraction_pulls_toward_the_leader():
    params = MorseParams(Cr=0.0, Ca=0.0, C0=0.0, beta=0.0)
    positions = np.array([[3.0, -4.0]])
    a = accelerations(positions, np.zeros((1, 2)), np.array([1.0, 1.0]), params)
    np.testing.assert_allclose(a[0], [-params.Cl * 2.0, -params.Cl * -5.0])
    assert np.all(accelerations(positions, np.zeros((1, 2)), None, params) == 0.0)


def test_coincident_robots_give_finite_accelerations():
    positions = np.array([[1.0, 1.0], [1.0, 1.0], [4.0, 1.0]])
    a = accelerations(positions, np.zeros((3, 2)), np.array([0.0, 0.0]), PAPER)
    assert np.isfinite(a).all()
    a_cut = accelerations(positions, np.zeros((3, 2)), None, PAPER, cutoff=10.0)
    assert np.isfinite(a_cut).all()


def test_bad_shapes_are_rejected():
    with pytest.raises(ModelError, match=r'positions must have shape \(N, 2\)'):
        accelerations(np.zeros((3, 3)), np.zeros((3, 3)), None, PAPER)
    with pytest.raises(ModelError, match='velocities have shape'):
        accelerations(np.zeros((3, 2)), np.zeros((2, 2)), None, PAPER)
    with pytest.raises(ModelError, match='leader_position must have shape'):
        accelerations(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(3), PAPER)
    with pytest.raises(ModelError, match='cutoff must be > 0'):
        accelerations(np.zeros((3, 2)), np.zeros((3, 2)), None, PAPER, cutoff=0.0)


def test_empty_and_single_robot():
    assert accelerations(np.zeros((0, 2)), np.zeros((0, 2)), None, PAPER).shape == (0, 2)
    a = accelerations(np.array([[2.0, 0.0]]), np.array([[1.0, 0.0]]), None, PAPER)
    np.testing.assert_allclose(a, [[-PAPER.beta, 0.0]])


def test_dense_blocks_match_one_block(monkeypatch):
    rng = np.random.default_rng(3)
    positions = rng.uniform(0, 30, (57, 2))
    velocities = rng.normal(size=(57, 2))
    whole = accelerations(positions, velocities, np.array([1.0, 2.0]), PAPER)
    monkeypatch.setattr(model, '_DENSE_BLOCK_ELEMENTS', 57 * 5)
    blocked = accelerations(positions, velocities, np.array([1.0, 2.0]), PAPER)
    np.testing.assert_allclose(blocked, whole, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('cutoff', [24.0, 36.0, 60.0])
def test_cutoff_error_is_within_the_documented_bound(cutoff):
    rng = np.random.default_rng(4)
    positions = rng.uniform(0, 150, (400, 2))
    velocities = rng.normal(size=(400, 2))
    exact = accelerations(positions, velocities, None, PAPER)
    approx = accelerations(positions, velocities, None, PAPER, cutoff=cutoff)
    distances = np.hypot(*(positions[:, None, :] - positions[None, :, :]).transpose(2, 0, 1))
    far = (distances >= cutoff).sum(axis=1)
    error = np.hypot(*(approx - exact).T)
    assert (error <= far * model.cutoff_force_bound(PAPER, cutoff) + 1e-12).all()
    assert error.max() > 0.0


def test_cutoff_beyond_the_swarm_is_exact():
    rng = np.random.default_rng(5)
    positions = rng.uniform(0, 10, (30, 2))
    velocities = rng.normal(size=(30, 2))
    np.testing.assert_allclose(
        accelerations(positions, velocities, None, PAPER, cutoff=100.0),
        accelerations(positions, velocities, None, PAPER), rtol=1e-12, atol=1e-12)


def circle_leader(radius=20.0, speed=1.0):
    def motion(t):
        w = speed / radius
        return (radius * np.array([math.cos(w * t), math.sin(w * t)]),
                speed * np.array([-math.sin(w * t), math.cos(w * t)]))
    return motion


@pytest.mark.parametrize('method', model.INTEGRATORS)
def test_step_keeps_the_leader_on_its_path(method):
    leader = circle_leader()
    rng = np.random.default_rng(6)
    state = SwarmState(0.0, rng.uniform(-10, 10, (5, 2)), np.zeros((5, 2)))
    for _ in range(10):
        state = model.step(state, 0.2, PAPER, leader=leader, leader_index=2, method=method)
    position, velocity = leader(2.0)
    assert state.t == pytest.approx(2.0)
    np.testing.assert_allclose(state.positions[2], position)
    np.testing.assert_allclose(state.velocities[2], velocity)


@pytest.mark.parametrize(('method', 'order'), [('semi_implicit', 1), ('rk4', 4)])
def test_integrators_converge_at_their_order(method, order):
    rng = np.random.default_rng(7)
    start = SwarmState(0.0, rng.uniform(-8, 8, (6, 2)), rng.normal(size=(6, 2)))
    leader = circle_leader()

    def final(dt):
        times, positions, _ = model.simulate(start, dt, int(round(4.0 / dt)), PAPER,
                                             leader=leader, method=method)
        return positions[-1]

    reference = model.simulate(start, 0.005, 800, PAPER, leader=leader, method='rk4')[1][-1]
    coarse, fine = (np.abs(final(dt) - reference).max() for dt in (0.2, 0.1))
    assert math.log2(coarse / fine) == pytest.approx(order, abs=0.5)


def test_step_rejects_bad_arguments():
    state = SwarmState(0.0, np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ModelError, match='dt must be finite and > 0'):
        model.step(state, 0.0, PAPER)
    with pytest.raises(ModelError, match='unknown integrator'):
        model.step(state, 0.1, PAPER, method='euler')
    with pytest.raises(ModelError, match='leader_index 5 out of range'):
        model.step(state, 0.1, PAPER, leader=circle_leader(), leader_index=5)
    with pytest.raises(ModelError, match='leader_index given without'):
        model.step(state, 0.1, PAPER, leader_index=0)


def test_simulate_reports_divergence():
    # A step far beyond stability from two nearly coincident robots.
    state = SwarmState(0.0, np.array([[0.0, 0.0], [0.01, 0.0]]), np.zeros((2, 2)))
    with pytest.raises(ModelError, match='diverged at step'):
        model.simulate(state, 50.0, 50, PAPER, method='semi_implicit')


def test_cutoff_bound_values_documented():
    assert model.cutoff_force_bound(PAPER, 36.0) == pytest.approx(0.0207, abs=1e-4)
    assert model.cutoff_force_bound(PAPER, 60.0) == pytest.approx(0.0028, abs=1e-4)
