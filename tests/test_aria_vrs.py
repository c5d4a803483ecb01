"""Aria VRS input on the real recording (../shared/fixtures/aria/recording.vrs: 8 RGB frames, 1408x1408, 20 fps,
factory calibration): frame count, per-frame device timestamps, upright frames equal to projectaria-tools' own
read, the factory calibration, window reads that decode only their frames, and a Nymeria root whose RGB is that
VRS only, ingested end to end. No VRS writer exists here (pyvrs is not installed and projectaria-tools only
reads), so the Nymeria root is built around the real recording."""
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from egolake.errors import InputError
from tasks.adapters import aria, list_candidates, vrs
from tasks.camera import fisheye624

# real files, in every checkout and in CI: a missing fixture is a failure, never a skip
RECORDING = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "aria" / "recording.vrs"


@pytest.fixture(scope="module")
def theirs():
    """projectaria-tools' own reading of the recording: (provider, rgb stream id)."""
    from projectaria_tools.core import data_provider
    from projectaria_tools.core.stream_id import StreamId

    provider = data_provider.create_vrs_data_provider(str(RECORDING))
    return provider, StreamId("214-1")


def test_frame_count_and_device_timestamps(theirs):
    provider, stream = theirs
    times = vrs.device_times_ns(RECORDING)
    assert len(times) == provider.get_num_data(stream) == 8
    captured = [provider.get_image_data_by_index(stream, i)[1].capture_timestamp_ns for i in range(8)]
    assert times.tolist() == captured
    assert np.diff(times) == pytest.approx([50_000_000] * 7, abs=100_000), "20 fps with sub-ms jitter"
    info = vrs.probe(RECORDING)
    assert (info.stream.width, info.stream.height, info.stream.fps) == (1408, 1408, 20.0)
    assert info.first_device_ns == captured[0]
    assert info.stream.duration == pytest.approx((captured[-1] - captured[0]) / 1e9 + 0.05)


def test_frames_are_projectaria_tools_frames_turned_clockwise(theirs):
    provider, stream = theirs
    with vrs.VrsWindows(RECORDING, 20.0) as windows:
        frames, indices, times = windows.window(0.0, 1.0)
    assert indices.tolist() == list(range(8)) and frames.shape == (8, 1408, 1408, 3) and frames.dtype == np.uint8
    for i in (0, 7):
        sensor = provider.get_image_data_by_index(stream, i)[0].to_numpy_array()
        np.testing.assert_array_equal(frames[i], np.rot90(sensor, k=-1))
        # a sensor pixel (u, v) is the upright pixel (W - 1 - v, u)
        np.testing.assert_array_equal(frames[i][100, 1407 - 300], sensor[300, 100])
    device = vrs.device_times_ns(RECORDING)
    np.testing.assert_allclose(times, (device - device[0]) / 1e9)


def test_a_window_decodes_only_its_own_frames():
    with vrs.VrsWindows(RECORDING, 20.0) as windows:
        decoded = []
        real = windows.frame
        windows.frame = lambda index: decoded.append(int(index)) or real(index)
        frames, indices, times = windows.window(0.1, 0.25, stride=2, record="clip x")
        assert indices.tolist() == [2, 4] and decoded == [2, 4] and len(frames) == 2
        with pytest.raises(InputError, match=r"recording.vrs, record clip y: no frames in \[2.000, 3.000\] s"):
            windows.window(2.0, 3.0, record="clip y")


