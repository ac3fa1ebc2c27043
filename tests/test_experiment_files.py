"""Every experiment file under configs/experiments/ and the release's run config still load: a
renamed stage, mix or generator parameter must fail here rather than in a reader's three-hour
run."""
from pathlib import Path

import pytest

from envsim.mix import Curriculum, SceneMix, build_source
from evaluation.suite import load_suite

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
FILES = sorted((CONFIGS / "experiments").glob("*.toml"))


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
    """Release 11's run config names configs/experiments/curriculum_patient.toml, whose stages
    are the preset's (only the sixth's label differs: brisk_light for brisk)."""
    record = build_source(str(FILES[0].parent / "curriculum_patient.toml"))
    preset = build_source("curriculum_rig")
    assert stages(record) == stages(preset)
    assert [st.label for st in preset.stages][-2:] == ["brisk", "patient"]


def test_release_11s_run_config_loads_and_names_files_that_exist():
    """docs/results.md trains with --config configs/default11_run_config.toml."""
    from learner import config as C

    root = CONFIGS.parent
    cfg = C.loads((CONFIGS / "default11_run_config.toml").read_text())
    assert (root / cfg.env.scenario).resolve() == (FILES[0].parent / "curriculum_patient.toml")
    assert not Path(cfg.run.run_dir).is_absolute()
    assert stages(build_source(str(root / cfg.env.scenario))) == \
        stages(build_source("curriculum_rig"))
    assert cfg.run.total_steps == 7_300_000 and cfg.env.camera["views"] == 2
