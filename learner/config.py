"""Training configuration: frozen dataclasses, one per concern, and their TOML layering.

``TrainConfig`` composes :class:`PPOConfig` (the update), :class:`RolloutConfig` (collection),
:class:`EnvSection` (scenario and env overrides, mapped onto ``envsim.EnvConfig``) and
:class:`RunConfig` (where, how long, on what). Every field carries its help text, its type and
its allowed range in the field metadata; constructing a section checks them, so an invalid
config cannot exist and the error names the key, the value and the allowed range.

``env.reward`` and ``env.camera`` are typed sections made from envsim's own dataclasses
(``RewardSection`` from ``envsim.RewardConfig``, ``CameraSection`` from
``envsim.CameraConfig``): the same fields, defaults and help, each field type-checked here and
the ranges checked by envsim, the error naming ``env.reward.KEY`` / ``env.camera.KEY``. They
are mappings too (``section["hfov_deg"]``, ``envsim.CameraConfig(**section)``). Building an
env section imports envsim (and MuJoCo), so set ``MUJOCO_GL`` before the first config is built;
importing this module imports neither.

Layering (:func:`resolve`): ``preset < --config FILE < CLI flags``. The resolved config is
written to ``config.toml`` in the run directory (:func:`save`) and :func:`load` reads it back
to the identical dataclass. TOML has no null, so optional fields use the string ``"none"``.

Presets (:data:`PRESETS`):

- ``paper``: the paper's Table 1 and Algorithm 1 as the PPO-PyTorch code it follows does them.
- ``default``: the settings we expect to learn best (CleanRL / "37 implementation details" PPO
  with the reward shaping of Long et al. 2018).
- ``memory``: ``default`` with a recurrent core (``ppo.memory = 128``), opt-in.

Each value of both presets is explained where the preset is built (:func:`paper`,
:func:`default`).
"""

from __future__ import annotations

import math
import tomllib
import typing
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass, field, fields, make_dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import tomli_w

NONE = "none"  # how an optional field says None in TOML and on the command line
SECTIONS = ("ppo", "rollout", "env", "run")


class ConfigError(ValueError):
    """A config key is unknown, of the wrong type or out of range; the message names it."""


def _f(default: Any, help: str, kind: str, *, lo: float | None = None, hi: float | None = None,
       lo_open: bool = False, choices: tuple[str, ...] | None = None,
       optional: bool = False) -> Any:
    """A config field: ``kind`` is int|float|bool|str|table; ``[lo, hi]`` (``(lo, hi]`` with
    ``lo_open``) bounds numbers; ``optional`` admits None (``"none"`` in TOML)."""
    meta = dict(help=help, kind=kind, lo=lo, hi=hi, lo_open=lo_open, choices=choices,
                optional=optional)
    if kind == "table":
        return field(default_factory=lambda: dict(default), metadata=meta)
    return field(default=default, metadata=meta)


def _allowed(meta: Mapping[str, Any]) -> str:
    if meta.get("section"):
        return f"a table of env.{meta['section']}.KEY values (--list-keys names them)"
    if meta["choices"]:
        text = " | ".join(meta["choices"])
    elif meta["kind"] in ("int", "float"):
        lo, hi = meta["lo"], meta["hi"]
        left = "(" if meta["lo_open"] else "["
        fmt = "d" if meta["kind"] == "int" else "g"
        text = f"{meta['kind']} in {left}{lo:{fmt}}, {hi:{fmt}}]"
    else:
        text = meta["kind"]
    return text + (f" or {NONE!r}" if meta["optional"] else "")


def _check(section: str, obj: Any) -> None:
    """Type-check, coerce int -> float and range-check every field of a section dataclass."""
    for f in fields(obj):
        meta, key, v = f.metadata, f"{section}.{f.name}", getattr(obj, f.name)
        if meta["optional"] and (v is None or (isinstance(v, str) and v.lower() == NONE)):
            object.__setattr__(obj, f.name, None)
            continue
        kind = meta["kind"]
        bad = ConfigError(f"{key} = {v!r} is invalid; allowed: {_allowed(meta)}")
        if kind == "bool":
            if not isinstance(v, bool):
                raise bad
        elif kind == "str":
            if not isinstance(v, str) or (meta["choices"] and v not in meta["choices"]):
                raise bad
        elif kind == "table":
            if not isinstance(v, Mapping):
                raise bad
            object.__setattr__(obj, f.name, dict(v))
        elif kind == "section":
            cls = section_class(meta["section"])
            if not isinstance(v, Mapping):
                raise bad
            if not isinstance(v, cls):
                names = [g.name for g in fields(cls)]
                unknown = sorted(set(v) - set(names))
                if unknown:
                    raise ConfigError(f"unknown key(s) {', '.join(f'{key}.{k}' for k in unknown)}"
                                      f"; allowed: {', '.join(names)}")
                object.__setattr__(obj, f.name, cls(**v))
        else:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise bad
            if kind == "int" and not isinstance(v, int):
                raise bad
            if kind == "float":
                v = float(v)
                object.__setattr__(obj, f.name, v)
            lo, hi = meta["lo"], meta["hi"]
            ok = math.isfinite(v) and (v > lo if meta["lo_open"] else v >= lo) and v <= hi
            if not ok:
                raise ConfigError(f"{key} = {v!r} is out of range; allowed: {_allowed(meta)}")


