"""Each equation of the scheme against values worked out by hand from the paper's formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ftc_core.scheme.backstepping import BacksteppingController
from ftc_core.scheme.filter import output_filter_rate
from ftc_core.scheme.integrate import RK4_NODES, rk4_combine, rk4_stage
from ftc_core.scheme.observer import Estimate, Observer
from ftc_core.scheme.plant import Plant, Scenario
from ftc_core.scheme.rbf import GaussianNetworks


def rk4_step(rhs, t, state, h):
    """One RK4 step from the compiled stage and combine kernels, with a Python rate function."""
    rates, stage, out = np.empty((4, state.size)), np.empty(state.size), np.empty(state.size)
    for j, a in enumerate(RK4_NODES):
        if j == 0:
            stage[:] = state
        else:
            rk4_stage(state, rates[j - 1], a, h, stage)
        rates[j] = rhs(t + a * h, stage)
    rk4_combine(state, rates, h, out)
    return out


def test_rk4_is_fourth_order():
    # xdot = -x: one step must match exp(-h) to O(h^5)
    for h in (0.1, 0.05):
        x = rk4_step(lambda t, x: -x, 0.0, np.array([1.0]), h)
        assert abs(x[0] - math.exp(-h)) < h ** 5 / 100
    # and use the stage times t, t + h/2, t + h (xdot = t gives exactly h^2 / 2)
    assert rk4_step(lambda t, x: np.array([t]), 0.0, np.array([0.0]), 0.2)[0] == pytest.approx(0.02, abs=1e-15)


def test_one_link_robot_drift_and_fault(practical):
    plant = Plant(practical["plant_sim"], 1e-3, Scenario.nominal(practical["plant_sim"]))
    x = np.array([[0.5, -0.2, 0.3]])
    f = plant.model.drift(x)[0]
    # (52): f1 = 0.1 sin x1, f2 = -(R/T) x2 - (E/T) sin x1, f3 = -(Km/W) x2 - (Q/W) x3 + sin(x1 x2 x3)
    assert f[0] == pytest.approx(0.1 * math.sin(0.5))
    assert f[1] == pytest.approx(-0.1 * -0.2 - 10.0 * math.sin(0.5))
    assert f[2] == pytest.approx(-0.2 * -0.2 - 0.3 + math.sin(0.5 * -0.2 * 0.3))
    assert plant.model.fault(x)[0] == pytest.approx(5.0 + 0.3 * math.sin(0.6))


def test_plant_rhs_chain_disturbance_fault(practical):
    p = practical["plant_sim"]
    plant = Plant(p, 1e-3, Scenario.nominal(p))
    x = np.array([[0.5, -0.2, 0.3]])
    f = plant.model.drift(x)[0]
    for t, beta in ((1.0, 0.0), (25.0, 1.0)):          # (3): beta = 0 before t_x = 20, 1 after
        plant.x = x.copy()
        dx = plant.rate(t, [0.7])[0]
        d = [math.cos(500 * t), math.sin(450 * t), 0.5 * math.sin(450 * t)]
        assert dx[0] == pytest.approx(-0.2 + f[0] + d[0])
        assert dx[1] == pytest.approx(0.3 + f[1] + d[1])
        assert dx[2] == pytest.approx(0.7 + f[2] + beta * (5 + 0.3 * math.sin(0.6)) + d[2])
    plant.x = x.copy()
    assert plant.measure(0.01)[0] == pytest.approx(0.5 + 0.5 * math.sin(5.0))   # y = x1 + d_sigma0


def test_output_filter():
    # (6): xdot_0 = -x_0/gamma_0 + y/gamma_0
    assert output_filter_rate(0.3, 1.1, 2.0) == pytest.approx((1.1 - 0.3) / 2.0)


def test_gaussian_networks():
    nets = GaussianNetworks(centers=[1.0, -1.0], widths=[0.1, 0.5], fault_width=3.0)
    x = np.array([[0.3, -0.4]])
    basis = nets(x)[0]
    assert basis.shape == (3, 2)
    for m, c in enumerate((1.0, -1.0)):
        assert basis[0, m] == pytest.approx(math.exp(-((0.3 - c) ** 2) / 0.1))                   # phi_1(x1)
        assert basis[1, m] == pytest.approx(math.exp(-((0.3 - c) ** 2 + (-0.4 - c) ** 2) / 0.5))  # phi_2(x1, x2)
        assert basis[2, m] == pytest.approx(math.exp(-((0.3 - c) ** 2 + (-0.4 - c) ** 2) / 3.0))  # psi(x)


def _observer_with_state(params, rng):
    obs = Observer(params["observer"])
    obs.state[0] = rng.normal(size=obs.state.shape[1]) * 0.3
    return obs


@pytest.mark.parametrize("faulty", [False, True])
def test_observer_rates_by_hand(practical, faulty):
    p = practical["observer"]
    rng = np.random.default_rng(7)
    obs = _observer_with_state(practical, rng)
    n, r = obs.n, obs.r
    s = obs.state[0]
    x0, xh, dh = s[0], s[1:n + 2], s[n + 2:2 * n + 3]
    W = s[2 * n + 3:].reshape(n + 1, r)
    t, y, u = 0.37, 0.9, -1.3
    ds = obs.rate(t, [y], [u], [faulty])[0]
    e0 = x0 - xh[0]
    g0, l, kappa = p["gamma0"], p["l"], p["kappa"]
    theta = [1 + p["theta_amplitude"][i] * math.sin(p["theta_frequency"][i] * t + p["theta_phase"][i]) for i in range(n)]
    c = np.array(p["rbf_centers"])

    def phi(i, width):               # network over xhat_1..xhat_i
        return np.exp(-sum((xh[j] - c) ** 2 for j in range(1, i + 1)) / width)

    assert ds[0] == pytest.approx(-x0 / g0 + y / g0)                                               # (6)
    assert ds[1] == pytest.approx(xh[1] - xh[0] / g0 + (1 - g0) / g0 * xh[1] + dh[0] + l * kappa[0] * e0)  # (10)
    for i in range(1, n + 1):
        nn = W[i - 1] @ phi(i, p["rbf_width"][i - 1])
        nxt = xh[i + 1] if i < n else u
        extra = (W[n] @ phi(n, p["fault_rbf_width"])) if (i == n and faulty) else 0.0             # (44)
        expect = nxt + nn + extra + dh[i] + l ** (i + 1) * kappa[i] * theta[i - 1] * e0
        assert ds[1 + i] == pytest.approx(expect)
    for i in range(n + 1):                                                                          # (12)
        assert ds[n + 2 + i] == pytest.approx(p["lambda_3"][i] * (e0 - p["lambda_4"][i] * dh[i]))
    dW = ds[2 * n + 3:].reshape(n + 1, r)
    for i in range(1, n + 1):                                                                       # (18)
        want = p["lambda_1"][i - 1] * (p["lambda_2"][i - 1] * e0 * phi(i, p["rbf_width"][i - 1]) - W[i - 1])
        np.testing.assert_allclose(dW[i - 1], want, rtol=1e-12, atol=1e-15)
    want = p["chi_1"] * (p["chi_2"] * e0 * phi(n, p["fault_rbf_width"]) - W[n]) if faulty else 0 * W[n]   # (48)
    np.testing.assert_allclose(dW[n], want, rtol=1e-12, atol=1e-15)


def test_estimate_vector_round_trip(practical):
    obs = _observer_with_state(practical, np.random.default_rng(3))
    est = obs.estimate()
    names = Estimate.names(obs.n)
    vec = est.to_vector()
    assert len(names) == len(vec) == len(set(names))
    back = Estimate.from_vector(obs.n, vec)
    assert back.to_vector() == vec
    assert vec[names.index("e0")] == pytest.approx(est.x0[0] - est.xhat[0, 0])
    with pytest.raises(ValueError, match="expected"):
        Estimate.from_vector(obs.n, vec[:-1])


@pytest.mark.parametrize("faulty", [False, True])
def test_controller_by_hand(practical, faulty):
    p = practical["controller"]
    ctrl = BacksteppingController(p)
    n = 3
    est = Estimate(np.array([0.2]), np.array([[0.25, 0.1, -0.3, 0.4]]), np.array([[0.01, 0.02, -0.03, 0.04]]),
                   np.array([[0.05, -0.06, 0.07]]), np.array([0.5]), np.zeros((1, 4)))
    ctrl.filter_state[0] = [0.3, -0.2, 0.1]
    ctrl.initialized = True
    u = ctrl.command(est, [faulty])[0]
    l, kappa, th, g0, rho, lam = p["l"], p["kappa"], p["theta_max"], p["gamma0"], p["rho"], p["dsc_lambda"]
    alpha = (-(4 * l ** 2 + 5) / (4 * g0) - rho[0] * g0) * 0.2 - g0 * 0.01                 # (21)
    inputs = []
    for i in range(1, n + 1):
        inputs.append(alpha)
        ac = ctrl.filter_state[0, i - 1]
        ac_rate = (alpha - ac) / lam[i - 1]                                                    # (16)
        z = est.xhat[0, i] - ac                                                                # (15)
        young = 1.0 if i == n else (3.0 if faulty else 2.0)                                    # (25)/(50), (30)
        alpha = (-rho[i] - l ** (2 * i + 2) * kappa[i] ** 2 * th ** 2 - young) * z - est.nn[0, i - 1] \
            - est.dhat[0, i] + ac_rate
    if faulty:
        alpha -= 0.5                                                                           # (51)
    assert u == pytest.approx(alpha)
    # the filters (16) then take one RK4 step with their inputs held
    before = ctrl.filter_state.copy()
    ctrl.advance()
    h = p["dt"] / np.array(lam)
    exact_growth = 1 - np.exp(-h)
    np.testing.assert_allclose(ctrl.filter_state[0], before[0] + (np.array(inputs) - before[0]) * exact_growth,
                               rtol=1e-9)


def test_controller_initialises_filters_from_virtual_controls(practical):
    # (16): alpha_i^c(0) = alpha_{i-1}(0), so the filter rates vanish at the first step
    ctrl = BacksteppingController(practical["controller"])
    est = Estimate(np.array([0.2]), np.array([[0.25, 0.1, -0.3, 0.4]]), np.zeros((1, 4)), np.zeros((1, 3)),
                   np.zeros(1), np.zeros((1, 4)))
    ctrl.command(est, [False])
    before = ctrl.filter_state.copy()
    ctrl.advance()
    np.testing.assert_array_equal(ctrl.filter_state, before)


def test_controller_filters_restart_from_the_current_virtual_controls(practical):
    # after a gap in the estimates (realtime STALE): the next command is that of a fresh controller
    est = lambda x0: Estimate(np.array([x0]), np.array([[x0, 0.1, -0.3, 0.4]]), np.zeros((1, 4)),  # noqa: E731
                              np.zeros((1, 3)), np.zeros(1), np.zeros((1, 4)))
    ctrl = BacksteppingController(practical["controller"])
    for x0 in (0.2, 0.3, 0.5):
        ctrl.command(est(x0), [False])
        ctrl.advance()
    held = ctrl.command(est(1.5), [False])
    ctrl.restart_filters()
    restarted = ctrl.command(est(1.5), [False])
    fresh = BacksteppingController(practical["controller"]).command(est(1.5), [False])
    np.testing.assert_array_equal(restarted, fresh)
    assert held[0] != restarted[0]


def test_observer_converges_on_noise_free_exact_model(practical):
    """Chain of integrators (f = 0), no noise or disturbance, network learning off: the model is exact,
    so the estimation error must decay from its initial value."""
    params = practical.with_overrides(node="plant_sim", model="integrator_chain", noise_amplitude=0.0,
                                      disturbance_amplitude=[0.0, 0.0, 0.0], fault_enabled=False)
    params = params.with_overrides(node="observer", lambda_2=[0.0, 0.0, 0.0])
    p = params["plant_sim"]
    plant = Plant(p, 1e-3, Scenario.nominal(p))
    plant.x[:] = [0.3, -0.2, 0.1]
    obs = Observer(params["observer"])
    dt = 1e-3
    errors = []
    for k in range(int(60 / dt)):
        t = k * dt
        u = np.array([-0.5 * plant.x[0, 0] - 1.5 * plant.x[0, 1] - 1.5 * plant.x[0, 2]])   # keep x bounded
        y = plant.x[:, 0].copy()        # noise-free: y = x1 (plant.measure, typed at every call, took most of the loop)
        if k % 1000 == 0:
            errors.append(np.abs(plant.x[0] - obs.estimate().xhat[0, 1:]).max())
            np.testing.assert_array_equal(plant.measure(t), y)
        obs.step(t, y, u, [False])
        plant.step(t, u)
    # the slowest mode of l*A (practical gains) is about -0.058 1/s: expect exponential decay at that rate
    assert errors[0] > 0.1
    assert errors[-1] < 0.1 * errors[0]
    assert errors[-1] < 0.3 * errors[30]
