"""Stage 4 refined by photometric alignment of the object's own pixels: the turn the tracked points under-estimate
recovered on a rendered clip, the normals the shading term reads, and the clip's light parted from each frame's
exposure."""
import numpy as np
import pytest

from tasks.camera.pinhole import Intrinsics
from tasks.extract import ExtractConfig, build_backends, extract
from tasks.extract.photometric import PhotometricParams, _reduced_light_equations, surface_normals
from tasks.geometry import rotation_angle_deg
from toy_scene import make_clip


def _errors(toy, config):
    """(rotation median, position median) over the frames after the start, degrees and metres."""
    extraction = extract(toy.clip, build_backends(config))
    rotation = np.array([rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, toy.start_rotations)])
    position = np.linalg.norm(extraction.positions - toy.start_positions, axis=1)
    return np.median(rotation[1:]), np.median(position[1:])


@pytest.mark.parametrize("shading", [True, False])
def test_the_object_pixels_recover_the_turn_the_tracks_underestimate(shading):
    toy = make_clip(num_frames=20, size=(240, 320), seed=1, object_rotation_deg=70.0)
    tracked = _errors(toy, ExtractConfig())
    refined = _errors(toy, ExtractConfig(photometric=PhotometricParams(enabled=True, shading=shading)))
    assert tracked[0] > 2.5  # the tracked points' fit lags the turn by degrees
    # the toy renders its texture one sample per pixel (aliased), which bounds what any alignment of pixels reaches
    assert refined[0] < 1.0 and refined[1] < tracked[1], (tracked, refined)


def test_masks_predicted_from_the_fit_are_not_refined_unless_asked():
    """With the motion segmenter frame t's mask is the tracked fit's own prediction: the refinement switched on leaves
    that fit as it is (the same rows as with it off) unless `predicted_masks` asks for it."""
    toy = make_clip(num_frames=12, size=(240, 320), seed=1, object_rotation_deg=50.0)

    def rotations(**photometric):
        config = ExtractConfig(segmenter="motion", photometric=PhotometricParams(**photometric))
        return extract(toy.clip, build_backends(config)).rotations

    switched_on = rotations(enabled=True)
    assert np.array_equal(switched_on, rotations(enabled=False))
    assert not np.allclose(switched_on, rotations(enabled=True, predicted_masks=True))


def test_surface_normals_of_a_tilted_plane_face_the_camera():
    k = Intrinsics(300.0, 300.0, 79.5, 59.5)
    v, u = np.mgrid[0:120, 0:160].astype(np.float64)
    # the plane n . X = d with n towards the camera (negative z), seen 0.5-0.7 m away
    normal = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=-1)
    depth = (-0.6 / (rays @ normal)).astype(np.float32)
    depth[:, 100:] += 0.3  # a depth edge: the pixels beside it get no normal
    uv = np.array([[40.0, 60.0], [80.0, 30.0], [99.0, 60.0], [100.0, 60.0]])
    normals = surface_normals(depth, uv, k)
    assert np.allclose(normals[:2], normal, atol=1e-3)
    assert np.allclose(normals[2:], 0.0)


def test_the_light_is_parted_from_exposure_over_frames():
    """Grey levels that follow the model exactly, r = grey (1 + e + k.n) + b - template (1 + k.R n) = 0, each frame
    with its own gain e and offset b: each frame's equations in the light alone (e, b eliminated) add up to the
    clip's light, which no single frame's of a box (three normals) would pin down."""
    rng = np.random.default_rng(0)
    light = np.array([0.2, -0.4, 0.5])
    normal_sum, rhs_sum = np.zeros((3, 3)), np.zeros(3)
    for frame in range(3):
        normals = np.eye(3)[rng.integers(0, 3, 400)]  # three faces
        turned = normals @ np.linalg.qr(rng.normal(size=(3, 3)))[0].T
        grey = rng.uniform(60, 200, 400)
        gain, offset = 0.1 * frame, -5.0 * frame
        template = (grey * (1 + gain + normals @ light) + offset) / (1 + turned @ light)
        lit = grey[:, None] * normals - template[:, None] * turned
        exposure = np.column_stack([grey, np.ones(400)])
        normal, rhs = _reduced_light_equations(lit, exposure, template - grey)
        if frame == 0:
            assert np.linalg.matrix_rank(normal, tol=1e-6 * np.abs(normal).max()) < 3
        normal_sum, rhs_sum = normal_sum + normal, rhs_sum + rhs
    assert np.allclose(np.linalg.solve(normal_sum, rhs_sum), light, atol=1e-6)


def test_a_frame_refined_again_replaces_its_evidence_for_the_light():
    """Across a gap the hand carries, the chained fit fits frames again: each frame counts once in the light."""
    from tasks.extract.photometric import PhotometricRefiner

    toy = make_clip(num_frames=8, size=(120, 160), seed=1, object_rotation_deg=30.0)
    clip = toy.clip
    cameras = np.linalg.inv(clip.world_from_camera[0]) @ clip.world_from_camera
    refiner = PhotometricRefiner(clip, clip.depth, clip.masks[0], cameras, PhotometricParams(enabled=True))
    motion = np.eye(4)
    refiner.refine(3, clip.masks[3], motion)
    once = refiner._light_normal.copy()
    refiner.refine(3, clip.masks[3], motion)
    assert np.abs(once).max() > 0 and np.allclose(refiner._light_normal, once)
    assert list(refiner._light_by_frame) == [3]


def test_the_settings_come_from_plain_data_and_bad_values_name_their_field():
    from tasks.errors import BackendError
    from tasks.extract.config_io import extract_config

    config = extract_config({"photometric": {"enabled": True, "blur_px": [1.0, 0.0], "min_constraint": 0.1}})
    assert config.photometric == PhotometricParams(enabled=True, blur_px=(1.0, 0.0), min_constraint=0.1)
    assert config.fingerprint() != extract_config({}).fingerprint() == ExtractConfig().fingerprint()
    with pytest.raises(BackendError, match=r"photometric\.enabled: expected true or false"):
        extract_config({"photometric": {"enabled": "yes"}})
    with pytest.raises(BackendError, match=r"photometric: unknown setting\(s\) blur"):
        extract_config({"photometric": {"blur": 1.0}})