class Section(Mapping):
    """Base of the typed ``env.reward`` / ``env.camera`` sections: a frozen dataclass of an
    envsim dataclass's fields that is also a read-only mapping of them."""

    name: ClassVar[str] = ""  # "reward" | "camera": the key under [env]
    target: ClassVar[type] = object  # the envsim dataclass it mirrors

    def __post_init__(self) -> None:
        _check_section(self)

    def __getitem__(self, key: str) -> Any:
        if not isinstance(key, str) or key not in self.__dataclass_fields__:
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return (f.name for f in fields(self))

    def __len__(self) -> int:
        return len(fields(self))

    def to_envsim(self) -> Any:
        """The envsim dataclass these values make (``envsim.RewardConfig`` or ``CameraConfig``)."""
        return self.target(**self)


_SECTION_TARGETS = {"reward": "RewardConfig", "camera": "CameraConfig"}
_section_classes: dict[str, type[Section]] = {}


def section_class(name: str) -> type[Section]:
    """The typed section class of ``env.<name>``, made from envsim's dataclass on first use
    (envsim is imported then, not when this module is)."""
    if name not in _section_classes:
        import envsim

        target = getattr(envsim, _SECTION_TARGETS[name])
        hints = typing.get_type_hints(target)
        specs = [(f.name, hints[f.name], field(default=f.default, metadata=f.metadata))
                 for f in fields(target)]
        cls_name = f"{name.capitalize()}Section"
        cls = make_dataclass(cls_name, specs, bases=(Section,), frozen=True,
                             namespace={"name": name, "target": target})
        cls.__module__, cls.__qualname__ = __name__, cls_name  # picklable by reference
        cls.__doc__ = (f"``env.{name}``: the fields of ``envsim.{target.__name__}``, type-checked "
                       "here and range-checked by envsim.")
        _section_classes[name] = cls
    return _section_classes[name]


def __getattr__(name: str) -> Any:
    """``RewardSection`` and ``CameraSection``, made on first access (pickles find them)."""
    for key in _SECTION_TARGETS:
        if name == f"{key.capitalize()}Section":
            return section_class(key)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _section_allowed(f: Any) -> str:
    choices = f.metadata.get("choices")
    return " | ".join(choices) if choices else f.type.__name__


def _check_section(obj: Section) -> None:
    """Type-check (int -> float where a float is wanted) every field of a typed env section,
    then let envsim check ranges and cross-field rules; errors name ``env.<name>.KEY``."""
    where = f"env.{obj.name}"
    for f in fields(obj):
        v, want = getattr(obj, f.name), f.type
        number = isinstance(v, int | float) and not isinstance(v, bool)
        if want is float:
            ok = number
        elif want is int:
            ok = number and isinstance(v, int)
        else:  # a str: envsim checks its choices
            ok = isinstance(v, want)
        if not ok:
            raise ConfigError(f"{where}.{f.name} = {v!r} is invalid; allowed: "
                              f"{_section_allowed(f)}")
        if want is float:
            object.__setattr__(obj, f.name, float(v))
    try:
        obj.to_envsim()
    except (TypeError, ValueError) as e:  # envsim names "reward.KEY=..." / "camera ..."
        text = str(e)
        raise ConfigError(f"env.{text}" if text.startswith(obj.name) else f"{where}: {text}"
                          ) from None


def _section(name: str, help: str) -> Any:
    """An ``[env.<name>]`` field holding a typed section, envsim's defaults unless set."""
    meta = dict(help=help, kind="section", section=name, lo=None, hi=None, lo_open=False,
                choices=None, optional=False)
    return field(default_factory=lambda: section_class(name)(), metadata=meta)


