"""`egolake ingest` rejects bad arguments before starting anything, with a message saying what to fix."""
from egolake.cli import main


def test_bad_sources_and_extraction_config(tmp_path, capsys):
    lake = str(tmp_path / "lake")
    assert main(["ingest", "--lake", lake, "--source", "ego5d=/tmp"]) == 2
    assert "expected DATASET=PATH with DATASET one of ego4d" in capsys.readouterr().err
    assert main(["ingest", "--lake", lake, "--source", f"hdepic={tmp_path / 'missing'}"]) == 2
    assert "missing is not a folder" in capsys.readouterr().err

    bad_yaml = tmp_path / "extract.yaml"
    bad_yaml.write_text("segmenter: [oracle\n")
    assert main(["ingest", "--lake", lake, "--source", f"hdepic={tmp_path}", "--extract-config", str(bad_yaml)]) == 2
    assert f"--extract-config {bad_yaml}" in capsys.readouterr().err
    not_mapping = tmp_path / "list.yaml"
    not_mapping.write_text("- oracle\n")
    assert main(["ingest", "--lake", lake, "--source", f"hdepic={tmp_path}", "--extract-config",
                 str(not_mapping)]) == 2
    assert "expected a mapping of settings" in capsys.readouterr().err
    typo = tmp_path / "typo.yaml"
    typo.write_text("segmentr: oracle\n")
    assert main(["ingest", "--lake", lake, "--source", f"hdepic={tmp_path}", "--extract-config", str(typo)]) == 2
    assert "unknown setting(s) segmentr" in capsys.readouterr().err
    assert not (tmp_path / "lake" / "_ledger" / "runs").exists(), "nothing ran"
