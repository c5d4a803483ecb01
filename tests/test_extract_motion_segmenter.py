import dataclasses

import numpy as np
import pytest

from tasks.camera.pinhole import Intrinsics
from tasks.errors import EmptyMaskError, TooFewTrackedPointsError
from tasks.extract import ExtractConfig, build_backends, extract
from tasks.extract.backends import PipelineParams
from tasks.extract.segment import (MotionEvidence, MotionSegmenter, MotionSegmenterParams, independent_motion,
                                   view_edge)
from tasks.extract.surface import SurfaceBridgeParams
from tasks.geometry import rotation_angle_deg
from toy_scene import make_clip, smooth_texture


@pytest.fixture(scope="module")
def moving_object_clip():
    return make_clip(num_frames=20, size=(240, 320), seed=0)


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_motion_segmenter_finds_the_moving_object_while_the_camera_moves(moving_object_clip):
    clip = moving_object_clip.clip
    assert np.abs(np.diff(clip.world_from_camera[:, :3, 3], axis=0)).sum() > 0.02  # the head does move
    mask = MotionSegmenter().segment(clip, clip.depth)
    static_box = ~clip.masks[0] & (clip.depth[0] < np.median(clip.depth[0]) - 0.05)
    assert _iou(mask, clip.masks[0]) > 0.5
    assert (mask & static_box).sum() < 0.05 * mask.sum()  # the static box moves only with the camera


def test_motion_segmenter_pipeline_recovers_the_trajectory(moving_object_clip):
    extraction = extract(moving_object_clip.clip, build_backends(ExtractConfig(segmenter="motion",
                                                                               camera_motion="slam")))
    position = np.linalg.norm(extraction.positions - moving_object_clip.start_positions, axis=1)
    rotation = [rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, moving_object_clip.start_rotations)]
    assert np.median(position) <= 0.02 and np.median(rotation) <= 3.0
    assert extraction.row()["backends"]["segmenter"] == "motion"


def test_the_arm_that_came_to_the_object_is_kept_out_of_its_region():
    """The forearm grips the box and moves rigidly with it: by motion alone the two are one region (the arm pulls
    the trajectory 5 cm off). What the start frame shows that its lead-in frame, half a second earlier, did not is
    the arm; kept out, the region is the box and the trajectory within millimetres."""
    toy = make_clip(num_frames=20, size=(240, 320), seed=0, reaching_arm=True)
    box = toy.clip.masks[0]
    backends = build_backends(ExtractConfig(segmenter="motion", camera_motion="slam"))
    for clip, iou, error_mm in [(dataclasses.replace(toy.clip, lead_in=None), (0.0, 0.7), (30.0, np.inf)),
                                (toy.clip, (0.85, 1.0), (0.0, 5.0))]:
        assert iou[0] <= _iou(MotionSegmenter().segment(clip, clip.depth), box) <= iou[1]
        position = np.linalg.norm(extract(clip, backends).positions - toy.start_positions, axis=1)
        assert error_mm[0] <= 1000 * np.median(position) <= error_mm[1]


def test_nothing_moving_is_an_empty_mask():
    still = make_clip(num_frames=6, size=(120, 160), object_translation=(0, 0, 0), object_rotation_deg=0.0, seed=2)
    with pytest.raises(EmptyMaskError):
        extract(still.clip, build_backends(ExtractConfig(segmenter="motion", camera_motion="slam")))


def _stub_clip(hand):
    from tasks.camera.pinhole import Intrinsics
    from tasks.extract.clip import ClipInput

    height, width = 120, 160
    hands = None if hand is None else np.stack([hand, hand])
    return ClipInput(clip_id="stub", object_name="cup", frames=np.full((2, height, width, 3), 128, np.uint8),
                     timestamps=np.array([0.0, 0.1]), intrinsics=Intrinsics(100.0, 100.0, 79.5, 59.5),
                     hand_masks=hands)


