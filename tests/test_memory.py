"""The allocator settings (actors.memory): in effect in every process of a run, off on request,
and without effect on what an update computes; the learner's reused buffers likewise."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from actors import memory

ROOT = Path(__file__).resolve().parent.parent
glibc = pytest.mark.skipif(not memory.enabled({}), reason="glibc malloc only")


def refaults(mib: int = 64) -> int:
    """Page faults of allocating, filling and freeing ``mib`` MiB a second time: ~0 when freed
    memory stays in the process, ``mib * 256`` when glibc gives it back and maps it again."""
    import ctypes
    import resource

    # glibc's malloc itself: numpy would ask the kernel for huge pages, which fault fewer times
    libc = ctypes.CDLL(None)
    libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]

    def fill_and_free() -> None:
        p = libc.malloc(mib << 20)
        assert p, "malloc failed"
        ctypes.memset(p, 1, mib << 20)
        libc.free(p)

    fill_and_free()
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    fill_and_free()
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0


def run_child(code: str, env: dict[str, str]) -> str:
    """``code``'s last line of output, run in a fresh Python with ``env`` and none of the
    ``MALLOC_*`` variables this process may have exported (a learner run in-process does)."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         env={**base, "PYTHONPATH": str(ROOT), **env}, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip().splitlines()[-1]


def test_switch_values():
    assert memory.enabled({}) == (sys.platform == "linux")
    assert memory.enabled({memory.SWITCH: "glibc"}) == memory.enabled({})
    assert not memory.enabled({memory.SWITCH: "off"})
    assert not memory.enabled({memory.SWITCH: " OFF "})
    assert not memory.enabled({"LD_PRELOAD": "/usr/lib/libtcmalloc_minimal.so.4"})
    with pytest.raises(ValueError, match=r"DEPTHSWARM_MALLOC='tcmalloc' is invalid; allowed: "
                                         r"glibc \| off"):
        memory.enabled({memory.SWITCH: "tcmalloc"})


@glibc
def test_allocator_env_keeps_the_users_values():
    env = memory.allocator_env({"MALLOC_TOP_PAD_": "1048576"})
    assert env == {"MALLOC_MMAP_THRESHOLD_": str(1 << 30), "MALLOC_TRIM_THRESHOLD_": str(1 << 30),
                   "MALLOC_TOP_PAD_": "1048576"}
    assert memory.allocator_env({memory.SWITCH: "off"}) == {}


@glibc
def test_actor_env_vars_carry_the_settings(monkeypatch):
    from learner import config as C
    from learner.main import actor_env_vars

    monkeypatch.delenv(memory.SWITCH, raising=False)
    for name, _ in memory.SETTINGS.values():
        monkeypatch.delenv(name, raising=False)
    assert actor_env_vars(C.default()).items() >= memory.allocator_env().items()
    monkeypatch.setenv(memory.SWITCH, "off")
    assert not any(k.startswith("MALLOC_") for k in actor_env_vars(C.default()))


@glibc
def test_settings_keep_freed_memory_in_the_process():
    """Measured in fresh processes: glibc maps a 64 MiB block afresh after each free, unless
    tune_allocator (the learner) or the exported variables (a child) say otherwise."""
    code = ("from tests.test_memory import refaults; from actors.memory import tune_allocator; "
            "import os; tune_allocator() if os.environ.get('TUNE') else None; print(refaults())")
    off = {memory.SWITCH: "off"}
    assert int(run_child(code, off)) > 10_000  # 16384 pages of 4 KiB
    assert int(run_child(code, {"TUNE": "1"})) < 1_000
    assert int(run_child(code, memory.allocator_env())) < 1_000  # what a child inherits


@glibc
@pytest.mark.slow
def test_ray_actors_get_the_settings(monkeypatch):
    """A real Ray worker started with the rollout actors' environment keeps freed memory."""
    import ray

    from learner import config as C
    from learner.main import actor_env_vars

    monkeypatch.delenv(memory.SWITCH, raising=False)
    for name, _ in memory.SETTINGS.values():  # the raylet must not inherit them from here
        monkeypatch.delenv(name, raising=False)
    env = actor_env_vars(C.default())
    plain_env = {k: v for k, v in env.items() if not k.startswith("MALLOC_")}
    assert plain_env != env
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers lack tests/
    ray.init(num_cpus=1, include_dashboard=False, logging_level="ERROR")
    try:
        f = ray.remote(num_cpus=1)(refaults)
        tuned = ray.get(f.options(runtime_env={"env_vars": env}).remote())
        plain = ray.get(f.options(runtime_env={"env_vars": plain_env}).remote())
    finally:
        ray.shutdown()
    assert tuned < 1_000
    assert plain > 10_000


