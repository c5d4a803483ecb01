"""GT re-expression at an extractor's own start frame and timestamps (tasks/synth/truth.py)."""
import numpy as np

from tasks.geometry import quaternion_xyzw, quaternion_xyzw_to_matrix, rigid, rotation_from_axis_angle
from tasks.synth.truth import VideoTruth, camera_errors, geodesic_deg, trajectory_errors


def _rows(num_frames=10):
    """A camera turning and moving, and a 'mug' translating and spinning about world z, as GT table rows."""
    frames, poses = [], []
    for k in range(num_frames):
        cam = rigid(rotation_from_axis_angle([0, 1, 0.2], 0.02 * k) @ rotation_from_axis_angle([1, 0, 0], -2.0),
                    np.array([0.01 * k, -0.4, 0.5]))
        obj = rigid(rotation_from_axis_angle([0, 0, 1], 0.1 * k), np.array([0.02 * k, 0.0, 0.05]))
        frames.append({"frame_index": k, "camera_position": cam[:3, 3].tolist(),
                       "camera_quaternion": quaternion_xyzw(cam[:3, :3]).tolist()})
        poses.append({"frame_index": k, "object": "mug", "position": obj[:3, 3].tolist(),
                      "quaternion": quaternion_xyzw(obj[:3, :3]).tolist(), "visible_pixels": 100,
                      "visible_centroid_object": [0.03, 0.0, 0.01]})
        poses.append({"frame_index": k, "object": "bowl", "position": [0.3, 0.0, 0.0], "quaternion": [0, 0, 0, 1],
                      "visible_pixels": 0, "visible_centroid_object": None})
    return frames, poses


def test_reexpression_at_a_later_start_frame_matches_a_direct_computation():
    frames, poses = _rows()
    truth = VideoTruth.from_tables(frames, poses)
    gt = truth.reexpress("mug", [3, 5, 7])
    cam3 = np.linalg.inv(truth.world_from_camera[3])
    for i, k in enumerate([3, 5, 7]):
        obj = truth.world_from_object[("mug", k)]
        expected = (cam3 @ obj @ np.array([0.03, 0.0, 0.01, 1.0]))[:3]
        assert np.allclose(gt.positions[i], expected)
        assert np.allclose(gt.origin_positions[i], (cam3 @ obj)[:3, 3])
    # Spinning 0.1 rad per frame about world z: 0, 0.2, 0.4 rad relative to frame 3, whatever the camera does.
    assert np.allclose(geodesic_deg(gt.rotations), np.degrees([0.0, 0.2, 0.4]))
    assert np.allclose(gt.start_from_camera[0], np.eye(4))
    # The rotation is expressed in the start camera: it maps start-camera vectors of the moving object.
    r = gt.rotations[2]
    offset0 = gt.positions[0] - gt.origin_positions[0]
    assert np.allclose(r @ offset0, gt.positions[2] - gt.origin_positions[2])


def test_errors_vanish_for_the_truth_and_measure_a_known_offset():
    frames, poses = _rows()
    truth = VideoTruth.from_tables(frames, poses)
    gt = truth.reexpress("mug", [2, 4, 6, 8])
    quats = [quaternion_xyzw(r) for r in gt.rotations]
    e = trajectory_errors(gt, gt.positions, quats)
    assert np.allclose(e["position_m"], 0, atol=1e-9) and np.allclose(e["rotation_deg"], 0, atol=1e-5)
    assert np.allclose(e["origin_m"], np.linalg.norm([0.03, 0.0, 0.01]))
    tilted = [quaternion_xyzw(r @ rotation_from_axis_angle([1, 0, 0], np.radians(5))) for r in gt.rotations]
    e = trajectory_errors(gt, gt.positions + [0.0, 0.003, 0.004], tilted)
    assert np.allclose(e["position_m"], 0.005) and np.allclose(e["rotation_deg"], 5.0, atol=1e-6)
    c = camera_errors(gt, gt.start_from_camera)
    assert np.allclose(c["translation_m"], 0, atol=1e-9) and np.allclose(c["rotation_deg"], 0, atol=1e-5)
    assert np.allclose(quaternion_xyzw_to_matrix(quats), gt.rotations)


def test_an_object_invisible_at_the_start_has_no_material_point():
    frames, poses = _rows()
    gt = VideoTruth.from_tables(frames, poses).reexpress("bowl", [0, 1])
    assert gt.positions is None and gt.start_visible_pixels == 0
    assert np.isnan(trajectory_errors(gt, np.zeros((2, 3)), [[0, 0, 0, 1]] * 2)["position_m"]).all()


def test_an_object_shows_where_any_pixel_of_it_is_in_sight():
    frames, poses = _rows()
    poses[2 * 7]["visible_pixels"] = 0  # the mug hidden at frame 7
    truth = VideoTruth.from_tables(frames, poses)
    assert truth.shows("mug", [6, 7]) and not truth.shows("mug", [7])
    assert not truth.shows("bowl", range(10))


def test_rotation_ratio_reads_an_under_estimated_turn():
    from scipy.spatial.transform import Rotation

    gt = VideoTruth.from_tables(*_rows()).reexpress("mug", [2, 4, 6, 8])  # turned 0, 11.5, 22.9, 34.4 degrees
    half = Rotation.from_rotvec(0.5 * Rotation.from_matrix(gt.rotations).as_rotvec()).as_matrix()
    ratio = trajectory_errors(gt, gt.positions, [quaternion_xyzw(r) for r in half])["rotation_ratio"]
    assert np.isnan(ratio[0]) and np.allclose(ratio[1:], 0.5)
