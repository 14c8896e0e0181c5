"""The plant identifier's first period, the one it integrates by the trapezoid (no sample before
it yet), against its rows computed here from the same discrete-plant data: the posterior of
that one row in closed form."""

import numpy as np
import pytest

from dmp_drake.arm import load_model
from dmp_drake.arm.dynamics import ControllerModel
from dmp_drake.online.identifier import PlantIdentifier
from online.test_estimators_on_exact_rows import Held, play
from online.test_identifier_on_a_discrete_plant import H_S, LOAD_KG, swinging_discrete_plant

P_S, SIGMA = 0.04, 1e-3


@pytest.fixture(scope="module")
def arm():
    return load_model("planar2")


def first_row(arm, gear, drive):
    """(H (n, 1 + 2 n), d (n)) of the period [0, P]: the held sums of the discrete plant, the
    model terms by the trapezoid ([M] times the mean velocity, (P / 2) sum(r) - (h / 2) [r])."""
    n, s = arm.n_joints, round(P_S / H_S)
    q, qd, theta, v = gear[:, :n], gear[:, n:], drive[:, :n], drive[:, n:]
    a = H_S * (q[:s] - theta[:s]).sum(axis=0)
    b = H_S * qd[:s].sum(axis=0) - (theta[s] - theta[0])
    model = ControllerModel(arm, 1)
    (M0a, M1a, r0a, r1a), (M0b, M1b, r0b, r1b) = (model.load_parts(theta[i], v[i])
                                                  for i in (0, s))
    v_mean = 0.5 * (v[0] + v[s])

    def integral(f0, f1):
        return 0.5 * P_S * (f0 + f1) - 0.5 * H_S * (f1 - f0)
    d = (M0b[0] @ v[s] - M0a[0] @ v[0]) - (M0b[0] - M0a[0]) @ v_mean + integral(r0a, r0b)
    phi = (M1b[0] @ v[s] - M1a[0] @ v[0]) - (M1b[0] - M1a[0]) @ v_mean + integral(r1a, r1b)
    H = np.zeros((n, 1 + 2 * n))
    H[:, 0] = -phi
    H[np.arange(n), 1 + np.arange(n)] = a
    H[np.arange(n), 1 + n + np.arange(n)] = b
    return H, d


def test_the_first_period_is_the_trapezoids_row_posterior(arm):
    """Frozen after its first period (identify_until_s = P): m, k, c are the Gaussian posterior
    of that one row, Lambda = P0^-1 + H^T H / sigma^2, x = Lambda^-1 (P0^-1 x0 + H^T d /
    sigma^2), to 1e-9 relative; the swing has begun (the mass matrix changes over the period),
    so the row's mass work is not zero."""
    k, c = 0.92 * np.asarray(arm.stiffness), 1.15 * np.asarray(arm.damping)
    gear, drive = swinging_discrete_plant(arm, LOAD_KG, k, c, 0.2)
    ident = PlantIdentifier(arm, period_s=P_S, hold_step_s=H_S, prior_kg=0.3,
                            prior_variance_kg2=0.04, k_rel_std=0.5, c_rel_std=0.5, sigma=SIGMA,
                            identify_until_s=P_S)
    ctx = play(ident, Held(H_S, gear, drive), 0.2)
    H, d = first_row(arm, gear, drive)
    x0 = np.concatenate([[0.3], arm.stiffness, arm.damping])
    prior_var = np.concatenate([[0.04], (0.5 * np.asarray(arm.stiffness)) ** 2,
                                (0.5 * np.asarray(arm.damping)) ** 2])
    info = np.diag(1 / prior_var) + H.T @ H / SIGMA ** 2
    x = np.linalg.solve(info, x0 / prior_var + H.T @ d / SIGMA ** 2)
    got = np.concatenate([ident.load_output.Eval(ctx), ident.stiffness_output.Eval(ctx),
                          ident.damping_output.Eval(ctx)])
    np.testing.assert_allclose(got, x, rtol=1e-9)
    assert ident.variance_output.Eval(ctx)[0] == pytest.approx(np.linalg.inv(info)[0, 0],
                                                               rel=1e-9)
    n = arm.n_joints
    M1 = [ControllerModel(arm, 1).load_parts(drive[i, :n], drive[i, n:])[1][0] for i in (0, 4)]
    assert np.abs(M1[1] - M1[0]).max() > 1e-4