UPDATES = r"""
import json, os, torch
torch.set_num_threads(1)
from actors import memory
tuned = bool(memory.tune_allocator())
released, _release = [], memory.release_free_memory
memory.release_free_memory = lambda keep=None: released.append(_release(keep)) or released[-1]
import envsim
from actors import RolloutWorker, TrajectoryBatch
from learner import config as C
from learner.learner import Learner
cfg = C.default()
env_cfg, _ = C.build_env(cfg.env)
w = RolloutWorker(0, env_cfg, "square", n_envs=1, fragment_steps=24, seed=3,
                  policy_config=C.policy_options(cfg.ppo))
bs = [TrajectoryBatch.from_bytes(w.collect_bytes()) for _ in range(3)]
w.close()
import dataclasses
ppo = dataclasses.replace(cfg.ppo, update_agent_steps=32, minibatches=2, epochs=2,
                          segment_steps=8, target_kl=None)
learner = Learner(env_cfg.camera.spec, ppo, seed=0)
losses = [learner.train(part)["losses/total"] for part in (bs, bs[:1], bs)]
print(json.dumps({"tuned": tuned, "losses": losses, "released": released}))
"""


@glibc
def test_the_allocator_settings_change_no_loss():
    """The same batches give bit-identical losses with and without the settings, and with
    the free memory given back after every update (one thread, so the arithmetic's order is
    fixed)."""
    on = json.loads(run_child(UPDATES, {}))
    off = json.loads(run_child(UPDATES, {memory.SWITCH: "off"}))
    trimmed = json.loads(run_child(UPDATES, {"DEPTHSWARM_MALLOC_KEEP_MB": "0"}))
    assert on["tuned"] and not off["tuned"] and trimmed["tuned"]
    assert on["losses"] == off["losses"] == trimmed["losses"]
    assert len(set(on["losses"])) == 3
    # every update ends in release_free_memory; these small ones keep what they freed, unless
    # nothing may be kept; untuned, it does nothing
    assert len(on["released"]) == len(off["released"]) == len(trimmed["released"]) == 3
    assert on["released"] == off["released"] == [0.0] * 3
    assert sum(trimmed["released"]) > 0


RELEASE = r"""
import ctypes, json, os
from actors import memory
if os.environ.get("TUNE"):
    memory.tune_allocator()
libc = ctypes.CDLL(None)
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
start = memory.rss_mb()
blocks = []
for _ in range(64):  # 256 MiB in 4 MiB blocks, each followed by a small one that stays
    blocks.append(libc.malloc(4 << 20))
    ctypes.memset(blocks[-1], 1, 4 << 20)
    libc.malloc(64)
for p in blocks:
    libc.free(p)
freed = memory.rss_mb()
kept = memory.release_free_memory(1 << 30)
after_kept = memory.rss_mb()
released = memory.release_free_memory(64 << 20)
print(json.dumps({"start": start, "freed": freed, "kept": kept, "after_kept": after_kept,
                  "released": released, "end": memory.rss_mb()}))
"""


@glibc
def test_the_keep_limit_is_read_and_checked():
    assert memory.keep_free({}) is None and memory.keep_free({memory.KEEP_SWITCH: " "}) is None
    assert memory.keep_free({memory.KEEP_SWITCH: "3072"}) == 3 * memory.GiB
    for bad in ("-1", "lots", "nan"):
        with pytest.raises(ValueError, match="DEPTHSWARM_MALLOC_KEEP_MB.*MiB >= 0"):
            memory.keep_free({memory.KEEP_SWITCH: bad})


def test_release_free_memory_keeps_at_most_the_limit():
    """A tuned process keeps 256 MiB of freed blocks resident under a 1 GiB limit and gives
    them back under a 64 MiB one; an untuned one (glibc unmaps such blocks itself) is left
    alone."""
    tuned = json.loads(run_child(RELEASE, {"TUNE": "1"}))
    assert tuned["freed"] - tuned["start"] > 200  # the freed blocks stay resident ...
    assert tuned["kept"] == 0 and tuned["after_kept"] >= tuned["freed"] - 1  # ... below 1 GiB
    assert tuned["released"] > 200 and tuned["end"] < tuned["freed"] - 200
    off = json.loads(run_child(RELEASE, {memory.SWITCH: "off"}))
    assert off["freed"] - off["start"] < 50
    assert off["kept"] == off["released"] == 0


