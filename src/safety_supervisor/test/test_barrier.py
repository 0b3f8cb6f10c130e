"""The control-barrier-function filter (cbf_rate_per_s): its bound, its QP and what it does.

The filter's quadratic program is solved in closed form (one bound and the actuator's range);
OSQP solves the same programs here as the independent check.  The bound keeps the barrier's
safe set: a stack whose ACC never brakes stays gap_min behind a braking lead."""

import math

import numpy as np
import osqp
import pytest
from scipy import sparse

from acc_common.config import replace
from acc_common.kinematics import barrier_accel_bound
from safety_supervisor.supervisor import Mode, Supervisor, SupervisorConfig

DT = 0.01
GAP_MIN, DELAY, DECEL, RATE = 3.0, 0.3, 3.5, 8.0


def barrier(gap, v, v_lead, lead_decel, decel=DECEL):
    a_l = max(lead_decel, decel)
    return gap - GAP_MIN - v * DELAY - v * v / (2 * decel) + v_lead * v_lead / (2 * a_l)


def test_the_closed_form_is_the_qp_that_osqp_solves():
    rng = np.random.default_rng(7)
    n = 400
    gap = rng.uniform(0.5, 120.0, n)
    v, v_lead = rng.uniform(0.0, 35.0, n), rng.uniform(0.0, 35.0, n)
    lead_decel = rng.uniform(0.0, 9.0, n) * (rng.random(n) < 0.6)
    u_acc = rng.uniform(-3.5, 2.0, n)
    lo, hi = -8.0, 2.0
    bound = barrier_accel_bound(gap, v, v_lead, lead_decel, GAP_MIN, DELAY, DECEL, RATE)
    closed = np.clip(np.minimum(u_acc, bound), lo, hi)
    # the same n programs as one: min sum (u - u_acc)^2, u <= bound, lo <= u <= hi (a bound
    # below lo leaves lo: full authority, the programme's nearest feasible point)
    upper = np.maximum(np.minimum(bound, hi), lo)
    solver = osqp.OSQP()
    solver.setup(P=sparse.eye(n, format='csc') * 2.0, q=-2.0 * u_acc,
                 A=sparse.eye(n, format='csc'), l=np.full(n, lo), u=upper,
                 eps_abs=1e-9, eps_rel=1e-9, polishing=True, verbose=False)
    result = solver.solve(raise_error=False)
    assert result.info.status == 'solved'
    np.testing.assert_allclose(result.x, closed, atol=1e-6)
    assert np.any(closed < u_acc - 0.1) and np.any(closed == u_acc)  # both cases met


def test_the_bound_is_the_barrier_condition():
    # dh/dt = -rate h exactly at the bound (finite differences of h along the motion)
    gap, v, v_lead, lead_decel = 40.0, 25.0, 20.0, 4.0
    u = float(barrier_accel_bound(gap, v, v_lead, lead_decel, GAP_MIN, DELAY, DECEL, RATE))
    eps = 1e-6
    h0 = barrier(gap, v, v_lead, lead_decel)
    h1 = barrier(gap + (v_lead - v) * eps, v + u * eps, v_lead - lead_decel * eps, lead_decel)
    assert (h1 - h0) / eps == pytest.approx(-RATE * h0, rel=1e-4)


@pytest.mark.parametrize('v0, gap0, lead_decel', [(25.0, 60.0, 3.0), (30.0, 80.0, 6.0),
                                                   (15.0, 30.0, 8.0), (20.0, 120.0, 2.0)])
def test_an_acc_that_never_brakes_stays_behind_the_lead(v0, gap0, lead_decel):
    """Forward invariance: from a state inside the safe set, an ego asking for +1 m/s^2 all
    the time and filtered by the bound (at most the full braking the barrier counts on)
    stays gap_min behind a lead braking to rest, however hard the lead brakes."""
    decel_used = 8.0  # what the barrier counts on here: full braking
    assert barrier(gap0, v0, v0, 0.0, decel_used) > 0.0
    gap, v, v_lead = gap0, v0, v0
    h_min, braked = math.inf, 0.0
    for k in range(int(60.0 / DT)):
        d_l = lead_decel if k * DT >= 2.0 and v_lead > 0.0 else 0.0
        bound = float(barrier_accel_bound(gap, v, v_lead, d_l, GAP_MIN, DELAY, decel_used,
                                          RATE))
        u = min(1.0, max(bound, -decel_used))
        braked = max(braked, -u)
        v_lead = max(v_lead - d_l * DT, 0.0)
        v_new = max(v + u * DT, 0.0)
        gap += (v_lead - 0.5 * (v + v_new)) * DT
        v = v_new
        h_min = min(h_min, barrier(gap, v, v_lead, d_l, decel_used))
    assert v < 0.05 and v_lead == 0.0  # at rest (the bound lets it creep to the margin)
    assert gap >= GAP_MIN - 0.05  # the discretisation's share
    assert h_min >= -0.05
    assert braked <= decel_used + 1e-9


def test_the_filter_is_off_by_default_and_a_free_road_passes_the_request():
    assert SupervisorConfig().cbf_rate_per_s == 0.0
    sup = Supervisor(replace(SupervisorConfig(), cbf_rate_per_s=RATE))
    for _ in range(100):  # far behind a lead at the same speed: the request passes
        d = sup.step(DT, 80.0, 25.0, 25.0, 1.0, 0.0)
    assert d.mode == Mode.NOMINAL and d.accel_cmd_mps2 == pytest.approx(1.0)


def closing_on_a_slower_lead(cfg):
    """An ACC that asks for +0.5 m/s^2 while closing at 10 m/s from 70 m: the supervisor's
    answer, closed-loop (a point mass)."""
    sup = Supervisor(cfg)
    gap, v, v_lead = 70.0, 25.0, 15.0
    modes, peak, gap_min = [], 0.0, math.inf
    for _ in range(int(10.0 / DT)):
        d = sup.step(DT, gap, v, v_lead, 0.5, 0.0, accel_meas_mps2=0.0)
        modes.append(d.mode)
        peak = max(peak, -d.accel_cmd_mps2)
        v_new = max(v + d.accel_cmd_mps2 * DT, 0.0)
        gap += (v_lead - 0.5 * (v + v_new)) * DT
        v = v_new
        gap_min = min(gap_min, gap)
    return modes, peak, gap_min


def test_the_filter_brakes_early_and_gently_where_the_stages_wait_for_an_emergency():
    """The filter lowers the request as soon as the barrier needs it, by what it needs: it
    never asks for full braking here, and never for more than the comfort deceleration.  The
    staged response waits for the ACC's authority to run out, and then has to brake fully."""
    cfg = replace(SupervisorConfig(), cbf_rate_per_s=RATE)
    modes, peak, gap_min = closing_on_a_slower_lead(cfg)
    assert modes.index(Mode.PARTIAL) * DT < 0.5
    assert Mode.OVERRIDE not in modes
    assert peak < cfg.decel_max_mps2 and gap_min > cfg.gap_min_m + 5.0
    modes, peak, gap_min = closing_on_a_slower_lead(SupervisorConfig())
    assert Mode.OVERRIDE in modes and peak == SupervisorConfig().emergency_decel_mps2
