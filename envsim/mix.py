"""Scene mixes: a weighted list of scene families or TOML scenes, sampled per episode.

A :class:`SceneMix` is what an env draws its next scene from when a run should see many:
every ``reset`` picks an entry with probability proportional to its weight, then draws that
entry's parameters (see :mod:`envsim.generators`). Envs built from a mix have room for the
largest robot count any entry can produce (:attr:`SceneMix.max_robots`); an episode with fewer
robots leaves the rest parked outside the arena, never observed and never on the wire.

TOML format (``envsim/scenes/<name>.toml`` are the built-in mixes, e.g. ``generalist``)::

    name = "my-mix"

    [[scene]]
    weight = 2.0                 # relative; default 1
    generator = "circle"         # a family of envsim.generators
    n_robots = [4, 12]           # a range: drawn every episode (integers inclusive)
    radius_m = [3.0, 4.5]

    [[scene]]
    weight = 1.0
    file = "scenes/warehouse.toml"   # a fixed TOML scene, relative to this file

:func:`build_source` turns a name, a path or a spec into what :class:`envsim.SwarmEnv` draws
from: a fixed :class:`~envsim.scenario.ScenarioSpec` or a :class:`SceneMix`.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from envsim import generators as G
from envsim.reward import RewardConfig
from envsim.scenario import (
    GENERATORS,
    MAX_ROBOTS,
    ScenarioError,
    ScenarioSpec,
    build_scenario,
    load_scenario,
    read_toml,
    scenario_from_dict,
)

SCENES_DIR = Path(__file__).parent / "scenes"


@dataclass(frozen=True)
class MixEntry:
    """One entry of a mix: a family with parameters, or a fixed scene."""

    label: str
    weight: float = 1.0
    generator: str | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    spec: ScenarioSpec | None = None

    def draw(self, rng: np.random.Generator) -> ScenarioSpec:
        if self.spec is not None:
            return self.spec
        assert self.generator is not None
        return G.ALL_FAMILIES[self.generator](rng, **self.params)

    @property
    def max_robots(self) -> int:
        if self.spec is not None:
            return self.spec.n_robots
        return G.max_robots(self.generator, self.params)

    @property
    def max_arena_side_m(self) -> float:
        if self.spec is not None:
            return self.spec.arena_side_m
        return G.max_arena(self.generator, self.params)


@dataclass(frozen=True)
class SceneMix:
    """A weighted list of :class:`MixEntry`; :meth:`sample` draws one episode's scene."""

    name: str
    entries: tuple[MixEntry, ...]

    def __post_init__(self) -> None:
        if not self.entries:
            raise ScenarioError(f"mix {self.name!r} has no [[scene]] entries")
        for e in self.entries:
            if not (isinstance(e.weight, int | float) and 0 < e.weight < float("inf")):
                raise ScenarioError(f"mix {self.name!r}: scene {e.label!r} weight = "
                                    f"{e.weight!r}; allowed: a number > 0")
        if self.max_robots > MAX_ROBOTS:
            raise ScenarioError(f"mix {self.name!r} can place {self.max_robots} robots; allowed "
                                f"at most {MAX_ROBOTS}")

    @property
    def probabilities(self) -> np.ndarray:
        w = np.array([e.weight for e in self.entries], dtype=np.float64)
        return w / w.sum()

    @property
    def max_robots(self) -> int:
        return max(e.max_robots for e in self.entries)

    @property
    def max_arena_side_m(self) -> float:
        return max(e.max_arena_side_m for e in self.entries)

    def sample(self, rng: np.random.Generator) -> ScenarioSpec:
        """One episode's scene: an entry by weight, then its parameters."""
        k = int(rng.choice(len(self.entries), p=self.probabilities))
        return self.entries[k].draw(rng)


@dataclass(frozen=True)
class Stage:
    """One curriculum stage: its scenes, and when training moves on to the next stage."""

    source: ScenarioSpec | SceneMix
    until_agent_steps: int | None = None
    until_success: float | None = None
    label: str = ""
    reward: tuple[tuple[str, float], ...] = ()  # RewardConfig fields this stage overrides

    def __post_init__(self) -> None:
        self.reward_config(RewardConfig())  # names and values checked when the stage is made

    def reward_config(self, base: RewardConfig) -> RewardConfig:
        """``base`` (the run's ``env.reward``) with this stage's overrides."""
        names = {f.name for f in fields(RewardConfig)}
        bad = sorted(k for k, _ in self.reward if k not in names)
        if bad:
            raise ScenarioError(f"stage {self.label!r}: unknown reward field(s) {bad}; allowed: "
                                f"{sorted(names)}")
        try:
            return replace(base, **dict(self.reward))
        except ValueError as e:
            raise ScenarioError(f"stage {self.label!r}: {e}") from None


