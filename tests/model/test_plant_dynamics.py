"""Plant: reduced dynamics against the full constrained Euler-Lagrange model, RK4 accuracy, options."""
import math

import numpy as np
import pytest
from tiers import require_extra

from asmc_cosim.fmus.model import Disturbance, PlantOptions, RobotParams, RobotPlant


def full_model_accelerations(params: RobotParams, state, tau_net):
    """Solve the constrained Euler-Lagrange equations for (xddot, yddot, thetaddot).

    Generalised coordinates q = (x, y, theta) of the axle midpoint, centre of
    mass a distance d ahead; I is the yaw inertia about the axle midpoint.
    The Coriolis vector comes from the kinetic energy by complex-step
    differentiation of M(q), not from a hand derivation:
    C = Mdot qdot - 1/2 d/dq (qdot^T M qdot).
    """
    m, I, r, R, d = params.m, params.I, params.r, params.R, params.d
    x, y, th, v, w = state
    qdot = np.array([v * math.cos(th), v * math.sin(th), w])

    def mass_matrix(theta):
        s, c = np.sin(theta), np.cos(theta)
        return np.array([[m, 0, -m * d * s], [0, m, m * d * c], [-m * d * s, m * d * c, I]])

    h = 1e-30
    dM = mass_matrix(th + 1j * h).imag / h  # exact to round-off
    C = dM @ qdot * w - 0.5 * np.array([0.0, 0.0, qdot @ dM @ qdot])
    B = np.array([[math.cos(th), math.cos(th)], [math.sin(th), math.sin(th)], [-R, R]]) / r
    A = np.array([[-math.sin(th), math.cos(th), 0.0]])
    Adot_qdot = -w * (math.cos(th) * qdot[0] + math.sin(th) * qdot[1])
    kkt = np.block([[mass_matrix(th), A.T], [A, np.zeros((1, 1))]])
    rhs = np.concatenate([B @ tau_net - C, [-Adot_qdot]])
    return np.linalg.solve(kkt, rhs)[:3]


def test_reduced_dynamics_equal_full_constrained_lagrangian_model():
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(200):
        params = RobotParams(m=rng.uniform(2, 30), I=rng.uniform(0.5, 10), r=rng.uniform(0.02, 0.2),
                             R=rng.uniform(0.1, 0.5), d=rng.uniform(-0.3, 0.3))
        dist = Disturbance(constant=rng.uniform(-3, 3, 2))
        plant = RobotPlant(params=params, disturbance=dist)
        state = (*rng.uniform(-10, 10, 2), rng.uniform(-np.pi, np.pi), rng.uniform(-5, 5), rng.uniform(-3, 3))
        tau = rng.uniform(-20, 20, 2)
        reduced = plant.derivative(0.0, state, *tau)
        qdd = full_model_accelerations(params, state, tau - dist.evaluate(0.0))
        th, v, w = state[2:]
        vdot = math.cos(th) * qdd[0] + math.sin(th) * qdd[1]
        wdot = qdd[2]
        for got, want in ((reduced[3], vdot), (reduced[4], wdot)):
            worst = max(worst, abs(got - want) / max(1.0, abs(want)))
        # The kinematic rows too.
        assert reduced[:3] == pytest.approx((v * math.cos(th), v * math.sin(th), w), rel=1e-15)
    assert worst < 1e-10


def test_inertia_and_velocity_terms_match_the_specification():
    p = RobotParams(m=12.0, I=2.5, r=0.05, R=0.25, d=0.1)
    H = np.array(p.inertia_matrix())
    assert H == pytest.approx(np.array([[0.3, -0.25], [0.3, 0.25]]))
    assert np.array(RobotParams(m=8.0, I=5.0).inertia_matrix()) == pytest.approx(np.array([[0.2, -0.5], [0.2, 0.5]]))
    # H zdot + F = tau reproduces the derivative for zero disturbance.
    plant = RobotPlant(params=p)
    state = (0.0, 0.0, 0.3, 1.7, -0.6)
    tau = (3.0, -1.0)
    zdot = np.array(plant.derivative(0.0, state, *tau)[3:])
    assert H @ zdot + np.array(p.velocity_terms(1.7, -0.6)) == pytest.approx(np.array(tau), rel=1e-13)