@dataclass(frozen=True)
class PPOConfig:
    """The PPO update (what the learner does with a batch)."""

    lr: float = _f(3e-4, "Adam learning rate", "float", lo=0.0, hi=1.0, lo_open=True)
    adam_eps: float = _f(1e-5, "Adam epsilon (CleanRL/37 details: 1e-5; PyTorch default 1e-8)",
                         "float", lo=0.0, hi=1.0, lo_open=True)
    gamma: float = _f(0.99, "reward discount", "float", lo=0.0, hi=1.0)
    reward_scale: float = _f(1.0, "rewards are multiplied by this before returns are computed "
                             "(the value head learns scaled returns)", "float",
                             lo=0.0, hi=1e3, lo_open=True)
    gae_lambda: float | None = _f(0.95, "GAE lambda; 'none' = Monte-Carlo returns (the paper)",
                                  "float", lo=0.0, hi=1.0, optional=True)
    clip: float = _f(0.2, "PPO clip epsilon of the probability ratio", "float",
                     lo=0.0, hi=1.0, lo_open=True)
    epochs: int = _f(4, "optimisation epochs over each batch (the paper's K)", "int",
                     lo=1, hi=1000)
    minibatches: int = _f(8, "minibatches per epoch (1 = the full batch)", "int",
                          lo=1, hi=65536)
    ent_coef: float = _f(0.0, "entropy bonus coefficient", "float", lo=0.0, hi=1.0)
    vf_coef: float = _f(0.5, "value loss coefficient", "float", lo=0.0, hi=100.0)
    max_grad_norm: float | None = _f(0.5, "global gradient-norm clip; 'none' = no clipping",
                                     "float", lo=0.0, hi=1e6, lo_open=True, optional=True)
    normalize_advantages: bool = _f(True, "normalise advantages per minibatch", "bool")
    learn_std: bool = _f(True, "learn a state-independent log-std (else fixed)", "bool")
    init_log_std: float = _f(-1.0, "initial (or fixed) log-std of both action dimensions",
                             "float", lo=-10.0, hi=2.0)  # actors.PolicyNet's own bound
    encoder: str = _f("stacked", "depth encoder: stacked (the history as conv channels, the "
                      "paper's) | per_frame (each frame encoded once, an MLP fuses the last "
                      "history frames' features)", "str", choices=("stacked", "per_frame"))
    frame_features: int = _f(64, "features per frame of the per_frame encoder", "int",
                             lo=1, hi=4096)
    segment_steps: int = _f(0, "minibatches of contiguous segments of this many rows of one "
                            "robot's trajectory, so a per_frame encoder encodes each frame once "
                            "per minibatch; 0 = rows drawn at random", "int", lo=0, hi=10**6)
    memory: int = _f(0, "state size of a GRU recurrent core after the merge layer (the robot "
                     "remembers past the frame history; trained by truncated BPTT over the "
                     "segment_steps segments; needs encoder = per_frame and segment_steps > 0); "
                     "0 = no core", "int", lo=0, hi=1024)
    update_agent_steps: int = _f(4096, "agent-steps (samples) per update; whole fragments are "
                                 "buffered until at least this many", "int", lo=1, hi=10**7)
    anneal_lr: bool = _f(False, "anneal the learning rate linearly from lr to lr_final_frac * lr "
                         "over run.total_steps (CleanRL's anneal_lr)", "bool")
    lr_final_frac: float = _f(0.0, "the annealed learning rate's final fraction of lr", "float",
                              lo=0.0, hi=1.0)
    target_kl: float | None = _f(None, "stop the epochs of an update early once approx_kl "
                                 "exceeds this; 'none' = never", "float", lo=0.0, hi=10.0,
                                 lo_open=True, optional=True)

    def __post_init__(self) -> None:
        _check("ppo", self)
        if self.minibatches > self.update_agent_steps:
            raise ConfigError(
                f"ppo.minibatches = {self.minibatches} exceeds ppo.update_agent_steps = "
                f"{self.update_agent_steps}; allowed: 1..update_agent_steps")
        if self.memory and self.encoder != "per_frame":
            raise ConfigError(
                f"ppo.memory = {self.memory} needs ppo.encoder = 'per_frame' (the core steps "
                f"once per new frame); got ppo.encoder = {self.encoder!r}")
        if self.memory and self.segment_steps <= 0:
            raise ConfigError(
                f"ppo.memory = {self.memory} needs ppo.segment_steps > 0 (the core is trained "
                "by backpropagation through time over those segments); got "
                f"ppo.segment_steps = {self.segment_steps}")


@dataclass(frozen=True)
class RolloutConfig:
    """Collection: how many actors and envs, fragment length, synchrony and policy lag."""

    actors: int = _f(2, "rollout actors (Ray processes); 0 = one in-process worker, no Ray",
                     "int", lo=0, hi=4096)
    envs_per_actor: int = _f(2, "MuJoCo envs per actor", "int", lo=1, hi=256)
    fragment_steps: int = _f(128, "env steps per collected fragment (T)", "int",
                             lo=1, hi=100_000)
    sync: bool = _f(False, "strictly synchronous: every actor collects with the same policy "
                    "version, then one update (exact on-policy, Algorithm 1)", "bool")
    max_policy_lag: int = _f(4, "drop batches whose acting policy is more than this many "
                             "versions behind the learner", "int", lo=0, hi=1_000_000)
    inflight_per_actor: int = _f(1, "collect calls queued per actor (backpressure)", "int",
                                 lo=1, hi=16)
    inference: str = _f("onnxruntime", "what runs the actors' acting forward passes (the same "
                        "function; onnxruntime is faster per call at rollout batch sizes)",
                        "str", choices=("onnxruntime", "torch"))
    hung_after_s: float | None = _f(600.0, "kill (Ray restarts it) an actor that answers no "
                                    "collect call for this many seconds once it has started "
                                    "(an actor Ray is still placing or constructing is waited "
                                    "for); none never does", "float", lo=1.0, hi=86_400.0,
                                    optional=True)

    def __post_init__(self) -> None:
        _check("rollout", self)


COLLISION_ENDS = ("episode", "agent")
GOAL_INPUTS = ("goal", "waypoint")


