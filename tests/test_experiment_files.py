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
        assert ends == sorted(ends), f"{path.name}: stages out of order"