def test_factory_calibration_equals_projectaria_tools_rotated(theirs):
    from projectaria_tools.core import calibration

    provider, _ = theirs
    native = provider.get_device_calibration().get_camera_calib("camera-rgb")
    assert list(native.get_image_size()) == [1408, 1408]
    factory = vrs.probe(RECORDING).calibration
    assert factory.size == 1408 and factory.params == tuple(native.get_projection_params())
    np.testing.assert_array_equal(factory.t_device_camera, native.get_transform_device_camera().to_matrix())
    camera = aria.upright_camera(factory, 1408, 1408, RECORDING)
    rotated = calibration.rotate_camera_calib_cw90deg(native)
    np.testing.assert_allclose(camera.params, rotated.get_projection_params(), atol=1e-9)
    assert camera.params[:3] == pytest.approx((607.013, 1407 - 703.048, 718.518), abs=1e-3)
    # the upright camera projects like projectaria-tools' rotated one
    rays = np.array([[0.1, -0.2, 1.0], [-0.4, 0.3, 1.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(fisheye624.project(rays, camera.params),
                               [rotated.project_no_checks(r) for r in rays], atol=1e-6)


def test_an_unreadable_recording_is_named():
    with pytest.raises(InputError, match="not a readable VRS recording"):
        vrs.probe(Path(__file__))


def nymeria_vrs_root(tmp_path: Path) -> tuple[Path, str]:
    """A Nymeria sequence whose head RGB is the real recording only (no MP4 export, no MPS outputs)."""
    root = tmp_path / "nymeria"
    seq = root / "20230607_s0_real_aria_act0_vrs001"
    (seq / "recording_head" / "data").mkdir(parents=True)
    shutil.copyfile(RECORDING, seq / "recording_head" / "data" / "data.vrs")  # a symlink out of the root is refused
    (seq / "metadata.json").write_text(json.dumps({"sensor": {"rgb_camera_fps": 20}}))
    (seq / "narration").mkdir()
    first = vrs.device_times_ns(RECORDING)[0] / 1e9
    pd.DataFrame({"start_time": [first, first + 0.1], "end_time": [first + 0.35, first + 0.39],
                  "Describe my atomic actions": ["I pick up the cup from the table.", "I put down the cup."]}
                 ).to_csv(seq / "narration" / "atomic_action.csv", index=False)
    return root, seq.name


def test_a_nymeria_root_with_vrs_only_is_listed_from_the_recording(tmp_path):
    root, name = nymeria_vrs_root(tmp_path)
    found = list_candidates("nymeria", root)
    assert found.rejects == []
    video = found.videos[name]
    assert video.path.name == "data.vrs" and (video.width, video.height, video.fps) == (1408, 1408, 20.0)
    assert video.slam_trajectory is None, "no MPS outputs: camera motion 'auto' registers point clouds"
    assert video.device_offset_ns == vrs.device_times_ns(RECORDING)[0]
    assert video.camera.params == aria.upright_camera(vrs.probe(RECORDING).calibration, 1408, 1408, RECORDING).params
    bounds = [v for c in found.clips for v in (c["t_start"], c["t_end"])]
    assert bounds == pytest.approx([0.0, 0.35, 0.1, 0.39], abs=1e-6), "device-clock times on the recording's clock"
    (reject,) = list_candidates("nymeria", root, {"aria_input": "mp4"}).rejects
    assert reject.file.endswith("recording_head/data/data.mp4") and reject.record == name
    assert reject.message == "video file not found (--aria-input mp4; --aria-input vrs reads data.vrs)"


def test_a_nymeria_root_with_vrs_only_ingests_end_to_end(tmp_path, lake):
    from tasks.extract.backends import ExtractConfig
    from tasks.ingest.stage import plan_dataset
    from tasks.ingest.unit import IngestConfig, extract_unit

    root, name = nymeria_vrs_root(tmp_path)
    run = lake.start_run("ingest", {"sources": {"nymeria": str(root)}})
    plan = plan_dataset(lake, "nymeria", root, 1, run_id=run)
    (unit,) = plan.units
    # the defaults' oracle masks and sensor depth exist in the synthetic corpus only: each clip says what to use
    done = extract_unit(lake, unit, plan.clips, plan.videos, IngestConfig(extract=ExtractConfig(camera_motion="auto")),
                        run_id=run)
    assert done["clips"] == 2
    clips = lake.read_table("clips").to_pylist()
    assert {c["video_uri"] for c in clips} == {str(root / name / "recording_head" / "data" / "data.vrs")}
    assert all(c["intrinsics"]["model"] == "fisheye624" and c["width"] == 1408 for c in clips)
    trajectories = lake.read_table("trajectories").to_pylist()
    assert len(trajectories) == 2 and {t["status"] for t in trajectories} == {"failed"}
    assert all("depth backend 'sensor' needs a depth stream; choose depth='depth-anything'" in t["error"]
               for t in trajectories)


def test_source_options_reach_the_adapters_and_the_rerun_of_a_failed_unit(tmp_path, lake):
    from tasks.extract.backends import ExtractConfig
    from tasks.ingest.plan import failed_units
    from tasks.ingest.stage import plan_dataset, replan_failed, rerun_items
    from tasks.ingest.unit import IngestConfig, extract_unit

    root, name = nymeria_vrs_root(tmp_path)
    assert plan_dataset(lake, "nymeria", root, 1, run_id="r0", options={"aria_input": "mp4"}).videos == {}
    options = {"aria_input": "vrs"}
    run = lake.start_run("ingest", {"sources": {"nymeria": str(root)}, "source_options": options})
    plan = plan_dataset(lake, "nymeria", root, 1, run_id=run, options=options)
    recording = plan.videos[name].path
    good = recording.read_bytes()
    recording.write_bytes(good[:4096])  # damaged after listing: the unit fails on opening it
    config = IngestConfig(extract=ExtractConfig(camera_motion="auto"))
    with pytest.raises(InputError, match="not a readable VRS recording"):
        extract_unit(lake, plan.units[0], plan.clips, plan.videos, config, run_id=run)
    lake.finish_run(run, "failed", 1, 1, 0)
    (item,) = rerun_items(lake)
    assert item.options == options, "the rerun reads the source as the failed run did"
    recording.write_bytes(good)
    rerun = lake.start_run("rerun-failed", {})
    (again,) = replan_failed(lake, [item], rerun).values()
    assert again.videos[name].path == recording
    assert extract_unit(lake, again.units[0], again.clips, again.videos, config, run_id=rerun)["clips"] == 2
    assert failed_units(lake) == []


def test_an_mp4_export_without_mps_takes_the_factory_calibration_of_the_vrs_beside_it(tmp_path):
    import av

    root, name = nymeria_vrs_root(tmp_path)
    data = root / name / "recording_head" / "data"
    with vrs.VrsWindows(RECORDING, 20.0) as windows:  # a vrs_to_mp4-like export, downscaled to 352 px
        frames, _, _ = windows.window(0.0, 1.0)
    with av.open(str(data / "data.mp4"), "w") as out:
        stream = out.add_stream("mpeg4", rate=20)
        stream.width = stream.height = 352
        stream.pix_fmt = "yuv420p"
        for frame in frames:
            small = np.ascontiguousarray(frame[2::4, 2::4])
            out.mux(stream.encode(av.VideoFrame.from_ndarray(small, format="rgb24")))
        out.mux(stream.encode(None))
    device = vrs.device_times_ns(RECORDING)
    mp4_ns = np.arange(8) * 50_000_000
    pd.DataFrame({"mp4_time_ns": mp4_ns, "relative_vrs_device_time_ns": mp4_ns, "vrs_device_time_ns": mp4_ns + device[0]}
                 ).to_csv(data / "data_mp4_to_vrs_time_ns.csv", index=False)
    found = list_candidates("nymeria", root)
    video = found.videos[name]
    assert video.path.name == "data.mp4" and (video.width, video.fps) == (352, 20.0), "auto: the MP4 first"
    assert video.extras["calibration"] == {"source": f"{data / 'data.vrs'} (factory)", "size": 1408}
    factory = vrs.probe(RECORDING).calibration
    np.testing.assert_allclose(video.camera.params, aria.upright_camera(factory, 352, 352, RECORDING).params)
    assert video.camera.params[0] == pytest.approx(607.013 / 4, abs=1e-3)