@dataclass(frozen=True)
class Curriculum:
    """Stages of scene distributions (Long et al. 2018 trained 20 robots in random scenes
    first, then a richer mix from there). An env built from a curriculum has room for the
    most robots of any stage and starts in stage 0; the trainer moves every actor's envs to
    the next stage (:meth:`envsim.SwarmEnv.set_source`) once ``until_agent_steps`` are
    trained or the success rate reaches ``until_success``. The last stage never ends.

    TOML (``env.scenario = "curriculum.toml"``)::

        name = "two-stage"
        [[stage]]
        scenario = "random"          # any scenario name, family, mix or TOML path
        until_agent_steps = 500000   # or until_success = 0.8
        [[stage]]
        scenario = "generalist"
        [[stage]]
        scenario = "generalist"
        reward = { proximity_radius_m = 0.4, proximity_weight = 0.3 }  # env.reward overrides

    A stage's ``reward`` table overrides fields of the run's ``env.reward`` while it lasts
    (:meth:`envsim.SwarmEnv.set_reward`); a stage without one uses ``env.reward`` as is.

    ``extends = "curriculum_rig"`` (a built-in curriculum or a path, relative to this file)
    starts from that curriculum's stages: a ``[[stage]]`` whose ``label`` names one of them
    changes only the fields it gives (its ``reward`` key by key; ``reward = {}`` keeps the
    base's), and a new label is a stage appended after them::

        name = "brisk"
        extends = "curriculum_rig"
        [[stage]]
        label = "doors"                 # the base's last stage now ends at 6.5M
        until_agent_steps = 6500000
        [[stage]]
        label = "brisk"                 # and a new one follows (its reward overrides
        scenario = "generalist_doors"   # env.reward, not the stage before it)
        reward = { step_reward = -0.05, collision_reward = -30.0 }
    """

    name: str
    stages: tuple[Stage, ...]

    def __post_init__(self) -> None:
        if not self.stages:
            raise ScenarioError(f"curriculum {self.name!r} has no [[stage]] entries")
        for k, st in enumerate(self.stages[:-1]):
            if st.until_agent_steps is None and st.until_success is None:
                raise ScenarioError(f"curriculum {self.name!r}: stage[{k}] needs "
                                    "until_agent_steps or until_success (only the last stage "
                                    "may run to the end)")

    @property
    def max_robots(self) -> int:
        return max(capacity(st.source) for st in self.stages)

    @property
    def max_arena_side_m(self) -> float:
        return max(_max_arena(st.source) for st in self.stages)

    def ends(self, k: int, agent_steps: int, success: float | None) -> bool:
        """Whether stage ``k`` is over after ``agent_steps`` with this success rate."""
        if k >= len(self.stages) - 1:
            return False
        st = self.stages[k]
        if st.until_agent_steps is not None and agent_steps >= st.until_agent_steps:
            return True
        return st.until_success is not None and success is not None and \
            success >= st.until_success


def capacity(src: ScenarioSpec | SceneMix | Curriculum) -> int:
    """The most robots ``src`` can place in one episode (what an env must have room for)."""
    return src.n_robots if isinstance(src, ScenarioSpec) else src.max_robots


def _max_arena(src: ScenarioSpec | SceneMix) -> float:
    return src.max_arena_side_m if isinstance(src, SceneMix) else src.arena_side_m


Source = ScenarioSpec | SceneMix | Curriculum


def builtin_mixes() -> list[str]:
    """Names of the mixes and curricula shipped in ``envsim/scenes``."""
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml") if _file_kind(p) != "scene")


def build_source(name_or_path: str | Path | Source, **kwargs: Any) -> Source:
    """A fixed scene or a mix from a built-in scenario (``square``, ``circle``, ``random``,
    with generator ``kwargs``), a family name (``bottleneck``, ... with family parameters as
    ``kwargs``), a built-in mix name, or a TOML file (a scene, or a mix when it has
    ``[[scene]]`` entries)."""
    if isinstance(name_or_path, SceneMix | Curriculum):
        if kwargs:
            raise ScenarioError(f"generator options {sorted(kwargs)} do not apply to a mix")
        return name_or_path
    if isinstance(name_or_path, ScenarioSpec) or str(name_or_path) in GENERATORS:
        return build_scenario(name_or_path, **kwargs)
    name = str(name_or_path)
    if name in G.ALL_FAMILIES:
        return SceneMix(name, (MixEntry(name, 1.0, name, G.check_params(name, kwargs, name)),))
    if name in builtin_mixes():
        name = str(SCENES_DIR / f"{name}.toml")
    path = Path(name)
    if name.endswith(".toml") or path.is_file():
        kind = _file_kind(path)
        if kind != "scene" and kwargs:
            raise ScenarioError(
                f"generator options {sorted(kwargs)} do not apply to a {kind} file ({name})")
        if kind == "mix":
            return load_mix(path)
        if kind == "curriculum":
            return load_curriculum(path)
        return build_scenario(name, **kwargs)
    raise ScenarioError(
        f"unknown scenario {name!r}; allowed: {', '.join(GENERATORS)}, a family "
        f"({', '.join(f for f in G.ALL_FAMILIES if f not in GENERATORS)}), a mix "
        f"({', '.join(builtin_mixes()) or 'none built in'}) or a path to a .toml file")


