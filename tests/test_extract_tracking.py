import cv2
import numpy as np

from tasks.extract.track import KLTTracker, grid_points
from toy_scene import smooth_texture


def _translated_frames(shift_per_frame, num_frames=6, size=(120, 160)):
    texture = (smooth_texture(np.random.default_rng(0), 256) * 255).astype(np.uint8)
    frames = []
    for i in range(num_frames):
        dx, dy = np.asarray(shift_per_frame) * i
        warp = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
        frames.append(cv2.warpAffine(texture, warp, (256, 256), flags=cv2.INTER_CUBIC)[40:40 + size[0], 40:40 + size[1]])
    return np.stack(frames)


def test_grid_points_stay_inside_the_region_and_respect_the_budget():
    region = np.zeros((100, 100), dtype=bool)
    region[20:60, 30:90] = True
    points = grid_points(region, max_points=200)
    assert 100 <= len(points) <= 200
    assert region[points[:, 1].astype(int), points[:, 0].astype(int)].all()
    assert np.allclose(points.mean(axis=0), [59.5, 39.5], atol=2.0)
    assert len(grid_points(np.zeros((10, 10), dtype=bool), 50)) == 0


def test_grid_points_keep_their_spacing_unless_the_region_is_too_small_for_the_minimum():
    region = np.zeros((100, 100), dtype=bool)
    region[20:60, 30:90] = True  # 2,400 pixels: 800 points would be 1.7 px apart
    spaced = grid_points(region, max_points=800, min_step=7)
    assert np.diff(np.unique(spaced[:, 0])).min() == 7 and 40 <= len(spaced) <= 60  # about 2,400 / 7^2
    small = np.zeros((100, 100), dtype=bool)
    small[40:55, 40:55] = True  # 225 pixels: a 7 px grid would leave 4 points
    dense = grid_points(small, max_points=800, min_step=7, min_points=40)
    assert len(dense) >= 40 and np.diff(np.unique(dense[:, 0])).min() == 2


def test_klt_tracks_a_known_translation_within_half_a_pixel():
    shift = np.array([2.3, -1.6])
    frames = _translated_frames(shift)
    interior = np.zeros(frames.shape[1:3], dtype=bool)
    interior[25:-25, 25:-25] = True
    points = grid_points(interior, 150)
    tracks = KLTTracker().track(frames, points)
    assert tracks.visible.mean() > 0.9
    for t in range(1, len(frames)):
        alive = tracks.visible[t]
        error = np.linalg.norm(tracks.uv[t, alive] - (points[alive] + shift * t), axis=1)
        assert np.median(error) < 0.5, (t, np.median(error))
        assert np.percentile(error, 90) < 0.5


def test_klt_drops_points_that_cannot_be_followed():
    frames = _translated_frames([2.0, 0.0], num_frames=3)
    frames[2] = np.random.default_rng(1).integers(0, 255, size=frames[2].shape, dtype=np.uint8)
    points = grid_points(np.pad(np.ones((60, 100), bool), ((30, 30), (30, 30))), 100)
    tracks = KLTTracker().track(frames, points)
    assert tracks.visible[1].mean() > 0.9
    assert tracks.visible[2].mean() < 0.3


def test_klt_steps_inside_the_points_neighbourhood_as_over_the_whole_frame():
    """Each step builds its pyramids over the crop its points can reach, its corner on the coarsest level's grid:
    the tracks are those of the whole frame to a few thousandths of a pixel, at a fraction of the pixels."""
    frames = _translated_frames([3.1, 1.7], num_frames=4, size=(200, 210))
    region = np.zeros(frames.shape[1:3], dtype=bool)
    region[85:105, 90:110] = True
    points = grid_points(region, 60)
    tracker = KLTTracker()
    rows, columns, offset = tracker._neighbourhood(points, *frames.shape[1:3])
    cell = 2 ** tracker.params.pyramid_levels
    assert offset[0] % cell == 0 and offset[1] % cell == 0 and (rows.stop - rows.start) < frames.shape[1]
    assert offset[0] <= points[:, 0].min() - tracker.params.window_px * cell
    whole = type("WholeFrame", (KLTTracker,), {"_neighbourhood": lambda self, p, h, w: (
        slice(0, h), slice(0, w), np.zeros(2, dtype=int))})()
    cropped, full = tracker.track(frames, points), whole.track(frames, points)
    both = cropped.visible & full.visible
    assert both[1:].mean() > 0.9 and np.abs(cropped.uv - full.uv)[both].max() < 0.01
