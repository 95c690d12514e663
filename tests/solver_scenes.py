"""Point-level scenes for the solver tests and benchmarks/real.py (no images).

``long_lens_views``: a 640 × 480 camera with D_u = D_v = 1 (f in px) and a long lens (about
12° field of view), views of OpenCV's 4 × 11 asymmetric grid nearly face on (tilts 2–15°) —
the geometry of the shared real sets, in which the principal point is ill-determined and the
cost of eq 10 has several local minima.
"""

from __future__ import annotations

import numpy as np

from heikkila_cli.model.camera import Sensor, project
from heikkila_cli.model.estimate import ViewData
from heikkila_cli.model.rotation import matrix_from_euler, rvec_from_matrix
from heikkila_cli.targets import CircleGrid

LONG_SENSOR = Sensor((640, 480), (640.0, 480.0), None, "long-lens-640")
# s_u, f [px], u0, v0, k1 [px⁻²], k2 [px⁻⁴], k3, p1 [px⁻¹], p2 [px⁻¹]
LONG_TRUTH = np.array([1.0, 3000.0, 330.0, 230.0, -2.0e-8, 0.0, 0.0, 2.0e-6, -1.0e-6])
ACIRCLES = CircleGrid("asymmetric-circle-grid", 11, 4, 20.0, 5.0)


def long_lens_views(n_views=10, noise=0.2, seed=0, params=LONG_TRUTH, tilt=(2.0, 15.0), distance=(1800.0, 2400.0)):
    """Views nearly face on of the 4 × 11 grid (centred), i.i.d. Gaussian noise ``noise`` px."""
    rng = np.random.default_rng(seed)
    X = ACIRCLES.object_points()
    X = X - X.mean(axis=0) * np.array([1.0, 1.0, 0.0])
    views, poses = [], []
    for k in range(n_views):
        a = rng.uniform(0, 2 * np.pi)
        tilt_deg = rng.uniform(*tilt)
        R = matrix_from_euler(np.radians(tilt_deg) * np.cos(a), np.radians(tilt_deg) * np.sin(a), rng.uniform(-0.5, 0.5))
        z = rng.uniform(*distance)
        t = np.array([rng.uniform(-0.1, 0.1) * z, rng.uniform(-0.08, 0.08) * z, z])
        rvec = rvec_from_matrix(R)
        uv = project(X, rvec, t, params, LONG_SENSOR) + rng.normal(0.0, noise, (len(X), 2))
        views.append(ViewData(f"view{k:02d}", ACIRCLES.ids(), X.copy(), uv, ACIRCLES.normals()))
        poses.append((rvec, t))
    return views, poses


def scipy_minimum(views, sensor, params0, poses0, free):
    """The minimum of eq 10 scipy's least_squares (trust-region reflective, analytic Jacobian
    from ``batched_projection``, tight tolerances) reaches from a start: (cost, params)."""
    from scipy.optimize import least_squares

    from heikkila_cli.model.camera import batched_projection

    X = np.concatenate([v.object for v in views])
    obs = np.concatenate([v.image for v in views])
    counts = [v.n for v in views]
    view_of = np.repeat(np.arange(len(views)), counts)
    m = len(free)

    def unpack(x):
        p = np.asarray(params0, float).copy()
        p[free] = x[:m]
        q = x[m:].reshape(-1, 6)
        return p, [(r[:3], r[3:]) for r in q]

    def fun(x):
        p, ps = unpack(x)
        pred, _, _, _ = batched_projection(X, view_of, p, ps, sensor, free, want_jac=False)
        return (pred - obs).ravel()

    def jac(x):
        p, ps = unpack(x)
        _, ji, je, _ = batched_projection(X, view_of, p, ps, sensor, free, want_jac=True)
        n = len(X)
        J = np.zeros((2 * n, m + 6 * len(views)))
        J[:, :m] = ji.reshape(2 * n, m)
        rows = np.arange(2 * n)
        for k in range(len(views)):
            sel = np.repeat(view_of == k, 2)
            J[np.ix_(rows[sel], np.arange(m + 6 * k, m + 6 * k + 6))] = je[view_of == k].reshape(-1, 6)
        return J

    x0 = np.concatenate([np.asarray(params0, float)[free], np.concatenate([np.concatenate(q) for q in poses0])])
    sol = least_squares(fun, x0, jac=jac, method="trf", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=5000)
    p, _ = unpack(sol.x)
    return float(np.sum(sol.fun**2)), p