def test_motion_segmenter_prefers_the_component_the_hand_holds():
    """A big moving region at the image centre (a flow error on the far wall) loses to the small one touching the
    hand at the hand's depth; a hand-adjacent region far behind the hand loses to it too; hand pixels never count;
    without hand masks the centre rule decides."""
    height, width = 120, 160
    moving = np.zeros((height, width), bool)
    moving[40:80, 60:100] = True  # big, central, far
    moving[90:100, 20:30] = True  # small, right of the hand, at the hand's depth: the held object
    moving[10:20, 10:22] = True  # touches the hand's top, far behind it
    hand = np.zeros((height, width), bool)
    hand[20:100, 5:20] = True
    moving[hand] = True  # the hand moves too
    depth = np.full((2, height, width), 2.0, np.float32)
    depth[:, 20:100, 5:20] = 0.6  # the hand
    depth[:, 90:100, 20:30] = 0.65  # the held object
    segmenter = MotionSegmenter()
    segmenter.evidence = lambda clip, depth: MotionEvidence(moving, moving, np.zeros_like(moving), np.zeros_like(moving))
    mask = segmenter.segment(_stub_clip(hand), depth)
    assert mask[95, 25] and not mask[60, 80] and not mask[15, 15] and not (mask & hand).any()
    assert 80 <= mask.sum() <= 100

    # No hand masks: the centre rule; an arm entering at the image border and the far room lose to a central
    # region at the arm's depth.
    moving = np.zeros((height, width), bool)
    moving[30:110, 0:30] = True  # the arm, at the border
    moving[5:35, 100:150] = True  # the room, far
    moving[50:70, 70:90] = True  # the object
    depth = np.full((2, height, width), 2.0, np.float32)
    depth[:, 30:110, 0:30] = depth[:, 50:70, 70:90] = 0.6
    mask = segmenter.segment(_stub_clip(None), depth)
    assert mask[60, 80] and not mask[60, 10] and not mask[20, 120]


def test_what_touches_the_hand_and_the_edge_of_the_view_is_the_arm():
    """The hand marked reaches in from the image's bottom edge, still short of the object; beside it moves the rest
    of the arm that its mask missed, out to the edge. The object, moving near the centre, touches neither and wins:
    the hand rule does not take the arm just for touching the hand."""
    height, width = 120, 160
    hand = np.zeros((height, width), bool)
    hand[95:120, 70:90] = True
    moving = np.zeros((height, width), bool)
    moving[100:120, 90:100] = True  # the rest of the arm
    moving[40:60, 50:75] = True  # the object
    moving[hand] = True
    depth = np.full((2, height, width), 0.8, np.float32)
    depth[:, 95:120, 70:100] = 0.5
    segmenter = MotionSegmenter(MotionSegmenterParams(complete_object=False))
    segmenter.evidence = lambda clip, depth: MotionEvidence(moving, moving, np.zeros_like(moving), np.zeros_like(moving))
    mask = segmenter.segment(_stub_clip(hand), depth)
    assert mask[50, 60] and not mask[100:].any()


def test_what_reaches_in_from_beyond_the_view_is_not_the_object():
    """An undistorted fisheye view (black outside its circle): the arm reaches in from the circle's edge, nearer
    than the table, moving, and leaves a footprint where it was; the object, 12x12 px at the centre, moves and
    leaves none. The arm and its footprint lose (the footprint is joined to the edge by the arm's own motion), and
    so small an object still counts."""
    height, width = 240, 320
    v, u = np.mgrid[0:height, 0:width]
    in_view = np.hypot(u - 159.5, v - 119.5) < 110
    frames = np.where(in_view[None, ..., None], 128, 0).astype(np.uint8).repeat(2, axis=0).repeat(3, axis=3)
    moving, vacated = np.zeros((height, width), bool), np.zeros((height, width), bool)
    moving[170:240, 150:176] = True  # the arm, out to the circle's edge
    moving &= in_view
    vacated[175:215, 150:176] = True  # where the arm was
    moving[114:126, 154:166] = True  # the object
    depth = np.full((2, height, width), 0.8, np.float32)
    depth[:, 170:240, 150:176] = 0.6
    depth[:, 114:126, 154:166] = 0.78
    depth[:, ~in_view] = 0.0
    clip = dataclasses.replace(_stub_clip(None), frames=frames, intrinsics=Intrinsics(200.0, 200.0, 159.5, 119.5))
    segmenter = MotionSegmenter(MotionSegmenterParams(complete_object=False))
    segmenter.evidence = lambda clip, depth: MotionEvidence(moving, moving, vacated, np.zeros_like(moving))
    mask = segmenter.segment(clip, depth)
    assert mask[120, 160] and not mask[170:].any()
    assert 100 <= mask.sum() <= 144


