"""Stage 4 on the object's surface: point-to-plane steps along the directions the surface constrains only, the
rotation the tracked points under-estimate on a rendered clip, frames no tracked point links registered by the
surface, and a clip that starts where its object comes into sight."""
import dataclasses

import numpy as np
import pytest

from tasks.errors import EmptyMaskError, StartNotLinkedError, TooFewTrackedPointsError
from tasks.extract import ExtractConfig, build_backends, extract
from tasks.extract.action import Bounds, trim_clip
from tasks.extract.backends import PipelineParams
from tasks.extract.surface import SurfaceBridgeParams, SurfaceICPParams, constrained_point_to_plane
from tasks.geometry import rigid, rotation_angle_deg, rotation_from_axis_angle, transform_points
from toy_scene import make_clip


def _box_surface(rng, sides=(0.05, 0.04, 0.03), count=3000):
    """Points and normals on three faces of a box (top, front, side), as a camera sees it, 0.6 m away."""
    face = rng.integers(0, 3, count)
    points = rng.uniform(-0.5, 0.5, (count, 3)) * np.asarray(sides)
    normals = np.zeros((count, 3))
    for axis in range(3):
        points[face == axis, axis] = 0.5 * sides[axis]
        normals[face == axis, axis] = 1.0
    return points + np.array([0.0, 0.0, 0.6]), normals


def _move(points, normals, motion):
    return transform_points(motion, points), normals @ motion[:3, :3].T


def _about(centre, axis, degrees, shift):
    """The motion turning by `degrees` about `axis` through `centre`, then shifting by `shift`."""
    rotation = rotation_from_axis_angle(axis, np.radians(degrees))
    return rigid(rotation, centre - rotation @ centre + np.asarray(shift))


def test_a_surface_that_pins_every_direction_gives_the_true_motion():
    source, _ = _box_surface(np.random.default_rng(0))
    centre = source.mean(axis=0)
    radius = float(np.sqrt(((source - centre) ** 2).sum(axis=1).mean()))
    truth = _about(centre, [0.3, 1.0, 0.2], 40, [0.05, -0.02, 0.03])
    target, normals = _move(*_box_surface(np.random.default_rng(1)), truth)  # another sampling of the surface
    lagging = _about(centre, [0.3, 1.0, 0.2], 34, [0.05, -0.02, 0.03])  # a tracked fit 6 degrees short
    refined, fitness = constrained_point_to_plane(source, target, normals, lagging, centre, radius, SurfaceICPParams())
    assert rotation_angle_deg(lagging[:3, :3] @ truth[:3, :3].T) > 5.0
    assert rotation_angle_deg(refined[:3, :3] @ truth[:3, :3].T) < 0.3 and fitness > 0.9
    assert np.linalg.norm(transform_points(refined, centre[None]) - transform_points(truth, centre[None])) < 0.001


def test_a_direction_the_surface_leaves_free_keeps_the_tracked_fit():
    """A flat patch: sliding along it and turning about its normal cost nothing, so plain ICP would wander there;
    the constrained steps correct only the offset across the plane and the tilts."""
    rng = np.random.default_rng(2)
    source = np.column_stack([rng.uniform(-0.03, 0.03, (2000, 2)), np.full(2000, 0.6)])
    normals = np.tile([0.0, 0.0, 1.0], (2000, 1))
    target = np.column_stack([rng.uniform(-0.03, 0.03, (2000, 2)), np.full(2000, 0.6)])
    centre = source.mean(axis=0)
    radius = float(np.sqrt(((source - centre) ** 2).sum(axis=1).mean()))
    tracked = _about(centre, [0.0, 0.0, 1.0], 5, [0.004, 0.0, 0.003])
    refined, _ = constrained_point_to_plane(source, target, normals, tracked, centre, radius, SurfaceICPParams())
    moved = transform_points(refined, centre[None])[0] - centre
    assert abs(moved[2]) < 1e-4  # the offset across the plane is corrected
    assert moved[0] == pytest.approx(0.004, abs=1e-4)  # the slide along it is the tracked fit's
    assert rotation_angle_deg(refined[:3, :3]) == pytest.approx(5.0, abs=0.05)  # and so is the turn about its normal


@pytest.mark.parametrize("segmenter", ["oracle", "motion"])
def test_the_refinement_recovers_the_rotation_the_tracks_underestimate(segmenter):
    toy = make_clip(num_frames=20, size=(240, 320), seed=1, object_rotation_deg=70.0)

    def errors(config):
        extraction = extract(toy.clip, build_backends(config))
        rotation = np.array([rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, toy.start_rotations)])
        position = np.linalg.norm(extraction.positions - toy.start_positions, axis=1)
        return np.median(rotation[1:]), np.median(position[1:])

    tracked = errors(ExtractConfig(segmenter=segmenter))
    refined = errors(ExtractConfig(segmenter=segmenter, surface_icp=SurfaceICPParams(enabled=True)))
    assert tracked[0] > 2.5  # the tracked points' fit lags the turn by degrees
    assert refined[0] < 0.3 and refined[1] <= tracked[1] + 0.0005, (tracked, refined)


