"""The goal pose from 3D point pairs (goal pixel + goal depth vs rendered pixel + rendered depth): rigid RANSAC,
then one robust GTSAM graph of the goal pose and the rendered viewpoints (IGL-Nav Sec. 3.3's matching-constrained
optimisation), presolved by the same problem in vectorised numpy (:func:`irls_pose`)."""
from __future__ import annotations

import numpy as np

from iglnav_geo.geometry import se3
from iglnav_geo.geometry.align import rigid_fit, rigid_fit_batch


def point_pair_error(X: np.ndarray, V: np.ndarray, p: np.ndarray, q: np.ndarray, jacobians: bool = False):
    """Residual ``p - X^-1 V q`` (3,), in the GOAL camera frame, of a goal point ``p`` (goal camera frame, from the
    goal depth) and a rendered point ``q`` (the viewpoint's camera frame, from the rendered depth); poses
    ``X = T_world_goal``, ``V = T_world_view`` (4x4). In the goal camera frame the noise is anisotropic and fixed:
    tight across the goal pixel's ray (pixel precision), loose along it (depth noise). With ``jacobians``: also the
    (3, 6) derivatives w.r.t. right perturbations ``X Exp(xi)``, ``V Exp(xi)`` in GTSAM's tangent order
    (rotation, translation)."""
    RX, RV = X[:3, :3], V[:3, :3]
    w = RV @ q + V[:3, 3]
    c = RX.T @ (w - X[:3, 3])
    e = p - c
    if not jacobians:
        return e
    HX = np.hstack([-se3.hat(c), np.eye(3)])
    RXV = RX.T @ RV
    HV = np.hstack([RXV @ se3.hat(q), -RXV])
    return e, HX, HV


def pair_covariance(p: np.ndarray, sigma_px: float, focal: float, sigma_depth: float) -> np.ndarray:
    """(3, 3) covariance of a goal point ``p`` (camera frame): ``sigma_px`` pixels across its ray (at its depth and
    ``focal``), ``sigma_depth`` metres along it."""
    r = p / max(np.linalg.norm(p), 1e-9)
    lat = (sigma_px * p[2] / focal) ** 2
    return lat * (np.eye(3) - np.outer(r, r)) + sigma_depth ** 2 * np.outer(r, r)


def point_pair_factor(key_x: int, key_v: int, p: np.ndarray, q: np.ndarray, noise):
    """GTSAM factor between the goal pose ``key_x`` and a viewpoint pose ``key_v``: :func:`point_pair_error`."""
    import gtsam

    p = np.asarray(p, np.float64)
    q = np.asarray(q, np.float64)

    def error(this, values, H):
        X = values.atPose3(this.keys()[0]).matrix()
        V = values.atPose3(this.keys()[1]).matrix()
        if H is None:
            return point_pair_error(X, V, p, q)
        e, HX, HV = point_pair_error(X, V, p, q, True)
        H[0] = HX
        H[1] = HV
        return e

    return gtsam.CustomFactor(noise, [key_x, key_v], error)


def robust_weights(r: np.ndarray, robust: str, k: float) -> np.ndarray:
    """IRLS weights of whitened residual norms ``r`` under GTSAM's Huber / Cauchy M-estimators (threshold k)."""
    if robust == "huber":
        return np.where(r <= k, 1.0, k / np.maximum(r, 1e-12))
    return 1.0 / (1.0 + (r / k) ** 2)


def irls_pose(T0: np.ndarray, P: np.ndarray, W: np.ndarray, L: np.ndarray, robust: str = "huber", k: float = 1.345,
              iterations: int = 30, tol: float = 1e-9) -> np.ndarray:
    """The same robust point-pair problem as :func:`solve_pose_graph` with the viewpoints held fixed, solved in
    numpy by iteratively reweighted Gauss-Newton: goal points ``P`` (N, 3, goal camera frame), their rendered
    partners ``W`` (N, 3, world), whitening matrices ``L`` (N, 3, 3, ``L^T L = C^-1``). Residual ``p - X^-1 w``;
    update ``R <- R Exp(phi)``, ``t <- t + R v`` (GTSAM's Pose3 retract, tangent order (phi, v))."""
    T = np.asarray(T0, np.float64).copy()
    n = len(P)
    if n < 3:
        return T
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    for _ in range(int(iterations)):
        R, t = T[:3, :3], T[:3, 3]
        c = (W - t) @ R
        e = P - c
        we = np.einsum("nij,nj->ni", L, e)
        wgt = robust_weights(np.linalg.norm(we, axis=1), robust, k)
        J = np.einsum("nij,njk->nik", L, np.concatenate([-se3.hat(c), eye], axis=2))   # (N, 3, 6)
        H = np.einsum("n,nji,njk->ik", wgt, J, J)
        g = np.einsum("n,nji,nj->i", wgt, J, we)
        try:
            dx = -np.linalg.solve(H + 1e-12 * np.eye(6), g)
        except np.linalg.LinAlgError:
            break
        Rn = R @ se3.so3_exp(dx[:3])
        T = se3.make_pose(Rn, t + R @ dx[3:])
        if np.linalg.norm(dx) < tol:
            break
    return T