def _file_kind(path: Path) -> str:
    """``mix`` ([[scene]] tables), ``curriculum`` ([[stage]] tables) or ``scene``."""
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return "scene"  # load_scenario reports the error
    return "mix" if "scene" in raw else "curriculum" if "stage" in raw else "scene"


def _is_mix_file(path: Path) -> bool:
    return _file_kind(path) == "mix"


def load_curriculum(path: str | Path) -> Curriculum:
    """Load a :class:`Curriculum` from TOML (format in its docstring); each stage's
    ``scenario`` is resolved by :func:`build_source`, relative paths against this file."""
    path = Path(path)
    raw = _curriculum_raw(path, ())
    stages = []
    for k, st in enumerate(raw["stage"]):
        where = f"{path}: stage[{k}]"
        if not isinstance(st, Mapping) or "scenario" not in st:
            raise ScenarioError(f"{where} needs scenario = NAME_OR_PATH")
        bad = set(st) - {"scenario", "until_agent_steps", "until_success", "label", "reward"}
        if bad:
            raise ScenarioError(f"{where}: unknown field(s) {sorted(bad)}; allowed: scenario, "
                                "until_agent_steps, until_success, label, reward")
        rew = st.get("reward", {})
        if not isinstance(rew, Mapping):
            raise ScenarioError(f"{where}: reward = {rew!r}; allowed: a table of env.reward "
                                "fields")
        steps, succ = st.get("until_agent_steps"), st.get("until_success")
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int)
                                  or steps < 1):
            raise ScenarioError(f"{where}: until_agent_steps = {steps!r}; allowed: an integer "
                                ">= 1")
        if succ is not None and (isinstance(succ, bool) or not isinstance(succ, int | float)
                                 or not 0 < succ <= 1):
            raise ScenarioError(f"{where}: until_success = {succ!r}; allowed: 0 < x <= 1")
        target = _stage_target(st, path.parent)
        try:
            src = build_source(target)
        except ScenarioError as e:
            raise ScenarioError(f"{where}: {e}") from None
        if isinstance(src, Curriculum):
            raise ScenarioError(f"{where}: a stage cannot be a curriculum")
        try:
            stages.append(Stage(src, steps, None if succ is None else float(succ),
                                str(st.get("label", st["scenario"])),
                                tuple(sorted(rew.items()))))
        except ScenarioError as e:
            raise ScenarioError(f"{where}: {e}") from None
    try:
        return Curriculum(str(raw.get("name", path.stem)), tuple(stages))
    except ScenarioError as e:
        raise ScenarioError(f"{path}: {e}") from None


def _stage_target(st: Mapping[str, Any], base_dir: Path) -> str:
    """A stage's ``scenario``, a .toml path next to its file made absolute."""
    name = str(st["scenario"])
    local = base_dir / name
    return str(local.resolve()) if name.endswith(".toml") and local.is_file() else name