def test_the_compared_frames_keep_their_flow_while_the_head_turns():
    """The head turns 20 degrees over the window, so the image slides by a third of its width: frame k is seen
    from the start camera's view first (the homography of the image's motion), and every compared frame keeps
    reliable flow on most of the start frame's pixels; the object is found."""
    toy = make_clip(num_frames=20, size=(240, 320), seed=0, head_turn_deg=20.0)
    clip = toy.clip
    evidence = MotionSegmenter().evidence(clip, clip.depth)
    known = (np.isfinite(clip.depth[0]) & (clip.depth[0] > 0)).sum()
    assert [k for k, _ in evidence.pairs] == [5, 10, 14, 19]
    assert all(pair.reliable.sum() >= 0.4 * known for _, pair in evidence.pairs)
    assert _iou(MotionSegmenter().segment(clip, clip.depth), clip.masks[0]) > 0.85


def test_a_lifted_object_leaves_a_vacated_footprint():
    """Static camera, same texture in both frames (no flow): where frame k sees the table 10 cm behind the start
    frame's object surface, the start pixels are vacated; nothing moves; a 2 mm depth change is not a footprint."""
    height, width = 90, 120
    gray = (255 * smooth_texture(np.random.default_rng(0), 128)[:height, :width, 0]).astype(np.uint8)
    depth0 = np.full((height, width), 1.0, np.float32)
    depth0[30:50, 40:70] = 0.9  # the object on the table
    depth0[60:70, 10:30] = 0.998  # a sheet of paper, slid away: too thin to count
    depth_k = np.full((height, width), 1.0, np.float32)
    evidence = independent_motion(gray, gray, depth0, depth_k, Intrinsics(100.0, 100.0, 59.5, 44.5),
                                  MotionSegmenterParams())
    expected = np.zeros((height, width), bool)
    expected[30:50, 40:70] = True
    assert (evidence.vacated == expected).all()
    assert not evidence.moving.any() and evidence.reliable.mean() > 0.9


def test_the_footprint_decides_which_moving_region_is_the_object():
    """Hand-adjacent moving regions: a flow halo around the arm 10x the footprint it touches gives way to the
    footprint; a moving region about the footprint's size is joined with it; a footprint alone is the mask."""
    height, width = 120, 160
    hand = np.zeros((height, width), bool)
    hand[20:100, 5:20] = True
    depth = np.full((2, height, width), 0.6, np.float32)
    segmenter = MotionSegmenter()

    def segment(moving, vacated):
        segmenter.evidence = lambda clip, depth: MotionEvidence(moving, moving, vacated, np.zeros_like(moving))
        return segmenter.segment(_stub_clip(hand), depth)

    halo, footprint = np.zeros((height, width), bool), np.zeros((height, width), bool)
    halo[20:100, 20:60] = True  # 3200 px beside the hand
    footprint[50:60, 25:35] = True  # 100 px inside it
    # (the speckle opening rounds the rectangles' corners off)
    mask = segment(halo, footprint)
    assert not (mask & ~footprint).any() and _iou(mask, footprint) > 0.95
    held = np.zeros((height, width), bool)
    held[45:62, 20:36] = True  # 272 px: the object, flow covering it whole
    mask = segment(held, footprint)
    assert not (mask & ~held).any() and _iou(mask, held) > 0.95
    elsewhere = np.zeros((height, width), bool)
    elsewhere[10:20, 100:115] = True
    mask = segment(np.zeros_like(halo), elsewhere)
    assert not (mask & ~elsewhere).any() and _iou(mask, elsewhere) > 0.95


