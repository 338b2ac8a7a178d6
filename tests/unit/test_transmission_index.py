"""The transmission index's normalisation (lecture §5: τ = |det U| / max|det U|, for the
worked 2-DOF example τ = |sin(γ1 − γ2)|): the analytic max la·lb by default, the largest
|det U| within the joint limits as the option ``tau_normalisation: reachable``."""

import math

import numpy as np
import pytest

from redlink import scenario as sc
from redlink.config import load_scenario
from redlink.mechanisms import make_mechanism
from redlink.validation import ParameterError

# A Grashof crank-rocker (0.1 + 0.35 <= 0.3 + 0.3) whose transmission angle never reaches
# 90°: |A − base_b| <= ground + crank = 0.4 m < sqrt(coupler² + rocker²) = 0.461 m.
LINKS = dict(ground=0.3, crank=0.1, coupler=0.35, rocker=0.3)


def _mu(theta, ground, crank, coupler, rocker):
    d = math.hypot(crank * math.cos(theta) - ground, crank * math.sin(theta))
    return math.acos((coupler ** 2 + rocker ** 2 - d * d) / (2 * coupler * rocker))


def test_four_bar_tau_is_sin_mu_even_where_mu_never_reaches_90_degrees():
    m = make_mechanism("four_bar", **LINKS)
    assert m.tau_normalisation == "analytic" and m.tau_normaliser == m.det_u_bound
    thetas = np.linspace(-math.pi, math.pi, 91)
    mus = [_mu(t, **LINKS) for t in thetas]
    assert max(mus) < math.radians(89.0)
    for t, mu in zip(thetas, mus):
        assert m.transmission_index(np.array([t])) == pytest.approx(abs(math.sin(mu)), abs=1e-12)


def test_reachable_normalisation_divides_by_the_max_over_the_motion():
    analytic = make_mechanism("four_bar", **LINKS)
    reach = make_mechanism("four_bar", **LINKS, tau_normalisation="reachable")
    sin_max = max(abs(math.sin(_mu(t, **LINKS))) for t in np.linspace(-math.pi, math.pi, 3601))
    assert reach.det_u_max == pytest.approx(analytic.det_u_bound * sin_max, rel=1e-6)
    for t in np.linspace(-3.0, 3.0, 13):
        q = np.array([t])
        assert reach.transmission_index(q) == pytest.approx(analytic.transmission_index(q) / sin_max, rel=1e-6)
    # The size of the difference on non-default links: a couple of per cent.
    assert 0.01 < 1.0 / sin_max - 1.0 < 0.05


def test_five_bar_tau_is_abs_sin_of_the_passive_angle_difference():
    m = make_mechanism("five_bar")
    q = np.array([2.0, 1.0])
    g1, g2 = m.passive_angles(q)
    assert m.transmission_index(q) == pytest.approx(abs(math.sin(g1 - g2)), abs=1e-15)


def test_the_scenario_parameter_reaches_the_mechanism():
    for value in ("analytic", "reachable"):
        cfg = load_scenario("closed_6dof_path", {"mechanism.preset": "four_bar", "mechanism.tau_normalisation": value})
        assert sc.build_mechanism(cfg).tau_normalisation == value
    with pytest.raises(ParameterError) as err:
        load_scenario("closed_6dof_path", {"mechanism.tau_normalisation": "maximum"})
    assert "mechanism.tau_normalisation" in str(err.value) and "analytic" in str(err.value)
    with pytest.raises(ParameterError, match="tau_normalisation"):
        make_mechanism("five_bar", tau_normalisation="max")
