import numpy as np

from tasks.extract.rotate import kabsch, robust_kabsch, second_consensus
from tasks.geometry import quaternion_xyzw, rotation_angle_deg, rotation_from_axis_angle


def _known_motion(rng, count=300):
    source = rng.uniform(-0.05, 0.05, size=(count, 3)) + np.array([0.0, 0.0, 0.6])
    rotation = rotation_from_axis_angle(rng.normal(size=3), np.radians(37.0))
    translation = np.array([0.04, -0.02, 0.03])
    return source, rotation, translation, source @ rotation.T + translation


def test_kabsch_recovers_known_rotation_on_noise_free_points():
    source, rotation, translation, target = _known_motion(np.random.default_rng(1))
    estimated, t = kabsch(source, target)
    assert rotation_angle_deg(estimated.T @ rotation) < 0.1
    assert np.linalg.norm(t - translation) < 1e-9
    assert np.isclose(np.linalg.det(estimated), 1.0)


def test_kabsch_never_returns_a_reflection():
    rng = np.random.default_rng(2)
    source = rng.normal(size=(50, 3))
    mirrored = source * np.array([1.0, 1.0, -1.0])
    rotation, _ = kabsch(source, mirrored)
    assert np.isclose(np.linalg.det(rotation), 1.0)


def test_robust_kabsch_ignores_twenty_percent_outliers():
    rng = np.random.default_rng(3)
    source, rotation, translation, target = _known_motion(rng)
    target = target + rng.normal(scale=0.001, size=target.shape)
    outliers = rng.choice(len(source), size=len(source) // 5, replace=False)
    target[outliers] += rng.uniform(-0.1, 0.1, size=(len(outliers), 3))
    naive, _ = kabsch(source, target)
    fit = robust_kabsch(source, target, inlier_distance_m=0.01)
    assert rotation_angle_deg(naive.T @ rotation) > 1.0  # the outliers do hurt a plain fit
    assert rotation_angle_deg(fit.rotation.T @ rotation) < 0.5
    assert np.linalg.norm(fit.translation - translation) < 0.002
    assert fit.inliers[outliers].mean() < 0.1


def test_the_points_a_fit_rejects_make_a_second_consensus_where_they_moved_together():
    """Two thirds of the tracks slid 2 cm together (along a knife's blade): the largest consensus is theirs, and the
    right third agrees on the true motion among themselves; random outliers agree on none."""
    rng = np.random.default_rng(4)
    source, rotation, translation, target = _known_motion(rng, count=90)
    slid = np.arange(90) < 60
    target[slid] += np.array([0.02, 0.0, 0.0])
    fit = robust_kabsch(source, target, inlier_distance_m=0.005)
    assert fit.inliers[slid].all() and not fit.inliers[~slid].any()
    other = second_consensus(source, target, fit, inlier_distance_m=0.005, min_inliers=20)
    assert np.array_equal(other.inliers, ~slid)
    assert rotation_angle_deg(other.rotation.T @ rotation) < 0.1
    assert np.linalg.norm(other.translation - translation) < 1e-6

    target[~slid] += rng.uniform(-0.1, 0.1, size=(30, 3))
    fit = robust_kabsch(source, target, inlier_distance_m=0.005)
    assert second_consensus(source, target, fit, inlier_distance_m=0.005, min_inliers=20) is None


def test_quaternion_matches_axis_angle_and_is_identity_at_rest():
    assert np.allclose(quaternion_xyzw(np.eye(3)), [0, 0, 0, 1])
    for angle in (10.0, 120.0, 179.0):
        axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
        q = quaternion_xyzw(rotation_from_axis_angle(axis, np.radians(angle)))
        half = np.radians(angle) / 2
        assert np.allclose(q, [*(axis * np.sin(half)), np.cos(half)], atol=1e-9)