def _footprints_only(pairs, vacated):
    """The segmenter's choice (without completion) over footprints alone, per compared frame (vacated, static)."""
    empty = np.zeros_like(vacated)
    segmenter = MotionSegmenter(MotionSegmenterParams(complete_object=False))
    segmenter.evidence = lambda clip, depth: MotionEvidence(
        empty, empty, vacated, empty, pairs=tuple((k, MotionEvidence(empty, empty, v, s)) for k, (v, s) in pairs))
    return segmenter.segment(_stub_clip(None), np.full((2, 120, 160), 0.6, np.float32))


def test_of_footprints_no_moving_region_touches_the_central_one_wins():
    """Nothing moving: of two footprints about as big, the one nearer the image centre (the egocentric framing, as
    the centre rule weighs moving regions), not the few pixels bigger one at the bottom (where the arm was)."""
    central, low = np.zeros((120, 160), bool), np.zeros((120, 160), bool)
    central[50:60, 70:80] = True  # 100 px at the centre
    low[100:110, 20:31] = True  # 110 px near the bottom-left corner
    mask = _footprints_only([(5, (central | low, np.zeros_like(low)))] * 2, central | low)
    assert not (mask & ~central).any() and _iou(mask, central) > 0.95  # (the opening rounds the corners off)


def test_a_footprint_vacated_only_once_its_object_was_taken_beats_the_reaching_hand():
    """The window opens while the hand reaches for the object: the hand's footprint (big, central) is vacated in
    every compared frame; the object's, out of the hand's reach, rests in the first ones and is vacated in the
    later: it is the object. A footprint that rests first within the completion's reach of the region found is the
    rest of that object, which keeps its region."""
    hand, taken = np.zeros((120, 160), bool), np.zeros((120, 160), bool)
    hand[55:85, 65:105] = True  # 1200 px
    taken[10:20, 10:22] = True  # 120 px, top left
    pairs = [(4, (hand, taken)), (8, (hand, taken)), (12, (hand | taken, np.zeros_like(hand))),
             (16, (hand | taken, np.zeros_like(hand)))]
    mask = _footprints_only(pairs, hand | taken)
    assert not (mask & ~taken).any() and _iou(mask, taken) > 0.95
    near = np.zeros_like(taken)
    near[45:52, 80:90] = True  # 70 px, 3 px above the hand's footprint: the completion reaches it from there
    pairs = [(k, (hand | (taken & (k > 8)), taken | near if k <= 8 else np.zeros_like(hand))) for k in (4, 8, 12, 16)]
    pairs = [(k, (v | (near & (k > 8)), s)) for k, (v, s) in pairs]
    mask = _footprints_only(pairs, hand | taken | near)
    assert not (mask & ~hand).any() and _iou(mask, hand) > 0.95


def test_start_mask_segmenters_bridge_a_full_occlusion_with_predicted_masks():
    """The plate hides the box completely over frames 5-7: every point tracked from the motion segmenter's start
    mask is lost. Masks predicted from the fitted motion (the moved start surface where the depth agrees) let the
    chain re-seed after the gap; the original's half-the-points rule drops the clip instead."""
    toy = make_clip(num_frames=14, size=(180, 240), seed=0, occluded_frames=(5, 7))
    config = ExtractConfig(segmenter="motion", camera_motion="slam")
    extraction = extract(toy.clip, build_backends(config))
    # re-seeded after the gap: a fresh grid on the predicted mask (4 px apart, 40-60 points on this box) is fitted
    assert (extraction.tracked_points[5:8] == 0).all() and (extraction.tracked_points[8:] >= 40).all()
    position = np.linalg.norm(extraction.positions - toy.start_positions, axis=1)
    rotation = [rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, toy.start_rotations)]
    assert position.max() <= 0.005 and np.max(rotation) <= 5.0, (np.round(position * 1000, 1), np.round(rotation, 1))
    original = dataclasses.replace(config, pipeline=PipelineParams(chain_start_mask=False))
    with pytest.raises(TooFewTrackedPointsError, match="frame [5-8] keeps 0 of"):  # lost during the occlusion
        extract(toy.clip, build_backends(original))