@dataclass(frozen=True)
class EnvSection:
    """The scenario and the env overrides; :func:`build_env` maps these onto
    ``envsim.EnvConfig`` and names any key envsim rejects. ``reward`` and ``camera`` are typed
    sections of envsim's ``RewardConfig`` and ``CameraConfig`` fields (a table given for one
    is checked field by field when the section is made)."""

    scenario: str = _f("square", "built-in scenario (square | circle | random), a scene family "
                       "(swap | bottleneck | corridor | crossing), a scene mix (generalist) or a "
                       "TOML path (a scene or a mix)", "str")
    scenario_kwargs: dict = _f({}, "options of the scenario generator, e.g. jitter = true",
                               "table")
    max_steps: int = _f(1000, "episode truncation (the paper's Max Timesteps)", "int",
                        lo=1, hi=1_000_000)  # envsim.EnvConfig's own bound
    collision_ends: str = _f("episode", "a collision ends the episode for every robot of the "
                             "env (the paper) or only for the robot that collided",
                             "str", choices=COLLISION_ENDS)
    reward: Section = _section("reward", "the reward (envsim.RewardConfig), e.g. "
                               "progress_weight = 2.5; unset keys keep envsim's defaults")
    camera: Section = _section("camera", "the depth camera (envsim.CameraConfig), e.g. "
                               "render_scale = 10; unset keys keep envsim's defaults")
    goal_input: str = _f("goal", "what the goal observation points at: the goal (the paper) or "
                         "the next waypoint of the shortest path round the static walls and "
                         "obstacles, as a global planner on a map gives a local policy (the "
                         "progress reward then follows that path)", "str", choices=GOAL_INPUTS)

    def __post_init__(self) -> None:
        _check("env", self)


DEVICES = ("auto", "cpu", "cuda")
GL_BACKENDS = ("egl", "osmesa")


