"""Every experiment file under docs/experiments/ still loads: results.md tells readers to run
them, so a renamed stage, mix or generator parameter must fail here rather than in a reader's
three-hour run."""
from pathlib import Path

import pytest

from envsim.mix import Curriculum, SceneMix, build_source
from learner.suite import load_suite

FILES = sorted((Path(__file__).resolve().parents[1] / "docs" / "experiments").glob("*.toml"))


def test_there_are_experiment_files():
    assert len(FILES) >= 10


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_experiment_file_loads(path):
    if path.name.startswith("select_"):        # selection suites
        suite = load_suite(path)
        assert suite.scenes and all(s.episodes >= 1 for s in suite.scenes)
        return
    src = build_source(str(path))
    assert isinstance(src, Curriculum | SceneMix)
    if isinstance(src, Curriculum):
        ends = [st.until_agent_steps for st in src.stages if st.until_agent_steps is not None]
        assert all(a < b for a, b in zip(ends, ends[1:], strict=False)), \
            f"{path.name}: stages out of order or empty"


def stages(src):
    return [(st.until_agent_steps, st.reward, st.source) for st in src.stages]


def test_release_11s_record_has_the_presets_stages():
    """The run of release 11 named docs/experiments/curriculum_patient.toml; results.md says its
    stages are the preset's (only the sixth's label differs: brisk_light for brisk)."""
    record = build_source(str(FILES[0].parent / "curriculum_patient.toml"))
    preset = build_source("curriculum_rig")
    assert stages(record) == stages(preset)
    assert [st.label for st in preset.stages][-2:] == ["brisk", "patient"]