class _BlindTracker:
    """A tracker that loses every point on the given frames of the clip (a blur, a glare): where nothing links a
    frame to the last fitted one, only the object's surface can."""

    name = "blind"

    def __init__(self, tracker, clip, blind_frames: range):
        self.tracker, self.blind = tracker, [clip.frames[k] for k in blind_frames]

    def track(self, frames, uv):
        tracks = self.tracker.track(frames, uv)
        for k, frame in enumerate(frames):
            if any(frame is blind or np.array_equal(frame, blind) for blind in self.blind):
                tracks.visible[k] = False
        return tracks


def test_the_mask_free_chain_bridges_untracked_frames_by_the_object_surface():
    """Tracking is lost on 8 frames in a row, longer than `max_gap_frames`, while the box moves on in plain sight:
    the motion segmenter's predicted masks are bridged by the surface the object shows where it would be (held
    still or moving on as it did): the trajectory stays within 2 cm there, and within millimetres elsewhere;
    without that bridge the clip fails."""
    toy = make_clip(num_frames=20, size=(240, 320), seed=0)
    config = ExtractConfig(segmenter="motion", camera_motion="slam")
    backends = build_backends(config)
    blind = dataclasses.replace(backends, tracker=_BlindTracker(backends.tracker, toy.clip, range(6, 14)))
    extraction = extract(toy.clip, blind)
    position = np.linalg.norm(extraction.positions - toy.start_positions, axis=1)
    rotation = [rotation_angle_deg(e.T @ g) for e, g in zip(extraction.rotations, toy.start_rotations)]
    assert np.median(position) <= 0.003 and position.max() <= 0.02 and np.max(rotation) <= 5.0, \
        (np.round(position * 1000, 1), np.round(rotation, 1))
    no_bridge = build_backends(dataclasses.replace(config, surface_bridge=SurfaceBridgeParams(enabled=False)))
    with pytest.raises(TooFewTrackedPointsError, match="frames 6-"):
        extract(toy.clip, dataclasses.replace(no_bridge, tracker=_BlindTracker(no_bridge.tracker, toy.clip,
                                                                               range(6, 14))))


def test_pairs_without_reliable_flow_give_no_evidence():
    """Frames that share nothing with the start frame (here noise: a whip pan, a washed-out view) leave too little
    flow passing the forward-backward check to fit the camera; such pairs are skipped, not read as motion."""
    from tasks.extract.clip import ClipInput

    height, width = 90, 120
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 255, size=(3, height, width, 3), dtype=np.uint8)
    frames[0] = (255 * smooth_texture(rng, 128)[:height, :width]).astype(np.uint8)
    depth = np.full((3, height, width), 1.0, np.float32)
    depth[1:, 30:50, 40:70] = 1.2  # would read as a footprint if the pair counted
    clip = ClipInput(clip_id="noise", object_name="cup", frames=frames, timestamps=np.array([0.0, 0.1, 0.2]),
                     intrinsics=Intrinsics(100.0, 100.0, 59.5, 44.5), depth=depth)
    # 6% and 16% of the noise pixels pass the check by chance; real footage: under 3% on a bad pair, 25-90% else
    guarded = MotionSegmenter(MotionSegmenterParams(min_reliable_fraction=0.2)).evidence(clip, depth)
    assert not guarded.moving.any() and not guarded.vacated.any()
    unguarded = MotionSegmenter(MotionSegmenterParams(min_reliable_fraction=0.0)).evidence(clip, depth)
    assert unguarded.moving.any() and unguarded.vacated.any()


