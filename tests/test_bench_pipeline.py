"""The rebuild benchmark's resume: it goes on with its own stopped rebuild and no other."""

import json

import pytest

from src.bench.pipeline import earlier_sittings, main


def _report(tmp_path, **fields):
    path = tmp_path / "pipeline.json"
    path.write_text(json.dumps({"workspace": str(tmp_path / "ws"), "profile": "default", "total_s": 12.5,
                                "stages_s": {"capture": 10.0, "coco@modules": 2.5}, **fields}))
    return path


def test_resume_carries_the_stopped_rebuilds_stage_seconds(tmp_path):
    stages, sittings = earlier_sittings(tmp_path / "ws", "default", _report(tmp_path))
    assert stages == {"capture": 10.0, "coco@modules": 2.5}
    assert sittings == [12.5]  # a first sitting's report has only its total
    stages, sittings = earlier_sittings(tmp_path / "ws", "default", _report(tmp_path, sittings_s=[12.5, 40.0]))
    assert sittings == [12.5, 40.0]


@pytest.mark.parametrize("field, value", [("workspace", "/elsewhere"), ("profile", "smoke")])
def test_resume_refuses_another_rebuilds_report(tmp_path, field, value):
    report = _report(tmp_path, **{field: value})
    with pytest.raises(SystemExit, match=f"field '{field}'"):
        earlier_sittings(tmp_path / "ws", "default", report)


def test_resume_without_a_report_or_a_workspace_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit, match="does not exist"):
        earlier_sittings(tmp_path / "ws", "default", tmp_path / "missing.json")
    with pytest.raises(SystemExit):
        main(["--resume"])
    assert "--resume needs the --dir" in capsys.readouterr().err