def test_reused_buffers_change_no_loss(batches_for_reuse):
    """Updates of different sizes through the learner's reused frame and gather buffers train
    exactly as with fresh buffers every update."""
    import envsim
    from learner import config as C
    from learner.learner import Learner

    torch.set_num_threads(1)
    ppo = C.PPOConfig(update_agent_steps=32, minibatches=2, epochs=2, segment_steps=4,
                      encoder="per_frame", frame_features=16)
    reused = Learner(envsim.CameraConfig().spec, ppo, seed=0)
    fresh = Learner(envsim.CameraConfig().spec, ppo, seed=0)
    bs = batches_for_reuse
    for part in (bs, bs[:1], bs[1:], bs):
        fresh._frames_buf = fresh._gather_buf = None
        a, b = reused.train(part), fresh.train(part)
        assert a["losses/total"] == b["losses/total"]
    assert reused._frames_buf is not None
    for p, q in zip(reused.net.parameters(), fresh.net.parameters(), strict=True):
        assert torch.equal(p, q)


@pytest.fixture(scope="module")
def batches_for_reuse(staged_scene):
    import envsim
    from actors import RolloutWorker, TrajectoryBatch

    cfg = envsim.EnvConfig(max_steps=9, collision_ends="agent")
    w = RolloutWorker(0, cfg, staged_scene, n_envs=1, fragment_steps=6, seed=0,
                      policy_config={"encoder": "per_frame", "frame_features": 16})
    try:
        return [TrajectoryBatch.from_bytes(w.collect_bytes()) for _ in range(3)]
    finally:
        w.close()


def test_process_counters_see_page_faults():
    import mmap

    c = memory.ProcessCounters()
    with mmap.mmap(-1, 8 << 20) as m:  # fresh pages, whatever the allocator keeps
        for i in range(0, len(m), mmap.PAGESIZE):
            m[i] = 1
    d = c.delta()
    assert set(d) == {"proc/cpu_user_s", "proc/cpu_sys_s", "proc/page_faults", "proc/rss_mb",
                      "proc/gc_full", "proc/gc_full_freed"}
    assert d["proc/page_faults"] > 0 and d["proc/rss_mb"] > 0
    assert c.delta()["proc/page_faults"] < d["proc/page_faults"]


def test_process_counters_count_full_collections():
    import gc

    c = memory.ProcessCounters()
    for _ in range(3):
        a: list = []
        a.append(a)  # a cycle only a collection frees
        del a
        gc.collect()
    d = c.delta()
    assert d["proc/gc_full"] == 3 and d["proc/gc_full_freed"] >= 3
    assert c.delta()["proc/gc_full"] == 0


TB_LOG = """
import ctypes, json, sys, tempfile
from pathlib import Path
from actors.memory import rss_mb, tune_allocator
tune_allocator()
from learner import config as C
from learner.rundir import REQUIRED_METRICS, RunDir
libc = ctypes.CDLL(None)
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
run = RunDir(Path(tempfile.mkdtemp()) / "run")
run.create(C.default())
run.open_tensorboard()
row = {**{k: 0.0 for k in REQUIRED_METRICS}, **{f"losses/x{i}": float(i) for i in range(150)}}
run.log({**row, "update": 0})  # imports and first allocations before the measurement
ps = [libc.malloc(16 << 20) for _ in range(16)]  # 256 MiB touched, then free but resident
for p in ps:
    ctypes.memset(p, 1, 16 << 20)
for p in ps:
    libc.free(p)
before = rss_mb()
for u in range(1, 101):
    run.log({**row, "update": u})
run.close()
print(json.dumps({"before": before, "after": rss_mb()}))
"""


@glibc
def test_tensorboard_logging_leaves_the_free_heap_resident():
    """100 metrics rows of ~160 numbers (what 100 updates log): protobuf frees few enough
    messages that its malloc_trim(0), every 10,000 frees, never runs, so the 256 MiB of free
    heap the updates keep stays resident."""
    out = json.loads(run_child(TB_LOG, {}))
    assert out["after"] > out["before"] - 64, out