def solve_pose_graph(T0: np.ndarray, views: list[np.ndarray], pairs: list[tuple[int, np.ndarray, np.ndarray]],
                     covariances: list[np.ndarray], robust: str = "huber", k: float = 1.345,
                     view_sigma: float = 1e-4, presolve: bool = True, max_iterations: int = 30):
    """Goal pose from point pairs in one GTSAM graph: ``X`` (initial ``T0``) and the rendered viewpoints
    ``views[k]`` (tight priors: a render's pose is exact), one robust :func:`point_pair_factor` per
    ``(k, p_goal, q_view)`` in ``pairs`` with Gaussian noise ``covariances[i]`` (goal camera frame), solved by
    Levenberg-Marquardt. ``presolve``: ``X`` starts from :func:`irls_pose` (the same problem, viewpoints fixed,
    vectorised numpy), so GTSAM's Python factors are evaluated for a few iterations instead of ~30 (the solution is
    the same within the LM tolerance). Returns (T_world_goal (4, 4), whitened residual norms per pair)."""
    import gtsam

    if presolve and pairs:
        Pp = np.array([p for _, p, _ in pairs], np.float64)
        Ww = np.array([views[j][:3, :3] @ q + views[j][:3, 3] for j, _, q in pairs], np.float64)
        Lw = np.linalg.cholesky(np.linalg.inv(np.asarray(covariances, np.float64))).transpose(0, 2, 1)
        T0 = irls_pose(T0, Pp, Ww, Lw, robust, k)

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    X = gtsam.symbol("x", 0)
    values.insert(X, gtsam.Pose3(np.asarray(T0, np.float64)))
    prior = gtsam.noiseModel.Isotropic.Sigma(6, view_sigma)
    for j, V in enumerate(views):
        key = gtsam.symbol("v", j)
        values.insert(key, gtsam.Pose3(np.asarray(V, np.float64)))
        graph.add(gtsam.PriorFactorPose3(key, gtsam.Pose3(np.asarray(V, np.float64)), prior))
    est = gtsam.noiseModel.mEstimator
    whiten = []
    for (j, p, q), C in zip(pairs, covariances):
        m = est.Huber.Create(k) if robust == "huber" else est.Cauchy.Create(k)
        noise = gtsam.noiseModel.Robust.Create(m, gtsam.noiseModel.Gaussian.Covariance(np.asarray(C, np.float64)))
        graph.add(point_pair_factor(X, gtsam.symbol("v", j), p, q, noise))
        whiten.append(np.linalg.cholesky(np.linalg.inv(C)).T)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    params.setRelativeErrorTol(1e-7)
    res = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    T = res.atPose3(X).matrix()
    if not pairs:
        return T, np.zeros(0)
    Vs = [res.atPose3(gtsam.symbol("v", j)).matrix() for j in range(len(views))]
    Pp = np.array([p for _, p, _ in pairs], np.float64)
    Ww = np.array([Vs[j][:3, :3] @ q + Vs[j][:3, 3] for j, _, q in pairs], np.float64)
    e = Pp - (Ww - T[:3, 3]) @ T[:3, :3]                      # point_pair_error, vectorised
    r = np.linalg.norm(np.einsum("nij,nj->ni", np.asarray(whiten), e), axis=1)
    return T, r


def ransac_rigid(p: np.ndarray, q: np.ndarray, thresh: float, iterations: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Rigid RANSAC on 3D pairs: (T (4, 4), inlier mask (N,)); the best minimal model refitted on its inliers.
    Every minimal sample is drawn and scored at once (batched Kabsch; degenerate near-collinear triples are
    skipped)."""
    n = len(p)
    best = np.zeros(n, bool)
    if n < 3:
        return np.eye(4), best
    idx = np.stack([rng.choice(n, 3, replace=False) for _ in range(int(iterations))])
    P3, Q3 = p[idx], q[idx]
    # rank >= 2: the triple spans a triangle (its two edge vectors' cross product is not ~0)
    area = np.linalg.norm(np.cross(P3[:, 1] - P3[:, 0], P3[:, 2] - P3[:, 0]), axis=1)
    ok = area > 1e-3 * np.maximum(1e-9, np.linalg.norm(P3[:, 1] - P3[:, 0], axis=1))
    if not ok.any():
        return np.eye(4), best
    R, t = rigid_fit_batch(P3[ok], Q3[ok])
    counts = np.empty(len(R), int)
    masks = []
    for c0 in range(0, len(R), 64):     # chunks: (64, N, 3) residuals at a time
        res = np.einsum("bij,nj->bni", R[c0:c0 + 64], p) + t[c0:c0 + 64, None] - q[None]
        m = np.einsum("bni,bni->bn", res, res) < thresh * thresh
        counts[c0:c0 + 64] = m.sum(1)
        masks.append(m)
    k = int(np.argmax(counts))          # the first best, as a sequential loop keeping strict improvements
    best = np.concatenate(masks)[k]
    if best.sum() < 3:
        return np.eye(4), np.zeros(n, bool)
    return refit_rigid(p, q, best, thresh)


def refit_rigid(p: np.ndarray, q: np.ndarray, best: np.ndarray, thresh: float) -> tuple[np.ndarray, np.ndarray]:
    """The rigid pose fitted on the pairs ``best`` (at least 3), refitted twice on the pairs within ``thresh`` of
    it: (T (4, 4), inlier mask (N,))."""
    for _ in range(2):  # refit on the inliers, re-select
        T = rigid_fit(p[best], q[best])
        inl = np.linalg.norm(p @ T[:3, :3].T + T[:3, 3] - q, axis=1) < thresh
        if inl.sum() < 3:
            break
        best = inl
    return rigid_fit(p[best], q[best]), best