class _BlindTracker:
    """KLT that loses every point on the given frames (as where a hand sweeps over a sparsely textured object): a
    track is lost for good at the first of them it reaches, so no tracked point links the frames on either side."""

    def __init__(self, inner, blind_frames: np.ndarray):
        self.inner, self.blind, self.name = inner, blind_frames, inner.name

    def track(self, frames, points):
        tracks = self.inner.track(frames, points)
        blinded = np.array([any(np.array_equal(f, b) for b in self.blind) for f in frames])
        blinded[0] = False
        if blinded.any():
            tracks.visible[np.argmax(blinded):] = False
        return tracks


def _extract_blinded(toy, config, blind=slice(5, 13)):
    """With the clip's camera poses (slam), so that only the object is tracked."""
    backends = build_backends(dataclasses.replace(config, camera_motion="slam"))
    return extract(toy.clip, dataclasses.replace(backends, tracker=_BlindTracker(backends.tracker,
                                                                                 toy.clip.frames[blind])))


def test_frames_no_track_links_are_registered_by_the_object_surface():
    toy = make_clip(num_frames=20, size=(240, 320), seed=1)
    with pytest.raises(TooFewTrackedPointsError, match="frames 5-11"):
        _extract_blinded(toy, ExtractConfig(surface_bridge=SurfaceBridgeParams(enabled=False)))
    extraction = _extract_blinded(toy, ExtractConfig())
    rotation = np.array([rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, toy.start_rotations)])
    position = np.linalg.norm(extraction.positions - toy.start_positions, axis=1)
    assert np.all(extraction.tracked_points[5:13] > 0)  # every blind frame has a fit of its own, none interpolated
    # registered onto the start surface, the blind frames do not add up their errors
    assert np.median(rotation[5:13]) < 0.5 and np.max(rotation) < 2.0, rotation.round(2)
    assert np.median(position[5:13]) < 0.003 and np.max(position) < 0.005, position.round(4)


def test_the_hand_that_hides_the_object_carries_it_across_the_gap():
    """A box held behind the hand that carries it: over the frames where none of it shows, the hand moving with it
    carries its pose (no point of the box is in those fits), instead of the clip failing."""
    toy = make_clip(num_frames=20, size=(240, 320), seed=1, held_by_hand=True)
    slam = ExtractConfig(camera_motion="slam")
    with pytest.raises(TooFewTrackedPointsError, match="frames 9-15"):
        no_carry = dataclasses.replace(slam, surface_bridge=SurfaceBridgeParams(hand_carry=False))
        extract(toy.clip, build_backends(no_carry))
    extraction = extract(toy.clip, build_backends(slam))
    carried = np.nonzero(extraction.tracked_points == 0)[0]
    assert carried.tolist() == [9, 10, 11, 12, 13]
    rotation = np.array([rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, toy.start_rotations)])
    position = np.linalg.norm(extraction.positions - toy.start_positions, axis=1)
    # The tracked fit of the sliver of box that shows has drifted by frame 8 (10 degrees, 21 mm); carried by the
    # hand, the hidden frames keep that pose's error and add little to it (measured: 0.5 degree, 2 mm).
    assert np.abs(rotation[carried] - rotation[8]).max() < 1.5, rotation.round(2)
    assert np.abs(position[carried] - position[8]).max() < 0.004, position.round(4)


def test_a_sliver_beside_the_fingers_is_carried_by_the_hand_that_holds_it():
    """The held box shows only 16 pixels beside the hand until the hand covers it, fewer than a surface needs
    (SurfaceBridgeParams.min_points): its tracked start points, not its surface, tell that it is in the hand (within
    `held_within_m` of the hand's pixels), so the hand carries it from the clip's first frame on instead of the clip
    failing. (Under the hand's pixels only, it was carried from frame 2 on, where the hand covers it.)"""
    toy = make_clip(num_frames=20, size=(240, 320), seed=1, held_by_hand=True)
    masks = toy.clip.masks.copy()
    for k in range(9):
        ys, xs = np.nonzero(masks[k])
        nearest = np.argsort((ys - ys.mean()) ** 2 + (xs - xs.mean()) ** 2)[:16]
        masks[k] = False
        masks[k][ys[nearest], xs[nearest]] = True
    assert SurfaceBridgeParams().min_points > 16 >= PipelineParams().min_mask_pixels
    slam = build_backends(ExtractConfig(camera_motion="slam"))
    extraction = extract(dataclasses.replace(toy.clip, masks=masks), slam)
    start = toy.clip.num_frames - extraction.clip.num_frames
    carried = np.nonzero(extraction.tracked_points == 0)[0]
    assert start == 0 and carried.tolist() == list(range(1, 13)), (start, extraction.tracked_points)
    truth = toy.start_rotations[start:]
    rotation = np.array([rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, truth)])
    position = np.linalg.norm(extraction.positions - toy.start_positions[start:], axis=1)
    # measured: 0.1-4.6 degrees; the position keeps the sliver's offset from the whole box's centroid (26 mm) to
    # within 3 mm
    assert rotation[carried].max() < 7.0, rotation.round(2)
    assert np.abs(position[carried] - position[0]).max() < 0.007, position.round(4)