@dataclass(frozen=True)
class RunConfig:
    """Where the run writes, how long it runs, and on what."""

    run_dir: str = _f("", "run directory; empty = runs/<UTC timestamp>", "str")
    total_steps: int = _f(500_000, "train at least this many agent-steps: training stops at "
                          "the first update boundary at or after it, since updates are whole "
                          "(ppo.update_agent_steps or more, in whole fragments), so a run may "
                          "pass it by up to one update", "int", lo=1, hi=10**12)
    seed: int = _f(0, "seed of the learner and (offset per actor) of the envs", "int",
                   lo=0, hi=2**31 - 1)
    device: str = _f("auto", "learner device; auto = cuda if available", "str", choices=DEVICES)
    checkpoint_every: int = _f(10, "write a checkpoint every N updates (and at the end)", "int",
                               lo=1, hi=10**7)
    keep_checkpoints: int = _f(5, "numbered checkpoints kept; 0 = keep all", "int",
                               lo=0, hi=10**7)
    keep_best: int = _f(0, "validated snapshots kept besides best.pt: the K best by eval/score "
                        "(checkpoints/best_<update>.pt, the newer first on a tie), all of them "
                        "release candidates; 0 = best.pt alone", "int", lo=0, hi=1000)
    address: str | None = _f(None, "the Ray cluster to join: 'auto' = the one running on this "
                             "machine (RAY_ADDRESS, else the latest `ray start`), HOST:PORT = "
                             "that head's GCS; 'none' (the default) = a private local Ray, "
                             "which never joins a Ray already running; the run prints which "
                             "it joined", "str", optional=True)
    mujoco_gl: str | None = _f(None, "MUJOCO_GL of the learner and the rollout actors: egl, "
                               "osmesa, or 'none' = the user's MUJOCO_GL, else envsim's choice "
                               "(egl, or osmesa when no EGL library loads)", "str",
                               choices=GL_BACKENDS, optional=True)
    learner_threads: int = _f(0, "torch CPU threads of the learner; 0 = torch default", "int",
                              lo=0, hi=1024)
    actor_niceness: int = _f(15, "niceness the rollout actors and validation tasks of a "
                             "private local Ray add to the learner's (Ray's worker_niceness; "
                             "a cluster's workers take RAY_worker_niceness at `ray start`): "
                             "at 15, Ray's default, the learner's threads take the cores from "
                             "the actors during an update; at 0 they share them", "int",
                             lo=0, hi=19)
    eval_every: int = _f(0, "validate every N updates on eval_suite's validation seeds "
                         "(eval/* metrics, checkpoints/best.pt); 0 = never", "int",
                         lo=0, hi=10**7)
    eval_suite: str = _f("validation", "the validation suite: a built-in name or a suite "
                         "TOML path", "str")
    eval_episodes: int = _f(0, "episodes per validation scene; 0 = the suite's", "int",
                            lo=0, hi=100_000)
    eval_envs: int = _f(4, "envs stepped together per validation scene", "int", lo=1, hi=256)
    release_suite: str = _f("standard", "the suite of the release step that ends the run "
                            "(python -m learner.release): its validation split picks the "
                            "policy, its test split scores it; a built-in name or a suite "
                            "TOML path", "str")
    release_episodes: int = _f(20, "episodes per scene when the release step scores its "
                               "candidates on the validation split; 0 = the suite's", "int",
                               lo=0, hi=100_000)
    init_from: str = _f("", "start a new run from these policy weights (an exported policy, a "
                        "checkpoint or a run dir): the network only; the optimizer, counters, "
                        "learning-rate schedule and curriculum start fresh (fine-tuning); "
                        "empty = random initialisation", "str")

    def __post_init__(self) -> None:
        _check("run", self)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs; ``preset`` records which preset it was layered on."""

    preset: str = "default"
    ppo: PPOConfig = field(default_factory=PPOConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    env: EnvSection = field(default_factory=EnvSection)
    run: RunConfig = field(default_factory=RunConfig)

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ConfigError(f"preset = {self.preset!r} is invalid; allowed: "
                              f"{' | '.join(PRESETS)}")


# --------------------------------------------------------------------------- presets


def paper() -> TrainConfig:
    """The paper's Table 1 and Algorithm 1, as the PPO-PyTorch code it follows runs them.

    - clip 0.2, lr 3e-4, gamma 0.99: Table 1. Adam epsilon 1e-8: PyTorch's default, which
      PPO-PyTorch uses.
    - Monte-Carlo returns (``gae_lambda = none``): Algorithm 1, "Calculate Monte-Carlo estimate
      of rewards". Unlike PPO-PyTorch, a fragment cut mid-episode bootstraps with the acting
      policy's value instead of being treated as an episode end (the buffer is cut every 100
      steps while episodes last up to 1000), and returns are not normalised per batch
      (normalised returns would not match the bootstrapped values' scale).
    - fixed sigma 0.1 (``learn_std = false``, ``init_log_std = log 0.1``): Table 1.
    - update every 100 timesteps x 4 robots = 400 agent-steps (Table 1 "Update Timesteps" with
      4x as many experiences per step, Section 2.2); one env of 4 robots, fragments of 100.
    - K = 80 epochs on the full batch (``minibatches = 1``), no gradient clipping, no advantage
      normalisation: PPO-PyTorch. Its entropy coefficient 0.01 and value coefficient 0.5 are
      kept; with a fixed sigma the entropy is a constant and has no gradient.
    - strictly synchronous collection: Algorithm 1 is exactly on-policy.
    - reward: Equations 1-4 with weight 1 on progress and rotation, no threshold; a collision
      ends the episode for every robot; truncation at 1000 steps; the square scenario without
      noise (Section 4: "no noise in the starting or goal positions").
    - total: E = 250 episodes x 1000 steps x 4 robots = 1e6 agent-steps at most.
    """
    return TrainConfig(
        preset="paper",
        ppo=PPOConfig(lr=3e-4, adam_eps=1e-8, gamma=0.99, gae_lambda=None, clip=0.2, epochs=80,
                      minibatches=1, ent_coef=0.01, vf_coef=0.5, max_grad_norm=None,
                      normalize_advantages=False, learn_std=False,
                      init_log_std=math.log(0.1), update_agent_steps=400, target_kl=None),
        rollout=RolloutConfig(actors=1, envs_per_actor=1, fragment_steps=100, sync=True,
                              max_policy_lag=0, inflight_per_actor=1),
        env=EnvSection(scenario="square", scenario_kwargs={}, max_steps=1000,
                       collision_ends="episode",
                       reward=dict(goal_reward=15.0, goal_radius_m=0.1, progress_weight=1.0,
                                   collision_reward=-15.0, rotation_weight=1.0,
                                   rotation_threshold=0.0),
                       camera={}),
        run=RunConfig(total_steps=1_000_000),
    )


DEFAULT_SENSOR = {"noise_scale": 1.0, "dropout": 0.01, "height_jitter_m": 0.02,
                  "pitch_jitter_deg": 2.0}
# A rig of two 100-degree depth cameras at one optical centre, turned +-50 degrees (200 degrees
# in all), 80 x 40 px each: on a circle of n robots the nearest neighbours stay at 90 - 180/n
# degrees off the heading all the way in (79 for 16), out of a 120-degree camera's view, and
# release 6's circle collisions were side impacts there (docs/results.md).
DEFAULT_CAMERA = {"width": 160, "height": 40, "hfov_deg": 200.0, "views": 2}


def default() -> TrainConfig:
    """The settings we expect to learn best.

    - GAE with lambda 0.95, advantage normalisation per minibatch, 3 epochs x 4 minibatches,
      global gradient clip 0.5, Adam epsilon 1e-5, value coefficient 0.5, no entropy bonus:
      CleanRL's ``ppo_continuous_action.py`` and "The 37 implementation details of PPO"
      (Huang et al. 2022), with fewer epochs because a depth sample costs much more than a
      MuJoCo-state sample (on 2 cores the update is ~80 % of the compute).
    - rewards scaled by 0.1 for the returns (CleanRL normalises rewards for the same reason):
      with the raw +-15 terminals the value loss made the global gradient norm ~200, so the
      0.5 clip shrank the policy gradient ~400x and the robots learned to circle.
    - episodes truncated at 400 steps (40 s, five times the straight-line time) while
      training; evaluation uses 1000.
    - learned state-independent log-std starting at -1 (sigma 0.37, about a third of the
      linear range): enough exploration for a robot to discover the goal, and it can shrink.
    - progress weight 2.5, rotation penalty 0.1 |omega| only above 0.7 rad/s: Long et al. 2018
      ("Towards optimally decentralized multi-robot collision avoidance via deep RL"); the
      paper's own conclusion (Section 4) is that its unthresholded rotation penalty and weak
      progress term made the robots spin.
    - progress paid along the route round walls and obstacles (``progress_distance =
      "route"``, Habitat PointNav's geodesic reward; the observation keeps the straight goal
      offset): with the straight line the door of a bottleneck is a detour the reward
      punishes, and release 6 (straight) left 37 % of bottleneck robots waiting at the wall.
    - a collision ends only the robot that collided: the other robots keep learning from the
      rest of their episode instead of being reset.
    - the ``curriculum_rig`` (``envsim/scenes/curriculum_rig.toml``; ``curriculum`` is
      release 6's, the same stages to 8.5M): 250k agent-steps of the
      ``starter`` mix (2-6 robots, at most 3 small obstacles), then to 2.5M the
      ``generalist`` mix (``envsim/scenes/generalist.toml``): circles of 2-20 robots,
      random layouts of 2-14 in 8-14 m arenas, random layouts of 2-12 with 2-6 random boxes
      and cylinders, two-robot swaps past an obstacle, bottlenecks, corridors, crossing flows and
      the jittered square, drawn anew every episode. Trained on the square alone the policy
      learned a passing convention for that scene and drove into the first pillar elsewhere;
      Section 4 of the paper asks for random scenarios for the same reason. From 2.5M to
      4.5M the ``careful`` stage: the same scenes weighted toward dense circles and doors,
      collisions -25 instead of -15 and a near-miss (proximity) penalty below 0.4 m; release
      3, trained without it, failed mostly by collisions (31 % -> 16 %). From 4.5M to 5.5M
      the ``cautious`` stage: collisions -30 and the near-miss penalty from 0.6 m at weight
      0.5, because release 5 (which ended at 6M) still lost 15-23 % of robots on circles of
      10-16 to collisions, never to timeouts. From 5.5M to 6.5M the ``doors`` stage:
      bottlenecks weighted 4 instead
      of 2 (``generalist_doors.toml``), walls and obstacles in the near-miss term below
      0.3 m (``proximity_static_radius_m``), because release 7 took doors at full speed and
      half its bottleneck collisions were with the wall (release 8 fine-tuned release 7 so:
      bottleneck 94.5 % -> 100 %), and near misses to other robots measured in time to
      collision (``proximity_ttc_s = 1.5``, radius 0.2 m instead of 0.6 m), which charges
      closing in rather than passing close in a common flow (release 9: extra time over the
      straight line 2.95 s -> 2.09 s on the standard suite, ORCA 2.07). From 6.5M to 7M
      the ``brisk`` stage: the same with a price on time, ``step_reward = -0.03`` per step
      before the goal (Habitat's slack reward; release 10: circles level with ORCA, 2.36 s
      against 2.35, where release 9 was 2.44). From 7M to the end (7.3M; 2.84 h on 2 cores,
      the rig costing ~1.3x per agent-step) the ``patient`` stage: the same reward with
      bottlenecks weighted 8 of 20, half of them with the door anywhere
      along the wall (``generalist_doors_wide.toml``), because the fastest draws of ``brisk``
      left a robot pressed against a wall its goal lay behind (release 11: circles 2.20 s
      against ORCA's 2.35; the bottleneck 97 %, 3 timeouts in 200 robot-episodes).
    - a rig of two 100-degree depth cameras turned +-50 degrees, 80 x 40 px each, side by
      side in one 160 x 40 image (``DEFAULT_CAMERA``; release 6 had one 120-degree camera at
      120 x 40, the paper 60 degrees at 80 x 64, kept by ``paper``): release 6's circle
      collisions were side impacts at 60-90 degrees, out of a 120-degree view (on a circle
      of n robots the nearest neighbours stay at 90 - 180/n degrees all the way in). Before
      that, with 60 degrees, 89 % of robot-robot collisions on a 16-robot circle had neither
      robot in the other's view, and ORCA told only what a 60-degree view holds fails
      circles too (``docs/results.md``). 1.33x release 6's pixels (the encoder's cost).
    - mild sensor realism (``DEFAULT_SENSOR``): Kinect-like range-dependent depth noise,
      1 % missing pixels, +-2 cm camera height and +-2 deg pitch per episode, so the policy
      does not depend on a perfect renderer.
    - learning rate annealed linearly to 10 % over the run and an epoch stop at approx_kl
      0.05: the square-only run collapsed twice late in training at a constant rate.
    - asynchronous collection, 2 actors x 2 envs x 128-step fragments, lag of at most 4
      versions: throughput without going far off-policy.
    - validation every 40 updates on the ``validation`` suite (4 episodes per scene, its
      validation seeds), in a Ray task beside the actors; ``checkpoints/best.pt`` keeps the
      best, since PPO's latest weights are not always its best.
    """
    return TrainConfig(
        preset="default",
        ppo=PPOConfig(reward_scale=0.1, epochs=3, minibatches=4, anneal_lr=True,
                      lr_final_frac=0.1, target_kl=0.05, encoder="per_frame",
                      frame_features=64, segment_steps=32),
        rollout=RolloutConfig(),
        env=EnvSection(scenario="curriculum_rig", scenario_kwargs={}, max_steps=400,
                       collision_ends="agent",
                       reward=dict(progress_weight=2.5, rotation_weight=0.1,
                                   rotation_threshold=0.7, progress_distance="route"),
                       camera={**DEFAULT_CAMERA, **DEFAULT_SENSOR}),
        run=RunConfig(total_steps=7_300_000, eval_every=40, eval_episodes=4, keep_best=4),
    )


def memory() -> TrainConfig:
    """The default preset with a 128-unit recurrent core (``ppo.memory = 128``): each robot
    keeps a state past its 1 s of frames, for long walls and dead ends where the way out has
    left the view. Trained by truncated BPTT over the preset's 32-row segments; 512 bytes more
    per row on the wire (``docs/training.md``, "Memory")."""
    cfg = default()
    return replace(cfg, preset="memory", ppo=replace(cfg.ppo, memory=128))


def waypoint() -> TrainConfig:
    """The default preset fed the next waypoint instead of the goal (``env.goal_input =
    "waypoint"``: the first point of the shortest path round the static walls and obstacles
    more than a look-ahead away), for robots whose global planner has a map; the progress
    reward already follows that route. ORCA's baseline gets the same waypoints."""
    cfg = default()
    return replace(cfg, preset="waypoint", env=replace(cfg.env, goal_input="waypoint"))


PRESETS = {"default": default, "paper": paper, "memory": memory, "waypoint": waypoint}


def preset(name: str) -> TrainConfig:
    """The named preset (``paper``, ``default``, ``memory`` or ``waypoint``)."""
    if name not in PRESETS:
        raise ConfigError(f"preset = {name!r} is invalid; allowed: {' | '.join(PRESETS)}")
    return PRESETS[name]()


# --------------------------------------------------------------------------- env bridge


def build_camera(env: EnvSection) -> Any:
    """The ``envsim.CameraConfig`` of an env section, alone: what a network's input needs,
    without resolving the scene (a policy's saved config may name a scene file that is gone)."""
    return env.camera.to_envsim()  # checked when the section was made


def build_env(env: EnvSection) -> tuple[Any, Any]:
    """``(envsim.EnvConfig, scene)`` of an env section, checked by envsim; the scene is an
    ``envsim.ScenarioSpec`` or an ``envsim.SceneMix``.

    envsim is imported here, not at module level, so reading a config does not load MuJoCo.
    Any value envsim rejects becomes a :class:`ConfigError` naming the ``env.`` key.
    """
    import envsim

    def wrap(where: str, e: Exception) -> ConfigError:
        return ConfigError(f"{where}: {e}")

    camera, reward = build_camera(env), env.reward.to_envsim()
    try:
        cfg = envsim.EnvConfig(camera=camera, reward=reward, max_steps=env.max_steps,
                               collision_ends=env.collision_ends, goal_input=env.goal_input)
    except (TypeError, ValueError) as e:
        raise wrap("env", e) from None
    try:
        spec = envsim.build_source(env.scenario, **env.scenario_kwargs)
    except (TypeError, ValueError) as e:
        raise wrap(f"env.scenario = {env.scenario!r}, env.scenario_kwargs = "
                   f"{env.scenario_kwargs!r}", e) from None
    return cfg, spec


# --------------------------------------------------------------------------- layering


def apply(cfg: TrainConfig, raw: Mapping[str, Any], source: str = "<overrides>") -> TrainConfig:
    """``cfg`` with the values of a parsed TOML mapping (``{section: {key: value}}``) applied.

    Tables (``env.reward``, ``env.scenario_kwargs``, ``env.camera``) merge key by key. Unknown
    sections or keys raise :class:`ConfigError` naming them and ``source``.
    """
    top = set(SECTIONS) | {"preset"}
    extra = set(raw) - top
    if extra:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(sorted(extra))}; "
                          f"allowed: {', '.join(sorted(top))}")
    changes: dict[str, Any] = {}
    for name in SECTIONS:
        if name not in raw:
            continue
        values = raw[name]
        section = getattr(cfg, name)
        if not isinstance(values, Mapping):
            raise ConfigError(f"{source}: {name} must be a table ([{name}])")
        known = {f.name: f for f in fields(section)}
        unknown = set(values) - set(known)
        if unknown:
            raise ConfigError(
                f"{source}: unknown key(s) {', '.join(f'{name}.{k}' for k in sorted(unknown))};"
                f" allowed: {', '.join(sorted(known))}")
        new = {}
        for k, v in values.items():
            if isinstance(v, _Whole):
                v = dict(v)
            elif known[k].metadata["kind"] in ("table", "section") and isinstance(v, Mapping):
                v = {**getattr(section, k), **v}
            new[k] = v
        try:
            changes[name] = replace(section, **new)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None
    if "preset" in raw:
        changes["preset"] = raw["preset"]
    try:
        return replace(cfg, **changes)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML config file, with a clear error when it is missing or malformed."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(f"config file {str(path)!r} is a directory; pass a TOML file") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"config file {str(path)!r} is not UTF-8 text (byte {e.start}); "
                          "TOML files are UTF-8") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {str(path)!r} is not valid TOML: {e}") from None