def test_completion_grows_a_partial_region_to_the_whole_object_and_drops_static_pixels(moving_object_clip):
    """A region covering a quarter of the box plus a patch of the static table beside it (a flow halo) grows over
    most of the box, which the box's own rigid motion explains, and loses the table, which is static. The pairs
    are early ones: by the later frames the box has turned 35 degrees and its faces are hidden or re-lit."""
    clip = moving_object_clip.clip
    truth = clip.masks[0]
    ys, xs = np.nonzero(truth)
    quarter = truth & (ys.min() + (ys.max() - ys.min()) // 2 >= np.arange(truth.shape[0])[:, None]) \
        & (xs.min() + (xs.max() - xs.min()) // 2 >= np.arange(truth.shape[1])[None, :])
    halo = np.zeros_like(truth)
    halo[max(0, ys.min() - 12):ys.min(), xs.min():xs.min() + 20] = True
    halo &= ~truth
    region = quarter | halo
    segmenter = MotionSegmenter(MotionSegmenterParams(pair_fractions=(0.15, 0.3, 0.45), completion_rounds=1))
    evidence = segmenter.evidence(clip, clip.depth)
    assert (evidence.static & halo).sum() > 0.8 * halo.sum()  # the camera's motion explains the table
    completed = segmenter.completed(region, evidence, clip, clip.depth, None)
    assert _iou(region, truth) < 0.3
    assert _iou(completed, truth) > 0.7 and (completed & truth).sum() > 0.97 * completed.sum()
    assert (completed & halo).sum() < 0.1 * halo.sum()


def _slid_flat_plank():
    """A flat grey plank (no texture at all, 45 x 15 cm at 0.75 m) slid 19 cm across a textured table, seen by a
    still camera; the evidence of the one compared frame is exact (flow, camera motion). (clip, depth, evidence,
    the plank's start pixels)."""
    from tasks.extract.rotate import RobustFit

    height, width, slide = 160, 200, 50
    table = (60 + 120 * smooth_texture(np.random.default_rng(5), 256)[:height, :width, 0]).astype(np.uint8)
    plank = np.zeros((height, width), bool)
    plank[30:70, 20:140] = True
    moved = np.roll(plank, slide, axis=0)
    frames = np.stack([np.where(m, 200, table) for m in (plank, moved)])[..., None].repeat(3, axis=3)
    depth = np.stack([np.where(m, 0.75, 0.8) for m in (plank, moved)]).astype(np.float32)
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    target = np.stack([u, np.where(plank, v + slide, v)], axis=2)
    everywhere, nothing = np.ones((height, width), bool), np.zeros((height, width), bool)
    pair = MotionEvidence(plank, everywhere, plank, ~plank, RobustFit(np.eye(3), np.zeros(3), everywhere.ravel()),
                          target)
    evidence = MotionEvidence(plank, everywhere.astype(float), plank, ~plank & ~moved, pairs=((1, pair),))
    clip = dataclasses.replace(_stub_clip(None), frames=frames, intrinsics=Intrinsics(200.0, 200.0, 99.5, 79.5))
    return clip, depth, evidence, plank


def test_completion_grows_over_a_flat_object_the_camera_sees_it_leave():
    """No patch of the plank has texture to correlate; its pixels are still the object's where the object's motion
    finds them at their depth and grey level and the camera's finds the table they left. The table the plank slid
    onto, which the camera's motion finds covered, and the table beside it stay out."""
    clip, depth, evidence, plank = _slid_flat_plank()
    strip = plank & (np.arange(plank.shape[1]) < 24)[None, :]
    completed = MotionSegmenter(MotionSegmenterParams(completion_rounds=1)).completed(strip, evidence, clip, depth,
                                                                                      None)
    assert completed.sum() > 8 * strip.sum() and (completed & ~plank).sum() == 0


def test_completion_grows_until_the_object_is_covered():
    """One round reaches only as far as a few times the seed's own radius; each round's region seeds the next."""
    clip, depth, evidence, plank = _slid_flat_plank()
    strip = plank & (np.arange(plank.shape[1]) < 24)[None, :]
    segmenter = MotionSegmenter()
    segmenter.evidence = lambda clip, depth: evidence
    segmenter.chosen = lambda *args: strip
    once = MotionSegmenter(MotionSegmenterParams(completion_rounds=1))
    once.evidence, once.chosen = segmenter.evidence, segmenter.chosen
    assert _iou(once.segment(clip, depth), plank) < 0.7
    assert _iou(segmenter.segment(clip, depth), plank) > 0.95


def test_the_tracked_motion_completes_a_region_whose_flow_was_lost():
    """Before tracking, the completion fits the object's motion to the flow of the region's own pixels; where that
    flow is lost (a fast lift), it cannot grow. The motion the object was then tracked by grows it all the same,
    over the flat plank, and not onto the table around it."""
    from tasks.geometry import rigid

    clip, depth, evidence, plank = _slid_flat_plank()
    (k, pair), = evidence.pairs
    lost = dataclasses.replace(evidence, pairs=((k, dataclasses.replace(pair, reliable=np.zeros_like(pair.reliable))),))
    strip = plank & (np.arange(plank.shape[1]) < 24)[None, :]
    segmenter = MotionSegmenter()
    assert (segmenter.completed(strip, lost, clip, depth, None) == strip).all()
    slid = rigid(np.eye(3), np.array([0.0, 50 * 0.75 / clip.intrinsics.fy, 0.0]))  # 50 px at 0.75 m
    grown = segmenter.tracked_completion(strip, clip, depth, [(1, slid, np.eye(4))])
    assert _iou(grown, plank) > 0.95 and (grown & ~plank).sum() == 0
    off = MotionSegmenter(MotionSegmenterParams(tracked_completion_frames=0))
    assert (off.tracked_completion(strip, clip, depth, [(1, slid, np.eye(4))]) == strip).all()


def test_static_components_lose_the_choice():
    """Of two hand-adjacent moving regions, the bigger one whose pixels the camera's motion explains (a halo) loses
    to the smaller one that is not static."""
    height, width = 120, 160
    hand = np.zeros((height, width), bool)
    hand[20:100, 5:20] = True
    moving, static = np.zeros((height, width), bool), np.zeros((height, width), bool)
    moving[20:60, 20:60] = static[20:60, 20:60] = True  # 1600 px halo
    moving[70:85, 20:35] = True  # 225 px object
    segmenter = MotionSegmenter()
    edge = view_edge(np.full((1, height, width, 3), 128, np.uint8))
    mask = segmenter.chosen(MotionEvidence(moving, moving, np.zeros_like(moving), static), hand,
                            np.full((height, width), 0.6, np.float32), edge)
    assert mask[77, 27] and not mask[40, 40]
    mask = segmenter.chosen(MotionEvidence(moving, moving, np.zeros_like(moving), np.zeros_like(moving)), hand,
                            np.full((height, width), 0.6, np.float32), edge)
    assert mask[40, 40] and not mask[77, 27]  # without the static evidence the halo wins by size


def test_a_motion_explains_a_pixel_by_its_patch_not_its_grey_level():
    """At the right depth, the same surface re-lit (grey x 0.8 + 10) is explained; another spot of the same table
    texture (a slide or a put-down maps the table onto itself) is not, though single grey levels often agree;
    a flat patch is never explained."""
    from tasks.extract.segment import _Seen, patch_explains

    texture = (100 + 80 * smooth_texture(np.random.default_rng(3), 128)[:60, :80, 0]).astype(np.float32)  # cork
    elsewhere = np.roll(texture, (17, 23), axis=(0, 1))
    depth = np.full(texture.size, 0.8)

    def explained(grey0, grey_seen):
        seen = _Seen(z=depth, uv=np.zeros((texture.size, 2)), depth=depth, grey=grey_seen.ravel())
        return patch_explains(seen, grey0, MotionSegmenterParams())[4:-4, 4:-4]

    assert explained(texture, 0.8 * texture + 10).mean() > 0.85  # the rest: patches flatter than min_texture_grey
    assert (np.abs(elsewhere - texture) < 20).mean() > 0.5  # a grey-level test would often pass
    assert explained(texture, elsewhere).mean() < 0.2
    assert not explained(np.full_like(texture, 128), np.full_like(texture, 128)).any()


def test_completion_leaves_a_region_without_depth_as_it_is(moving_object_clip):
    clip = moving_object_clip.clip
    depth = clip.depth.copy()
    depth[0][clip.masks[0]] = np.nan
    segmenter = MotionSegmenter()
    region = segmenter.completed(clip.masks[0], segmenter.evidence(clip, depth), clip, depth, None)
    assert (region == clip.masks[0]).all()