def _curriculum_raw(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """A curriculum file's parsed TOML with ``extends`` resolved: the base's stages (their
    scenario paths made absolute) merged with this file's by label."""
    raw = read_toml(path, "curriculum")
    extra = set(raw) - {"name", "stage", "extends"}
    if extra or not isinstance(raw.get("stage"), list):
        raise ScenarioError(f"{path}: a curriculum has name, extends and [[stage]] tables; "
                            f"got {sorted(raw)}")
    if "extends" not in raw:
        return raw
    base_name = raw["extends"]
    if not isinstance(base_name, str) or not base_name:
        raise ScenarioError(f"{path}: extends = {base_name!r}; allowed: a built-in curriculum "
                            "name or a path to a curriculum .toml")
    local = path.parent / base_name
    base = local if local.is_file() else SCENES_DIR / f"{base_name}.toml" \
        if base_name in builtin_mixes() else None
    if base is None or _file_kind(base) != "curriculum":
        curricula = [m for m in builtin_mixes() if _file_kind(SCENES_DIR / f"{m}.toml")
                     == "curriculum"]
        raise ScenarioError(f"{path}: extends = {base_name!r} is not a curriculum; allowed: "
                            f"{', '.join(curricula)} or a path to a curriculum .toml")
    here = path.resolve()  # chain: the files extending this one, each checked so already
    if base.resolve() in (*chain, here):
        raise ScenarioError(f"{path}: extends {base_name!r} in a loop")
    stages = []
    for st in _curriculum_raw(base, (*chain, here))["stage"]:
        stages.append({**st, "label": str(st.get("label", st["scenario"])),
                       "scenario": _stage_target(st, base.parent)}
                      if isinstance(st, Mapping) and "scenario" in st else st)
    labels = [str(st.get("label", st.get("scenario"))) if isinstance(st, Mapping) else None
              for st in stages]
    for k, st in enumerate(raw["stage"]):
        label = st.get("label") if isinstance(st, Mapping) else None
        if label is None:
            raise ScenarioError(f"{path}: stage[{k}] needs a label in a curriculum that "
                                f"extends another (to change one of {labels} or add a stage)")
        if label in labels:
            i = labels.index(label)
            merged = {**stages[i], **st}
            if isinstance(st.get("reward"), Mapping) and isinstance(stages[i].get("reward"),
                                                                     Mapping):
                merged["reward"] = {**stages[i]["reward"], **st["reward"]}
            stages[i] = merged
        else:
            stages.append(dict(st))
            labels.append(label)
    return {"name": raw.get("name", path.stem), "stage": stages}


def load_mix(path: str | Path) -> SceneMix:
    """Load a :class:`SceneMix` from TOML (format in the module docstring)."""
    path = Path(path)
    raw = read_toml(path, "mix")
    return mix_from_dict(raw, source=str(path), base_dir=path.parent)


def mix_from_dict(raw: Mapping[str, Any], source: str = "<dict>",
                  base_dir: Path | None = None) -> SceneMix:
    """Build a mix from parsed TOML, naming the offending entry on any error."""
    extra = set(raw) - {"name", "scene"}
    if extra:
        raise ScenarioError(f"{source}: unknown field(s) {sorted(extra)}; allowed: name, scene")
    scenes = raw.get("scene")
    if not isinstance(scenes, list):
        raise ScenarioError(f"{source}: scene must be an array of tables ([[scene]])")
    return SceneMix(str(raw.get("name", Path(source).stem)),
                    tuple(entry_from_dict(s, f"{source}: scene[{i}]", base_dir)
                          for i, s in enumerate(scenes)))


def entry_from_dict(s: Any, where: str, base_dir: Path | None = None) -> MixEntry:
    """One ``[[scene]]`` table: ``generator`` + parameters, ``file``, or an inline scene
    (``robots`` / ``random`` / ``obstacles`` as in a scene file). ``label`` and ``weight`` are
    optional; other keys (e.g. a suite's ``group``) must be removed by the caller."""
    if not isinstance(s, Mapping):
        raise ScenarioError(f"{where} must be a table")
    s = dict(s)
    weight = s.pop("weight", 1.0)
    if isinstance(weight, bool) or not isinstance(weight, int | float) or not weight > 0:
        raise ScenarioError(f"{where}: weight = {weight!r}; allowed: a number > 0")
    label = s.pop("label", None)
    if "generator" in s:
        gen = s.pop("generator")
        if gen not in G.ALL_FAMILIES:
            raise ScenarioError(f"{where}: generator = {gen!r}; allowed: "
                                f"{', '.join(G.ALL_FAMILIES)}")
        params = G.check_params(gen, s, where)
        entry = MixEntry(str(label or gen), float(weight), gen, params)
        try:  # draw once now, so a range no episode can satisfy fails at load time
            entry.draw(np.random.default_rng(0))
        except ScenarioError as e:
            raise ScenarioError(f"{where}: {e}") from None
        return entry
    if "file" in s:
        f = s.pop("file")
        if s:
            raise ScenarioError(f"{where}: unknown field(s) {sorted(s)} beside file")
        p = Path(f) if base_dir is None or Path(f).is_absolute() else base_dir / f
        spec = load_scenario(p)
        return MixEntry(str(label or spec.name), float(weight), spec=spec)
    if s:
        spec = scenario_from_dict({"name": label or "scene", **s}, source=where)
        return MixEntry(str(label or spec.name), float(weight), spec=spec)
    raise ScenarioError(f"{where} needs generator = NAME, file = PATH or an inline scene")