def parse_assignment(text: str) -> dict[str, Any]:
    """``"ppo.lr=1e-4"`` -> ``{"ppo": {"lr": 1e-4}}``. The value is read as TOML (numbers,
    booleans, quoted strings, inline tables); anything else is taken as a bare string."""
    key, sep, value = text.partition("=")
    parts = key.strip().split(".")
    if not sep or len(parts) < 2 or not all(parts):
        raise ConfigError(f"--set {text!r} must look like SECTION.KEY=VALUE, e.g. ppo.lr=1e-4")
    try:
        parsed: Any = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
        if parsed.lower() in ("true", "false"):  # Python's True / False: meant as booleans
            parsed = parsed.lower() == "true"
    out: dict[str, Any] = {}
    node = out
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = parsed
    return out


def merge(a: Mapping[str, Any], b: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge of two nested mappings, ``b`` winning."""
    out = dict(a)
    for k, v in b.items():
        out[k] = merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k),
                                                                            Mapping) else v
    return out


def resolve(preset_name: str = "default", config_file: str | Path | None = None,
            overrides: Mapping[str, Any] | None = None,
            base: TrainConfig | None = None) -> TrainConfig:
    """Layer ``preset < config_file < overrides`` (or ``base`` instead of the preset, for
    ``--resume``). A ``preset`` key in the file picks the preset when ``preset_name`` is None.
    """
    file_raw = load_toml(config_file) if config_file is not None else {}
    if base is None:
        name = preset_name if preset_name is not None else file_raw.get("preset", "default")
        base = preset(name)
        file_raw = {k: v for k, v in file_raw.items() if k != "preset"}
        base = replace(base, preset=name)
    cfg = apply(base, file_raw, str(config_file)) if file_raw else base
    if overrides:
        cfg = apply(cfg, overrides, "command line")
    return cfg


# --------------------------------------------------------------------------- save / load


def to_dict(cfg: TrainConfig) -> dict[str, Any]:
    """A TOML-ready dict: None becomes ``"none"``."""
    def clean(d: dict[str, Any]) -> dict[str, Any]:
        return {k: (NONE if v is None else v) for k, v in d.items()}

    raw = asdict(cfg)
    return {"preset": raw["preset"], **{s: clean(raw[s]) for s in SECTIONS}}


def dumps(cfg: TrainConfig) -> str:
    """The resolved config as TOML text."""
    return tomli_w.dumps(to_dict(cfg))


def save(cfg: TrainConfig, path: str | Path) -> None:
    """Write the resolved config to ``path`` (normally ``<run_dir>/config.toml``)."""
    Path(path).write_text(dumps(cfg))


def load(path: str | Path) -> TrainConfig:
    """Read a resolved config back. Every key is present, so the preset only supplies the
    dataclass shape; the result equals the config that was saved."""
    return _resolved(load_toml(path), str(path))


def loads(text: str, source: str = "config_toml") -> TrainConfig:
    """:func:`load` for TOML text (a checkpoint's ``config_toml``)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source} is not valid TOML: {e}") from None
    return _resolved(raw, source)


# Keys a saved config may lack because it predates them, and the value it was run with.
_PREDATES = {"ppo": {"encoder": "stacked", "segment_steps": 0, "memory": 0}}


def _resolved(raw: dict[str, Any], path: str) -> TrainConfig:
    name = raw.get("preset", "default")
    for section, missing in _PREDATES.items():
        if isinstance(raw.get(section), Mapping):
            raw = {**raw, section: {**missing, **raw[section]}}
    # A saved table is complete: wrap it so apply() replaces the preset's instead of merging.
    whole = {s: {k: _Whole(v) if isinstance(v, Mapping) else v for k, v in raw[s].items()}
             for s in SECTIONS if isinstance(raw.get(s), Mapping)}
    return apply(preset(name), {**raw, **whole}, str(path))


class _Whole(dict):
    """A table that replaces the preset's table instead of merging into it."""


def policy_options(ppo: PPOConfig) -> dict[str, Any]:
    """The ``actors.PolicyConfig`` fields of a PPO section: what builds its network."""
    return {"learn_std": ppo.learn_std, "init_log_std": ppo.init_log_std,
            "encoder": ppo.encoder, "frame_features": ppo.frame_features,
            "memory": ppo.memory}


_SECTION_CLASSES = {"ppo": PPOConfig, "rollout": RolloutConfig, "env": EnvSection,
                    "run": RunConfig}


def help_text(section: str, key: str) -> str:
    """The help of a field with its allowed values (used by ``--help``); ``section`` is a
    config section or ``env.reward`` / ``env.camera``."""
    if section.startswith("env."):
        f = {f.name: f for f in fields(section_class(section[4:]))}[key]
        return f"{f.metadata['help']} ({_section_allowed(f)}; envsim checks the range)"
    f = {f.name: f for f in fields(_SECTION_CLASSES[section])}[key]
    return f"{f.metadata['help']} ({_allowed(f.metadata)})"


def all_keys() -> list[tuple[str, str]]:
    """``(SECTION.KEY, help)`` of every config key, ``env.reward.*`` and ``env.camera.*``
    included (``--list-keys``)."""
    out = []
    for name, cls in _SECTION_CLASSES.items():
        for f in fields(cls):
            if f.metadata["kind"] == "section":
                sub = f"env.{f.name}"
                out += [(f"{sub}.{g.name}", help_text(sub, g.name))
                        for g in fields(section_class(f.name))]
            else:
                out.append((f"{name}.{f.name}", help_text(name, f.name)))
    return out
