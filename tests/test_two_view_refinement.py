"""The two-view refinement's numerics (`advo.pipeline.classical.two_view`, `advo.pipeline.classical.least_squares`):
Levenberg-Marquardt and Huber weights on hand-worked curves, analytic Jacobians against central differences, and the
Sampson error on exact tracks."""
from __future__ import annotations

import numpy as np

from advo.vo.geometry import euler_to_matrix


def test_levenberg_marquardt_fits_a_known_curve_and_huber_weighs_by_hand():
    from advo.pipeline.classical.least_squares import huber_weights, levenberg_marquardt

    x = np.linspace(0.0, 2.0, 30)
    y = 3.0 * np.exp(-1.5 * x) + 0.5
    fit, cost = levenberg_marquardt(lambda p: p[0] * np.exp(-p[1] * x) + p[2] - y, np.array([1.0, 0.5, 0.0]), iters=50)
    np.testing.assert_allclose(fit, [3.0, 1.5, 0.5], atol=1e-5)
    assert cost < 1e-10
    np.testing.assert_allclose(huber_weights(np.array([0.2, -0.5, 2.0, -8.0]), 0.5), [1.0, 1.0, 0.5, 0.25])


def test_levenberg_marquardt_with_an_analytic_jacobian_fits_the_same_curve():
    from advo.pipeline.classical.least_squares import levenberg_marquardt

    x = np.linspace(0.0, 2.0, 30)
    y = 3.0 * np.exp(-1.5 * x) + 0.5
    residuals = lambda p: p[0] * np.exp(-p[1] * x) + p[2] - y
    jacobian = lambda p: np.column_stack([np.exp(-p[1] * x), -p[0] * x * np.exp(-p[1] * x), np.ones_like(x)])
    fit, cost = levenberg_marquardt(residuals, np.array([1.0, 0.5, 0.0]), iters=50, jacobian=jacobian)
    np.testing.assert_allclose(fit, [3.0, 1.5, 0.5], atol=1e-7)
    assert cost < 1e-14
    calls = []
    levenberg_marquardt(lambda p: calls.append(1) or residuals(p), np.array([1.0, 0.5, 0.0]), iters=3, jacobian=jacobian)
    assert len(calls) <= 3 * 2 + 1  # no residual evaluations for a Jacobian: the start and each step's trials


def test_the_heading_refinements_analytic_jacobian_matches_differences():
    """dE/dx (Rodrigues' own Jacobian, the heading's derivative) and the Sampson errors' derivative through it,
    against central differences of `sampson_px` over `_motion`'s parameters, for both heading signs; `SampsonTerms`'
    linear map against the direct formula."""
    from advo.pipeline.classical.two_view import SampsonTerms, _essential_and_derivatives, _motion, _skew, sampson_px

    rng = np.random.default_rng(5)
    x0 = np.c_[rng.normal(size=(60, 2)) * 0.3, np.ones(60)]
    x1 = x0 + np.c_[rng.normal(size=(60, 2)) * 0.01, np.zeros(60)]
    x = np.array([0.05, -0.1, 0.02, 0.1, -0.05])
    for sign in (1.0, -1.0):
        E, dE = _essential_and_derivatives(x, sign)
        R, t = _motion(x, sign)
        np.testing.assert_allclose(E, _skew(t) @ R, atol=1e-15)
        np.testing.assert_allclose(_essential_and_derivatives(x, sign, derivatives=False), E, atol=0)
        terms = SampsonTerms(x0, x1, 300.0)
        r, J = terms.residuals_and_jacobian(E, dE)
        np.testing.assert_allclose(r, sampson_px(R, t, x0, x1, 300.0), atol=1e-12)  # the direct formula
        np.testing.assert_allclose(terms.residuals(E), r, atol=1e-12)
        h = 1e-6 * np.eye(5)
        numeric = np.stack([(sampson_px(*_motion(x + h[k], sign), x0, x1, 300.0)
                             - sampson_px(*_motion(x - h[k], sign), x0, x1, 300.0)) / 2e-6 for k in range(5)], 1)
        assert np.abs(numeric).max() > 10.0
        np.testing.assert_allclose(J, numeric, rtol=0, atol=1e-6)


def test_the_whole_refinement_cost_has_its_analytic_jacobian_with_the_coupled_prior():
    """`forward_cost`'s Jacobian, the prior's rows with a coupling to the yaw included, against central differences of
    its residuals (Huber weights on, a prior centre off the parameters)."""
    from advo.pipeline.classical.two_view import SampsonTerms, forward_cost

    rng = np.random.default_rng(6)
    x0 = np.c_[rng.normal(size=(60, 2)) * 0.3, np.ones(60)]
    x1 = x0 + np.c_[rng.normal(size=(60, 2)) * 0.01, np.zeros(60)]
    x = np.array([0.01, 0.03, -0.01, 0.06, -0.02])
    for coupling in (0.0, 1.5):
        residuals, jacobian, centre = forward_cost(SampsonTerms(x0, x1, 300.0), 1.0, 0.5, 57.3, np.array([0.02, 0.01]),
                                                   coupling, prior_yaw=0.01)
        np.testing.assert_allclose(centre(x), [0.02 + coupling * (0.03 - 0.01), 0.01], atol=1e-15)  # hand-worked
        h = 1e-6 * np.eye(5)
        numeric = np.stack([(residuals(x + h[k]) - residuals(x - h[k])) / 2e-6 for k in range(5)], 1)
        np.testing.assert_allclose(jacobian(x), numeric, rtol=0, atol=1e-5)
        assert abs(jacobian(x)[-2, 1] + 57.3 * coupling) < 1e-12  # the coupled row: d(prior)/d(yaw)


def test_huber_slope_is_the_derivative_of_the_robust_residual():
    from advo.pipeline.classical.least_squares import huber_slope, huber_weights

    r = np.array([-3.1, -0.7, -0.3, 0.1, 0.45, 0.6, 2.2])
    h = 1e-7
    numeric = ((r + h) * huber_weights(r + h, 0.5) - (r - h) * huber_weights(r - h, 0.5)) / (2 * h)
    np.testing.assert_allclose(huber_slope(r, 0.5), numeric, atol=1e-7)
    np.testing.assert_allclose(huber_slope(np.array([0.2, 2.0, -8.0]), 0.5), [1.0, 0.25, 0.125])


def test_sampson_px_is_zero_on_exact_tracks_and_batches_row_by_row():
    from advo.pipeline.classical.two_view import sampson_px

    rng = np.random.default_rng(4)
    X = np.column_stack([rng.uniform(-5, 5, 40), rng.uniform(-2, 1.5, 40), rng.uniform(4, 30, 40)])
    R = euler_to_matrix(np.array([0.01, -0.03, 0.002])).T
    t = np.array([0.05, -0.01, -0.9])  # frame i -> i+1 coordinates
    x0 = X / X[:, 2:]
    X1 = X @ R.T + t
    x1 = X1 / X1[:, 2:]
    assert np.abs(sampson_px(R, t, x0, x1, 300.0)).max() < 1e-10  # the epipolar constraint holds exactly
    Rs = np.stack([euler_to_matrix(e) for e in rng.normal(scale=0.05, size=(5, 3))])
    ts = rng.normal(size=(5, 3))
    batch = sampson_px(Rs, ts, x0, x1, 300.0)  # five wrong motions at once
    assert batch.shape == (5, 40) and np.abs(batch).max() > 1.0
    np.testing.assert_allclose(batch, np.stack([sampson_px(Rk, tk, x0, x1, 300.0) for Rk, tk in zip(Rs, ts)]),
                               rtol=1e-12, atol=1e-12)
