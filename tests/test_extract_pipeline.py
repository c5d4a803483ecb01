import dataclasses

import numpy as np
import pytest

from schemas.tables import from_rows
from tasks.extract import ClipInput, ExtractConfig, build_backends, extract, failed_row
from tasks.errors import (BackendError, EmptyMaskError, ExtractionError, MissingInputError,
                                  TooFewTrackedPointsError)
from tasks.extract.backends import PipelineParams
from tasks.extract.track import Tracks
from tasks.geometry import rotation_angle_deg
from toy_scene import make_clip


@pytest.fixture(scope="module")
def moving_object_clip():
    """A box picked up, carried 14 cm and turned 35 degrees while the head sways: 20 frames at 320x240."""
    return make_clip(num_frames=20, size=(240, 320), seed=0)


@pytest.fixture(scope="module")
def default_extraction(moving_object_clip):
    return extract(moving_object_clip.clip, build_backends(ExtractConfig()))


def _errors(extraction, toy):
    position = np.linalg.norm(extraction.positions - toy.start_positions, axis=1)
    rotation = np.array([rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, toy.start_rotations)])
    return position, rotation


def test_default_pipeline_recovers_the_known_trajectory(moving_object_clip, default_extraction):
    position, rotation = _errors(default_extraction, moving_object_clip)
    travelled = np.linalg.norm(moving_object_clip.start_positions[-1] - moving_object_clip.start_positions[0])
    assert travelled > 0.1
    assert np.median(position) <= 0.01 and np.median(rotation) <= 3.0, (np.median(position), np.median(rotation))
    # Frame 0 is the centroid of the sampled start points (on the eroded mask), a few mm from the whole visible
    # surface's centroid that the ground truth uses; the rotation starts at exactly identity.
    assert position[0] < 0.005 and np.array_equal(default_extraction.rotations[0], np.eye(3))
    # NaN where the tracked background decided alone (no ICP), else ICP's fitness
    fitness = default_extraction.registration_fitness
    assert np.isnan(fitness[1:]).all() or (fitness[np.isfinite(fitness)] > 0.5).all()


def test_slam_camera_motion_gives_the_same_trajectory(moving_object_clip):
    extraction = extract(moving_object_clip.clip, build_backends(ExtractConfig(camera_motion="slam")))
    position, rotation = _errors(extraction, moving_object_clip)
    assert np.median(position) <= 0.01 and np.median(rotation) <= 3.0


def test_rows_validate_against_the_trajectories_schema(moving_object_clip, default_extraction):
    row = default_extraction.row()
    assert row["quaternions"][0] == [0.0, 0.0, 0.0, 1.0]
    assert len(row["positions"]) == len(row["timestamps"]) == moving_object_clip.clip.num_frames
    assert row["backends"]["segmenter"] == "oracle" and row["backends"]["camera_motion"] == "colored-icp"
    failed = failed_row(moving_object_clip.clip, EmptyMaskError("no mask"), build_backends(ExtractConfig()))
    table = from_rows("trajectories", [row, failed])
    assert table.column("status").to_pylist() == ["ok", "failed"]
    assert table.column("error").to_pylist()[1] == "EmptyMaskError: no mask"


def test_tracks_2d_follow_the_object_not_the_background(moving_object_clip, default_extraction):
    object_step = np.diff(default_extraction.object_track_2d, axis=0)
    background_step = np.diff(default_extraction.background_track_2d, axis=0)
    cosine = np.sum(object_step * background_step, axis=1) / (
        np.linalg.norm(object_step, axis=1) * np.linalg.norm(background_step, axis=1) + 1e-12)
    assert np.mean(cosine) < 0.7  # BGTS of a really manipulated object stays under the paper's threshold
    assert np.linalg.norm(default_extraction.object_track_2d[-1] - default_extraction.object_track_2d[0]) > 20