def test_the_hand_carries_only_a_gap_that_would_fail_the_clip():
    """A gap the clip survives without the hand (here: `max_gap_frames` longer than it) keeps the fits of the
    object's own points and the interpolation between them: the hand's turn, acting over the distance between hand
    and object, carries a pose worse than that."""
    toy = make_clip(num_frames=20, size=(240, 320), seed=1, held_by_hand=True)
    survives = ExtractConfig(camera_motion="slam", pipeline=PipelineParams(max_gap_frames=12))
    no_carry = dataclasses.replace(survives, surface_bridge=SurfaceBridgeParams(hand_carry=False))
    extraction = extract(toy.clip, build_backends(survives))
    assert extraction.row() == extract(toy.clip, build_backends(no_carry)).row()
    assert (extraction.tracked_points[9:] == 0).all() and (extraction.tracked_points[:9] > 0).all()


def test_a_clip_starts_where_its_object_comes_into_sight():
    toy = make_clip(num_frames=20, size=(240, 320), seed=1)
    hidden = dataclasses.replace(toy.clip, masks=toy.clip.masks.copy())
    hidden.masks[:4] = False  # behind something until frame 4
    with pytest.raises(EmptyMaskError):
        extract(hidden, build_backends(ExtractConfig(pipeline=PipelineParams(max_first_sight_fraction=0.0))))
    late = extract(hidden, build_backends(ExtractConfig()))
    assert late.clip.num_frames == 16 and late.clip.timestamps[0] == toy.clip.timestamps[4]
    trimmed = extract(trim_clip(toy.clip, Bounds(float(toy.clip.timestamps[4]), float(toy.clip.timestamps[-1]))),
                      build_backends(ExtractConfig()))
    assert late.row() == trimmed.row()
    hidden.masks[:11] = False  # in sight only over the last 9 of 20 frames: more than half of the window is gone
    with pytest.raises(EmptyMaskError):
        extract(hidden, build_backends(ExtractConfig()))


def test_a_start_that_no_later_frame_fits_to_gives_way_to_the_next_sight():
    """An object glimpsed as the window opens and hidden at once (or a sliver too small to follow): no frame fits to
    that start, so the clip starts at the next frame in sight, as if it had come into sight there."""
    toy = make_clip(num_frames=20, size=(240, 320), seed=1)
    glimpsed = dataclasses.replace(toy.clip, masks=toy.clip.masks.copy())
    glimpsed.masks[1:8] = False  # frames 1-7: 7 frames without a fit, more than max_gap_frames (6)
    with pytest.raises(StartNotLinkedError, match="frames 1-7 after its start frame"):
        extract(glimpsed, build_backends(ExtractConfig(pipeline=PipelineParams(max_first_sight_fraction=0.0))))
    late = extract(glimpsed, build_backends(ExtractConfig()))
    assert late.clip.timestamps[0] == toy.clip.timestamps[8]
    trimmed = extract(trim_clip(toy.clip, Bounds(float(toy.clip.timestamps[8]), float(toy.clip.timestamps[-1]))),
                      build_backends(ExtractConfig()))
    assert late.row() == trimmed.row()


def test_the_track_check_compares_the_fit_with_its_own_points_after_a_reseed(monkeypatch):
    """The refinement's track check gets the tracked fit's points where they were at the start frame: moved by frame
    t's fit they land on the points it tracked there, by their tracking residual (millimetres), also after the chain
    re-seeded its points on a later frame (the seed frame's points moved forward instead were 15 cm off there, and
    every refinement after a re-seed was refused)."""
    from tasks.extract.surface import SurfaceRefiner

    residuals = []
    refine = SurfaceRefiner.refine

    def spy(self, t, mask, motion, tracked_start, tracked_now):
        residuals.append(np.median(np.linalg.norm(transform_points(motion, tracked_start) - tracked_now, axis=1)))
        return refine(self, t, mask, motion, tracked_start, tracked_now)

    monkeypatch.setattr(SurfaceRefiner, "refine", spy)
    toy = make_clip(num_frames=20, size=(240, 320), seed=1, object_rotation_deg=70.0)
    extraction = extract(toy.clip, build_backends(ExtractConfig(surface_icp=SurfaceICPParams(enabled=True))))
    reseeded = np.nonzero(np.diff(extraction.tracked_points) > 0)[0]
    assert len(reseeded), extraction.tracked_points  # the chain re-seeded: the case this is about
    assert len(residuals) == 19 and max(residuals) < 0.01, residuals