def _integrate(plant: RobotPlant, t_end: float, h: float, tau):
    plant.reset()
    n = round(t_end / h)
    for k in range(n):
        plant.step(k * h, h, *tau)
    return np.array(plant.state)


def test_rk4_is_fourth_order_against_a_tight_reference_solution():
    dist = Disturbance(constant=(0.3, -0.2), amplitude=(2.0, 1.5), omega=(7.0, 5.0), phase=(0.1, -0.4))
    params = RobotParams(d=0.05)
    tau = (4.0, 6.5)
    x0 = (1.0, -2.0, 0.4, 0.5, -0.3)
    plant = RobotPlant(params=params, disturbance=dist, initial_state=x0,
                       options=PlantOptions(max_internal_step=1.0))
    solve_ivp = require_extra("scipy.integrate").solve_ivp  # the independent integrator
    ref = solve_ivp(lambda t, s: plant.derivative(t, s, *tau), (0.0, 1.0), x0, method="DOP853",
                    rtol=1e-13, atol=1e-13).y[:, -1]
    errors = [np.abs(_integrate(plant, 1.0, h, tau) - ref).max() for h in (0.04, 0.02, 0.01)]
    orders = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(3.7 < o < 4.3 for o in orders), (errors, orders)


def test_internal_substeps_equal_the_same_number_of_short_steps():
    plant = RobotPlant(disturbance=Disturbance.paper_sinusoidal(), initial_state=(1, 2, 0.3, 1.0, 0.2),
                       options=PlantOptions(max_internal_step=1e-3))
    plant.step(0.0, 4e-3, 2.0, 3.0)
    long_step = np.array(plant.state)
    plant.reset()
    for k in range(4):
        plant.step(k * 1e-3, 1e-3, 2.0, 3.0)
    assert np.abs(long_step - np.array(plant.state)).max() < 1e-14


def test_viscous_wheel_friction_decays_velocities_exponentially():
    p = RobotParams(m=10.0, I=3.0, r=0.1, R=0.3)
    b = 0.02
    plant = RobotPlant(params=p, options=PlantOptions(wheel_friction=b), initial_state=(0, 0, 0, 2.0, 0.5))
    v, w = _integrate(plant, 2.0, 1e-3, (0.0, 0.0))[3:]
    assert v == pytest.approx(2.0 * math.exp(-2 * b * 2.0 / (p.m * p.r ** 2)), rel=1e-10)
    assert w == pytest.approx(0.5 * math.exp(-2 * b * p.R ** 2 * 2.0 / (p.I * p.r ** 2)), rel=1e-10)


def test_constant_torques_give_linear_velocities():
    p = RobotParams()
    plant = RobotPlant(params=p)
    tau = (1.0, 2.0)
    v, w = _integrate(plant, 1.0, 1e-3, tau)[3:]
    assert v == pytest.approx((tau[0] + tau[1]) / (p.r * p.m) * 1.0, rel=1e-12)
    assert w == pytest.approx(p.R * (tau[1] - tau[0]) / (p.r * p.I) * 1.0, rel=1e-12)


def test_torque_limit_saturates_the_applied_torque():
    limited = RobotPlant(options=PlantOptions(torque_limit=1.0))
    free = RobotPlant()
    assert np.array_equal(_integrate(limited, 0.5, 1e-3, (5.0, -7.0)), _integrate(free, 0.5, 1e-3, (1.0, -1.0)))


def test_constant_disturbance_acts_as_a_torque_offset():
    disturbed = RobotPlant(disturbance=Disturbance(constant=(0.5, 2.0)), initial_state=(1, 1, 0.2, 1, 0))
    offset = RobotPlant(initial_state=(1, 1, 0.2, 1, 0))
    a = _integrate(disturbed, 1.0, 1e-3, (3.0, 4.0))
    b = _integrate(offset, 1.0, 1e-3, (2.5, 2.0))
    assert np.abs(a - b).max() < 1e-13


def test_paper_disturbances_have_the_papers_form():
    const, sinus = Disturbance.paper_constant(), Disturbance.paper_sinusoidal()
    for t in np.linspace(0, 10, 37):
        assert const.evaluate(t) == (0.5, 2.0)
        assert sinus.evaluate(t) == pytest.approx((2 * math.cos(2 * t), 2 * math.sin(2 * t)), abs=1e-14)
    assert Disturbance().evaluate(3.0) == (0.0, 0.0)
