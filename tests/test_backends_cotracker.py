"""`cotracker` plumbing with a tiny TorchScript module of CoTracker's interface that applies a known translation:
loading from a local path, video/query conversion, the model-resolution rescale, visibility handling."""
import dataclasses
import os
import textwrap
import warnings

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tasks.errors import BackendError  # noqa: E402
from tasks.extract import ExtractConfig, build_backends  # noqa: E402
from tasks.extract.cotracker import CoTrackerParams  # noqa: E402

SHIFT = (2.0, -1.0)  # pixels per frame at the model's resolution
OCCLUDED_X = 20.0  # points queried left of this are reported occluded (probability 0.2) on frame 2 only


@pytest.fixture(scope="module")
def scripted(tmp_path_factory):
    import torch

    class Translate(torch.nn.Module):
        def __init__(self, dx: float, dy: float, occluded_x: float):
            super().__init__()
            self.register_buffer("shift", torch.tensor([dx, dy]))
            self.occluded_x = occluded_x

        def forward(self, video: torch.Tensor, queries: torch.Tensor):
            if video.dim() != 5 or video.shape[0] != 1 or video.shape[2] != 3:
                raise RuntimeError("video must be (1, T, 3, H, W)")
            if queries.dim() != 3 or queries.shape[2] != 3:
                raise RuntimeError("queries must be (1, N, 3) [t, x, y]")
            steps = torch.arange(video.shape[1], dtype=torch.float32).view(1, -1, 1, 1)
            tracks = queries[:, None, :, 1:] + steps * self.shift.view(1, 1, 1, 2)
            hidden = (queries[:, None, :, 1] < self.occluded_x).to(torch.float32) * (steps[..., 0] == 2).to(
                torch.float32)
            return tracks, 0.9 - 0.7 * hidden  # visibility probability

    folder = tmp_path_factory.mktemp("cotracker-tiny")
    good = folder / "translate.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch 2.10 deprecates torch.jit
        torch.jit.save(torch.jit.script(Translate(*SHIFT, OCCLUDED_X)), str(good))
    exported = folder / "translate.pt2"
    frames, points = torch.export.Dim("T", min=2, max=4096), torch.export.Dim("N", min=1, max=100_000)
    program = torch.export.export(Translate(*SHIFT, OCCLUDED_X), (torch.zeros(1, 6, 3, 60, 80), torch.zeros(1, 4, 3)),
                                  dynamic_shapes=({1: frames, 3: torch.export.Dim("H"), 4: torch.export.Dim("W")},
                                                  {1: points}))
    torch.export.save(program, str(exported))

    class WrongShape(torch.nn.Module):
        def forward(self, video: torch.Tensor, queries: torch.Tensor):
            return queries[:, None, :, 1:], torch.ones(1, 1, 1)

    bad = folder / "wrong-shape.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(torch.jit.script(WrongShape()), str(bad))
    return good, bad, exported


def _tracker(weights, **overrides):
    config = dataclasses.replace(ExtractConfig(tracker="cotracker"),
                                 cotracker=CoTrackerParams(weights=str(weights), **overrides))
    return build_backends(config).tracker


def _frames(num_frames=6, size=(60, 80)):
    return np.random.default_rng(0).integers(0, 256, (num_frames, *size, 3), dtype=np.uint8)


POINTS = np.array([[10.0, 30.0], [40.0, 30.0], [75.0, 20.0], [50.0, 50.0]])


def test_cotracker_follows_a_known_translation_and_loses_points_for_good(scripted):
    tracker = _tracker(scripted[0])
    assert tracker.name == "cotracker"
    tracks = tracker.track(_frames(), POINTS)
    steps = np.arange(6)[:, None, None]
    assert tracks.uv.shape == (6, 4, 2) and tracks.visible.shape == (6, 4)
    assert np.allclose(tracks.uv, POINTS[None] + steps * np.array(SHIFT), atol=1e-4)
    # point 0 is occluded on frame 2 and stays lost (sticky); point 2 leaves the image (x > 79) at frame 3
    assert tracks.visible[:, 0].tolist() == [True, True, False, False, False, False]
    assert tracks.visible[:, 2].tolist() == [True, True, True, False, False, False]
    assert tracks.visible[:, [1, 3]].all()


def test_cotracker_loads_a_torch_export_archive(scripted):
    tracks = _tracker(scripted[2]).track(_frames(num_frames=7, size=(50, 90)), POINTS[:3])
    steps = np.arange(7)[:, None, None]
    assert np.allclose(tracks.uv, POINTS[None, :3] + steps * np.array(SHIFT), atol=1e-4)
    assert tracks.visible[:, 0].tolist() == [True, True] + [False] * 5


def test_cotracker_can_keep_reappearing_points(scripted):
    tracks = _tracker(scripted[0], sticky_loss=False).track(_frames(), POINTS)
    assert tracks.visible[:, 0].tolist() == [True, True, False, True, True, True]


def test_cotracker_rescales_to_the_model_resolution_and_back(scripted):
    # The model runs at twice the size: its 2 px/frame shift is 1 px/frame in the frames (pixel centres kept).
    tracks = _tracker(scripted[0], input_size=(120, 160)).track(_frames(), POINTS)
    steps = np.arange(6)[:, None, None]
    assert np.allclose(tracks.uv, POINTS[None] + steps * np.array(SHIFT) / 2, atol=1e-4)
    # point 0 is queried at model x = 2 * 10 + 0.5 = 20.5, right of the occlusion line: it stays visible
    assert tracks.visible[:, 0].all()


def test_cotracker_with_no_points_runs_no_model(scripted):
    tracks = _tracker(scripted[0]).track(_frames(), np.zeros((0, 2)))
    assert tracks.uv.shape == (6, 0, 2) and tracks.visible.shape == (6, 0)


def test_cotracker_entrypoint_loader(scripted, tmp_path, monkeypatch):
    (tmp_path / "my_cotracker_loader.py").write_text(textwrap.dedent("""
        import torch

        def load(checkpoint):
            return torch.jit.load(checkpoint)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    tracks = _tracker(scripted[0], entrypoint="my_cotracker_loader:load").track(_frames(), POINTS)
    assert np.allclose(tracks.uv[1], POINTS + np.array(SHIFT), atol=1e-4)


def test_cotracker_load_and_interface_errors(scripted, tmp_path):
    with pytest.raises(BackendError, match="needs cotracker.weights"):
        build_backends(ExtractConfig(tracker="cotracker"))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torchscript archive")
    with pytest.raises(BackendError, match="cannot load"):
        _tracker(junk)
    with pytest.raises(BackendError, match="cannot load"):
        _tracker(tmp_path / "missing.pt")
    with pytest.raises(BackendError, match="expected"):
        _tracker(scripted[1]).track(_frames(), POINTS)
