import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest  # noqa: E402


@pytest.fixture
def lake(tmp_path):
    from egolake.lake import Lake

    return Lake(tmp_path / "lake")


@pytest.fixture(scope="session")
def small_corpus(tmp_path_factory):
    """All four layouts, two actions each, small frames; readable failures on, file-level failures off
    (those have their own tests). Generated once per test session."""
    from tasks.synth import FailureRates, generate_all

    out = tmp_path_factory.mktemp("corpus")
    rates = FailureRates(static_object_narration=0.0, abrupt_camera_motion=0.0, textureless_view=0.0,
                         malformed_annotation=0.0, corrupt_video=0.0)
    generate_all(out, clips=2, seed=11, rates=rates, actions_per_video=2, pinhole_size=(160, 120),
                 fisheye_size=160, trajectory_hz=100.0, nymeria_15fps_fraction=1.0, progress=False)
    return out


def ground_truth(corpus, dataset: str, table: str):
    import pyarrow.parquet as pq

    return pq.read_table(corpus / "ground_truth" / dataset / f"{table}.parquet").to_pandas()


@pytest.fixture(scope="session")
def prefect_api():
    """One temporary Prefect server for the session; subprocesses reach it through PREFECT_API_URL."""
    from prefect.settings import PREFECT_API_URL
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=120):
        url = PREFECT_API_URL.value()
        previous = os.environ.get("PREFECT_API_URL")
        os.environ["PREFECT_API_URL"] = url
        yield url
        if previous is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = previous