class _SlidingTracker:
    """KLT, except that about 65 % of each point set's tracks (chosen at random, so that no turn of the object
    explains them) slide `slide_px` to the right together from the set's sixth frame on, as tracks slide along a
    knife's uniform blade in a fast turn and still pass the forward-backward check."""

    name = "klt"

    def __init__(self, inner, slide_px: float):
        self.inner, self.slide_px = inner, slide_px

    def track(self, frames, points):
        tracks = self.inner.track(frames, points)
        uv = tracks.uv.copy()
        slid = np.random.default_rng(len(points)).random(len(points)) < 0.65
        uv[6:, slid, 0] += self.slide_px
        return Tracks(uv, tracks.visible)


def test_tracks_that_slid_together_do_not_move_the_object_though_they_outnumber_the_right_ones(moving_object_clip):
    # 12 px is about 2 cm on the box: alone, the largest consensus (the slid tracks) moved it 23 mm in median and
    # 44 mm at worst; the right tracks' consensus moves as the object did the frames before
    backends = build_backends(ExtractConfig(camera_motion="slam"))
    extraction = extract(moving_object_clip.clip,
                         dataclasses.replace(backends, tracker=_SlidingTracker(backends.tracker, 12.0)))
    position, rotation = _errors(extraction, moving_object_clip)
    assert np.median(position) < 0.002 and position.max() < 0.003, position
    assert rotation.max() < 3.0, rotation


@pytest.fixture(scope="module")
def short_clip():
    return make_clip(num_frames=5, size=(120, 160), seed=1).clip


def test_empty_mask_is_an_empty_mask_error(short_clip):
    clip = dataclasses.replace(short_clip, masks=np.zeros_like(short_clip.masks))
    with pytest.raises(EmptyMaskError, match="start-frame mask of 'box' has 0 pixels"):
        extract(clip, build_backends(ExtractConfig(camera_motion="slam")))


def test_untrackable_frames_are_a_too_few_points_error(short_clip):
    frames = short_clip.frames.copy()
    frames[3:] = np.random.default_rng(0).integers(0, 255, size=frames[3:].shape, dtype=np.uint8)
    # colored ICP tracks the background (slam projects it from the poses, and the chained object fit holds the last
    # pose over a trailing gap of up to max_gap_frames)
    with pytest.raises(TooFewTrackedPointsError, match="frame [34] keeps .* background points"):
        extract(dataclasses.replace(short_clip, frames=frames), build_backends(ExtractConfig()))


def test_missing_inputs_and_unknown_backends_are_named(short_clip):
    bare = ClipInput(short_clip.clip_id, "box", short_clip.frames, short_clip.timestamps, short_clip.intrinsics)
    with pytest.raises(MissingInputError, match="'sensor' needs a depth stream"):
        extract(bare, build_backends())
    with pytest.raises(MissingInputError, match="'oracle' needs object masks"):
        extract(dataclasses.replace(bare, depth=short_clip.depth), build_backends())
    with pytest.raises(BackendError, match="unknown tracker backend 'spatracker'; known: cotracker, klt"):
        build_backends(ExtractConfig(tracker="spatracker"))
    assert issubclass(BackendError, ExtractionError)


def test_object_hidden_for_a_few_frames_is_bridged_by_reseeding_from_the_masks():
    """A plate (marked as the hand) hides the box completely over frames 5-7 while it is carried and turned: every
    tracked point is lost, yet with per-frame oracle masks the chain of rigid fits bridges the gap."""
    toy = make_clip(num_frames=14, size=(180, 240), seed=0, occluded_frames=(5, 7))
    assert (toy.clip.masks[5:8].sum(axis=(1, 2)) == 0).all() and toy.clip.masks[8].sum() > 100
    extraction = extract(toy.clip, build_backends(ExtractConfig()))
    assert (extraction.tracked_points[5:8] == 0).all() and (extraction.tracked_points[8:] >= 6).all()
    position, rotation = _errors(extraction, toy)
    assert np.median(position) <= 0.005 and position.max() <= 0.01, np.round(position * 1000, 1)
    # The same clip without the plate reaches 4.6 degrees at its end (35 degrees in 14 frames at 240 px).
    assert np.median(rotation) <= 4.0 and rotation.max() <= 6.0, np.round(rotation, 2)
    # A longer gap than the pipeline allows is still a failure, named by its frames.
    strict = dataclasses.replace(ExtractConfig(), pipeline=dataclasses.replace(PipelineParams(), max_gap_frames=2))
    with pytest.raises(TooFewTrackedPointsError, match="frames 5-7: too few object points for a rigid fit"):
        extract(toy.clip, build_backends(strict))


