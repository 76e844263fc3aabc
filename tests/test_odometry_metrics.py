"""ATE / RPE against known ground truth, and agreement with evo on TUM files written by the project."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.errors import PoseError
from iglnav_geo.geometry.se3 import inverse, make_pose, se3_exp, so3_exp
from iglnav_geo.odometry import ate_errors, ate_rmse, path_length, rpe, rpe_errors, umeyama


def _trajectory(rng, n=80):
    """A smooth hand-held-like trajectory: (N, 4, 4)."""
    T = [np.eye(4)]
    for _ in range(n - 1):
        xi = np.concatenate([rng.normal(0, 0.01, 3) + [0.01, 0, 0], rng.normal(0, 0.01, 3)])
        T.append(T[-1] @ se3_exp(xi))
    return np.stack(T)


def test_umeyama_recovers_rigid_and_similarity(rng):
    src = rng.normal(size=(50, 3))
    R = so3_exp(rng.normal(size=3))
    t = rng.normal(size=3)
    R1, t1, s1 = umeyama(src, src @ R.T + t)
    np.testing.assert_allclose(R1, R, atol=1e-10)
    np.testing.assert_allclose(t1, t, atol=1e-10)
    assert s1 == 1.0
    R2, t2, s2 = umeyama(src, 2.5 * src @ R.T + t, with_scale=True)
    np.testing.assert_allclose([s2], [2.5], rtol=1e-10)
    np.testing.assert_allclose(R2, R, atol=1e-10)


def test_ate_is_invariant_to_a_rigid_world_change_and_measures_noise(rng):
    gt = _trajectory(rng)
    A = make_pose(so3_exp([0.3, -1.0, 2.0]), [5.0, -2.0, 1.0])
    assert ate_rmse(A @ gt, gt) < 1e-9
    assert ate_rmse(A @ gt, gt, align=False) > 1.0
    noisy = gt.copy()
    noise = rng.normal(0, 0.01, size=(len(gt), 3))
    noisy[:, :3, 3] += noise
    # alignment can only lower the error, and it fits 6 dof out of 3N numbers: close to the noise RMS
    e = ate_rmse(A @ noisy, gt)
    rms = np.sqrt((noise**2).sum(1).mean())
    assert e <= rms + 1e-12
    assert e > 0.9 * rms
    assert ate_errors(noisy, gt, align=False) == pytest.approx(np.linalg.norm(noise, axis=1))


def test_rpe_of_a_constant_bias_per_step(rng):
    gt = _trajectory(rng, 30)
    bias = make_pose(np.eye(3), [0.002, 0.0, 0.0])
    est = [gt[0]]
    for i in range(1, len(gt)):
        est.append(est[-1] @ (inverse(gt[i - 1]) @ gt[i]) @ bias)
    est = np.stack(est)
    assert rpe(est, gt, 1) == pytest.approx(0.002, abs=1e-12)
    assert rpe(est, gt, 1, part="rot") == pytest.approx(0.0, abs=1e-7)
    et, _ = rpe_errors(est, gt, 2)
    np.testing.assert_allclose(et, 0.004, atol=1e-6)  # two biased steps along x (small rotations between)
    assert path_length(gt) > 0.2


def test_metric_input_errors(rng):
    gt = _trajectory(rng, 5)
    with pytest.raises(PoseError):
        ate_rmse(gt[:4], gt)
    with pytest.raises(PoseError):
        rpe(gt, gt, 5)
    bad = gt.copy()
    bad[2, 0, 3] = np.nan
    with pytest.raises(PoseError):
        ate_rmse(bad, gt)


def test_tum_output_gives_the_same_ate_and_rpe_in_evo(tmp_path, rng):
    evo_sync = pytest.importorskip("evo.core.sync")
    from evo.core import metrics
    from evo.tools import file_interface

    from iglnav_geo.data import write_tum_trajectory

    gt = _trajectory(rng, 120)
    est = gt.copy()
    drift = np.cumsum(rng.normal(0, 0.003, size=(len(gt), 3)), axis=0)
    est[:, :3, 3] += drift
    est = make_pose(so3_exp([0.1, 0.2, -0.3]), [1, 2, 3]) @ est  # another world frame, as odometry has
    t = 1000.0 + np.arange(len(gt)) / 30.0
    write_tum_trajectory(tmp_path / "gt.txt", t, gt)
    write_tum_trajectory(tmp_path / "est.txt", t, est)

    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
    traj = file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt"))
    ref, traj = evo_sync.associate_trajectories(ref, traj)
    traj.align(ref, correct_scale=False)  # evo_ape -a
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, traj))
    ours = ate_rmse(est, gt)
    assert ours > 0.005  # a real error, not a trivially zero one
    assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(ours, rel=1e-5, abs=1e-7)

    ref2 = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
    traj2 = file_interface.read_tum_trajectory_file(str(tmp_path / "est.txt"))
    rpe_m = metrics.RPE(metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames)
    rpe_m.process_data((ref2, traj2))
    assert rpe_m.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(rpe(est, gt, 1), rel=1e-5, abs=1e-7)