def test_background_tracks_lost_in_a_head_turn_are_reseeded():
    """The tracker loses every background point from frame 5 on (as when the head turns away): a new set sampled on
    frame 5's static background carries the camera motion and the background track on, instead of failing."""
    toy = make_clip(num_frames=12, size=(180, 240), seed=1)
    backends = build_backends(ExtractConfig(camera_motion="colored-icp"))
    real = backends.tracker.track
    calls = []

    def losing(frames, points):
        tracks = real(frames, points)
        if not calls:  # the first call tracks object and background points together from the start frame
            object_count = len(points) - int(np.sum(~toy.clip.masks[0][points[:, 1].astype(int),
                                                                        points[:, 0].astype(int)]))
            tracks.visible[5:, object_count:] = False
        calls.append(len(frames))
        return tracks

    backends.tracker.track = losing
    extraction = extract(toy.clip, backends)
    assert 12 - 4 in calls  # one re-seeded set, tracked from frame 4 (the last one still seen) to the end
    truth = np.linalg.inv(toy.clip.world_from_camera[0]) @ toy.clip.world_from_camera
    camera_error = np.linalg.norm(extraction.start_from_camera[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert camera_error.max() <= 0.003, np.round(camera_error * 1000, 2)
    position, _ = _errors(extraction, toy)
    assert np.median(position) <= 0.005
    # the background track keeps following the camera's image motion through the re-seeding
    assert np.abs(np.diff(extraction.background_track_2d[4:7], axis=0)).sum() > 0


def test_static_regions_dilate_only_around_what_they_exclude_with_the_same_result():
    import cv2

    from tasks.extract.pipeline import _grown
    from tasks.extract.segment import disk

    rng = np.random.default_rng(0)
    for _ in range(200):
        occupied = np.zeros((60, 80), np.uint8)
        for _ in range(rng.integers(0, 4)):  # 0-3 rectangles, some cut by the frame's edge
            top, left = rng.integers(0, 60), rng.integers(0, 80)
            occupied[top:top + rng.integers(1, 20), left:left + rng.integers(1, 20)] = 1
        margin = int(rng.integers(0, 10))
        assert np.array_equal(_grown(occupied, disk(margin), margin), cv2.dilate(occupied, disk(margin)) > 0)


def test_with_dataset_poses_the_background_is_projected_not_tracked_and_moves_as_the_tracked_one(
        moving_object_clip):
    """slam reads no tracks: the background's image motion follows from the poses and the depth. Its mean track
    (what BGTS compares the object's with) matches the KLT-tracked one of colored ICP on the same clip."""
    projected = extract(moving_object_clip.clip, build_backends(ExtractConfig(camera_motion="slam")))
    tracked = extract(moving_object_clip.clip, build_backends(ExtractConfig(camera_motion="colored-icp")))
    path = np.linalg.norm(np.diff(tracked.background_track_2d, axis=0), axis=1).sum()
    gap = np.linalg.norm(projected.background_track_2d - tracked.background_track_2d, axis=1).max()
    assert path > 20 and gap < 0.5, (path, gap)


def test_projected_background_points_are_hidden_where_something_passes_in_front():
    from tasks.camera.pinhole import Intrinsics
    from tasks.extract.pipeline import projected_background

    depth = np.full((3, 40, 60), 2.0, np.float32)
    depth[1, 10:30, 20:40] = 0.5  # a hand in front of the table in frame 1
    depth[2, :, :] = np.nan  # no depth at all in frame 2
    uv0 = np.array([[30.0, 20.0], [5.0, 5.0]])
    poses = np.tile(np.eye(4), (3, 1, 1))
    tracks = projected_background(uv0, depth, poses, Intrinsics(50.0, 50.0, 29.5, 19.5), tolerance_m=0.01)
    assert tracks.visible.tolist() == [[True, True], [False, True], [False, False]]
    assert np.allclose(tracks.uv[1], uv0)


def test_a_sliver_of_an_object_keeps_its_depth_at_whole_pixels():
    """An onion one or two pixels wide in the hand (a first sight of 13 pixels): each of its pixels has a neighbour
    to the right or below across the depth step, so `sample_depth` gives none of them a depth, and the clip failed
    with 2 object points. Where a mask keeps fewer than `min_object_points` that way, every pixel of it is a point,
    at its own depth; a mask with an inside keeps its points off the depth step as before."""
    from tasks.camera.pinhole import pixel_depth, sample_depth
    from tasks.extract.pipeline import object_points

    depth = np.full((40, 40), 0.9, np.float32)
    sliver = np.zeros((40, 40), bool)
    for i in range(14):
        sliver[20 - i // 2, 10 + i] = True
    depth[sliver] = 0.6
    v, u = np.nonzero(sliver)
    whole = np.stack([u, v], axis=1).astype(np.float64)
    assert np.isnan(sample_depth(depth, whole)).all()
    assert np.array_equal(pixel_depth(depth, whole), depth[v, u].astype(np.float64))
    points = object_points(sliver, depth, PipelineParams())
    assert sorted(map(tuple, points)) == sorted(map(tuple, whole))

    blob = np.zeros((40, 40), bool)
    blob[10:22, 10:22] = True
    depth = np.where(blob, 0.6, 0.9).astype(np.float32)
    inside = object_points(blob, depth, PipelineParams())
    assert len(inside) >= PipelineParams().min_object_points and np.isfinite(sample_depth(depth, inside)).all()


def test_the_grown_start_region_moves_the_material_point_not_the_motion():
    """Where the segmenter grows its start region by the tracked motion, the trajectory is the same rigid motion of
    the grown region's surface centroid: position(t) = R(t) c' + (position(t) - R(t) c)."""
    from scipy.spatial.transform import Rotation

    from tasks.extract.pipeline import _Chained, _completed_by_tracking, surface_centroid

    toy = make_clip(num_frames=6, size=(120, 160), seed=1)
    clip, truth = toy.clip, toy.clip.masks[0]
    part = truth & (np.arange(truth.shape[1]) < np.nonzero(truth)[1].mean())[None, :]
    c, c_whole = surface_centroid(part, clip.depth[0], clip), surface_centroid(truth, clip.depth[0], clip)
    rotations = Rotation.random(6, random_state=0).as_matrix()
    shifts = np.random.default_rng(0).normal(size=(6, 3))
    chained = _Chained(rotations @ c + shifts, rotations, np.zeros((6, 2)), np.full(6, 50), np.ones(6, bool), 0.0)

    class Grows:
        def tracked_completion(self, region, clip, depth, motions):
            assert [k for k, _, _ in motions] == list(range(6)) and (region == part).all()
            return truth

    backends = dataclasses.replace(build_backends(ExtractConfig(segmenter="motion")), segmenter=Grows())
    mask, positions = _completed_by_tracking(clip, backends, clip.depth, part, chained,
                                             np.tile(np.eye(4), (6, 1, 1)), c)
    assert (mask == truth).all() and np.allclose(positions, rotations @ c_whole + shifts)
