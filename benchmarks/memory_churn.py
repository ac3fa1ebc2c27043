"""Memory churn of the PPO update: samples/s, CPU split and page faults per update, the
default against ``DEPTHSWARM_MALLOC=off`` (``--baseline malloc-off``) or against a commit
(``--baseline ref --ref REV``, run from a temporary git worktree with the same Python).

Each variant runs in its own process (glibc's settings are per process): one fragment of the
default preset's camera rig is collected from a real in-process ``RolloutWorker`` and decoded
again and again until the update holds ``--samples`` rows; the learner is restored to the same
state before every update, so each update does the same work. The numbers are the means over
the last half of ``--updates`` updates (the first ones grow the heap), from ``getrusage``
(user and system CPU, minor + major page faults) and ``/proc/self/statm`` (resident memory).
``--rounds`` interleaves the variants (A B A B ...), since a shared machine's speed drifts.

``--vary F`` reproduces a run's pattern instead: each update's rows are drawn (``--seed``) from
(1 - F)..(1 + F) x ``--samples``, as whole fragments of 16-128 steps decoded afresh, and the
report is the resident memory per update (first, max, last-half median and slope, the peak
within an update) beside the faults and CPU split, one row per variant; ``--variant
NAME=VAR=VALUE,...`` adds this checkout with other environment variables (``MALLOC_ARENA_MAX``,
``DEPTHSWARM_MALLOC_KEEP_MB`` for ``actors.memory.release_free_memory``,
``LEARNER_FRAME_BUCKET`` for ``Learner.frame_bucket``, ``LEARNER_WARM_UP`` for the rows of
``Learner.warm_up`` before the first update, ...).

    python benchmarks/memory_churn.py [--baseline malloc-off] [--updates 16] [--rounds 2]
    python benchmarks/memory_churn.py --baseline ref --ref HEAD~1 --no-append
    python benchmarks/memory_churn.py --samples 5000 --updates 24 --rounds 1 --vary 0.2 \
        --variant arena1=MALLOC_ARENA_MAX=1 --variant keep3072=DEPTHSWARM_MALLOC_KEEP_MB=3072
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import append_row, commit_worktree, machine  # noqa: E402

# What the child process runs (``ROOT`` on its path: this checkout or the baseline worktree).
CHILD = r"""
import copy, ctypes, json, os, random, resource, sys, tempfile, time
try:
    from actors import memory
    memory.tune_allocator()
except ImportError:  # a commit before actors.memory: glibc as it is
    pass
import envsim, torch
from actors import RolloutWorker, TrajectoryBatch
from learner import config as C
from learner.learner import Learner

samples, updates, seed = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[4])
vary = float(sys.argv[3])
MiB = 2**20
PAGE = os.sysconf("SC_PAGE_SIZE")
libc = ctypes.CDLL("libc.so.6")


class MallInfo2(ctypes.Structure):
    _fields_ = [(k, ctypes.c_size_t) for k in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]


libc.mallinfo2.restype = MallInfo2


def own_rss() -> float:  # resident less shared, as the run's proc/rss_mb
    with open("/proc/self/statm") as f:
        fields = f.read().split()
    return (int(fields[1]) - int(fields[2])) * PAGE / MiB


def status_kib(*names: str) -> dict:
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            k, _, v = line.partition(":")
            if k in names:
                out[k] = int(v.split()[0])
    return out


def reset_peak() -> None:  # VmHWM := VmRSS (proc(5), clear_refs)
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def peak_mb() -> float:  # the update's peak resident memory, less the file and shmem pages now
    s = status_kib("VmHWM", "RssFile", "RssShmem")
    return (s.get("VmHWM", 0) - s.get("RssFile", 0) - s.get("RssShmem", 0)) / 1024


def arenas() -> list:  # (arena, MiB obtained from the system) from malloc_info's XML
    import re
    with tempfile.NamedTemporaryFile("r", suffix=".xml") as tmp:
        libc.fopen.restype = ctypes.c_void_p
        libc.fopen.argtypes = [ctypes.c_char_p, ctypes.c_char_p]
        libc.fclose.argtypes = [ctypes.c_void_p]
        libc.malloc_info.argtypes = [ctypes.c_int, ctypes.c_void_p]
        fp = libc.fopen(tmp.name.encode(), b"w")
        libc.malloc_info(0, fp)
        libc.fclose(fp)
        xml = tmp.read()
    heaps = re.findall(r'<heap nr="(\d+)">(.*?)</heap>', xml, re.S)
    out = []
    for nr, body in heaps:
        cur = re.search(r'<system type="current" size="(\d+)"/>', body)
        out.append([int(nr), round(int(cur.group(1)) / MiB, 1) if cur else 0.0])
    return out


cfg = C.default()
env_cfg, _ = C.build_env(cfg.env)
threads = torch.get_num_threads()
w = RolloutWorker(0, env_cfg, "square", n_envs=2, fragment_steps=128, seed=0,
                  policy_config=C.policy_options(cfg.ppo))
torch.set_num_threads(threads)  # the worker pins its process to one thread
rng = random.Random(seed)
if vary > 0:
    # a pool of fragments of 16..128 steps (a run's updates are whole fragments of scenes of
    # different sizes), decoded afresh for every update as the trainer does
    pool, pool_rows = [], 0
    while pool_rows < 1.25 * samples * (1 + vary):
        w.fragment_steps = rng.randint(16, 128)
        pool.append(w.collect_bytes())
        pool_rows += TrajectoryBatch.from_bytes(pool[-1]).n_rows
else:
    pool = [w.collect_bytes()]
w.close()
if vary > 0:
    def update_batches(i):
        target = round(samples * rng.uniform(1 - vary, 1 + vary))
        order = rng.sample(range(len(pool)), len(pool))
        out = []
        for j in order:
            if sum(b.n_rows for b in out) >= target:
                break
            out.append(TrajectoryBatch.from_bytes(pool[j]))
        return out
else:
    batches = []
    while sum(b.n_rows for b in batches) < samples:
        batches.append(TrajectoryBatch.from_bytes(pool[0]))

    def update_batches(i):
        # a run's updates differ a little in size (whole fragments, some with context
        # frames): every third update drops one and the next one adds it back
        return (batches[:-1] if i % 3 == 1 else batches + batches[:1] if i % 3 == 2
                else batches)
learner = Learner(env_cfg.camera.spec, cfg.ppo, seed=0)
if os.environ.get("LEARNER_FRAME_BUCKET"):  # a variant's encoder bucket (1: none)
    learner.frame_bucket = int(os.environ["LEARNER_FRAME_BUCKET"])
if os.environ.get("LEARNER_WARM_UP"):  # rows of Learner.warm_up before the first update
    learner.warm_up(int(os.environ["LEARNER_WARM_UP"]), 128)
learner.train([TrajectoryBatch.from_bytes(pool[0])])
state = copy.deepcopy(learner.state_dict())
rows, last = [], None
for i in range(updates):
    learner.load_state_dict(state)
    part = update_batches(i)
    reset_peak()
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    m = learner.train(part)
    r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    last = part  # the trainer keeps the last update's batches until the next one's end
    mi = libc.mallinfo2()
    rows.append({"wall_s": t1 - t0, "user_s": r1.ru_utime - r0.ru_utime,
                 "sys_s": r1.ru_stime - r0.ru_stime,
                 "faults": (r1.ru_minflt + r1.ru_majflt) - (r0.ru_minflt + r0.ru_majflt),
                 "rows": m["learner/samples"],
                 "samples": m["learner/samples"] * m["policy/epochs_run"],
                 "loss": m["losses/total"], "rss_mb": own_rss(), "peak_mb": peak_mb(),
                 "heap_mb": (mi.arena + mi.hblkhd) / MiB, "free_mb": mi.fordblks / MiB})
    print(json.dumps({"update": i + 1, **{k: round(v, 3) for k, v in rows[-1].items()}}),
          file=sys.stderr, flush=True)
print(json.dumps({"rows": rows, "rss_mb": own_rss(), "threads": threads,
                  "arenas": arenas()}))
"""


def measure(root: Path, env_extra: dict[str, str], samples: int, updates: int,
            vary: float = 0.0, seed: int = 0, log: Path | None = None) -> dict:
    """One variant in a fresh process: the means over the last half of the updates, and its
    resident memory per update (``rss_*``: after each update, as the run's ``proc/rss_mb``;
    ``peak_mb``: the largest within an update)."""
    env = {**os.environ, "PYTHONPATH": str(root), **env_extra}
    with (open(log, "w+") if log is not None else tempfile.TemporaryFile("w+")) as err:
        out = subprocess.run([sys.executable, "-c", CHILD, str(samples), str(updates),
                              str(vary), str(seed)], cwd=root, env=env, stdout=subprocess.PIPE,
                             stderr=err, text=True)  # the per-update lines, as they come
        err.seek(0)
        tail = err.read()[-4000:]
    if out.returncode != 0:
        raise SystemExit(f"measurement failed in {root}:\n{tail}")
    res = json.loads(out.stdout.strip().splitlines()[-1])
    every, rows = res["rows"], res["rows"][len(res["rows"]) // 2:]
    mean = {k: sum(r[k] for r in rows) / len(rows) for k in rows[0]}
    rss = [r["rss_mb"] for r in rows]
    return {"samples_per_s": sum(r["samples"] for r in rows) / sum(r["wall_s"] for r in rows),
            "user_s": mean["user_s"], "sys_s": mean["sys_s"], "faults": mean["faults"],
            "rss_mb": res["rss_mb"], "threads": res["threads"],
            "rss_first": every[0]["rss_mb"], "rss_max": max(r["rss_mb"] for r in every),
            "rss_median": statistics.median(rss), "rss_slope": slope(rss),
            "peak_mb": max(r["peak_mb"] for r in every),
            "rows_min": min(r["rows"] for r in every), "rows_max": max(r["rows"] for r in every),
            "arenas": len(res["arenas"]), "losses": [r["loss"] for r in every]}


def slope(ys: list[float]) -> float:
    """Least-squares slope of ``ys`` against their index (MiB per update)."""
    n = len(ys)
    if n < 2:
        return 0.0
    xm, ym = (n - 1) / 2, sum(ys) / n
    return (sum((i - xm) * (y - ym) for i, y in enumerate(ys))
            / sum((i - xm) ** 2 for i in range(n)))


def average(runs: list[dict]) -> dict:
    return {k: (sum(r[k] for r in runs) / len(runs) if k != "losses" else runs[-1][k])
            for k in runs[0]}


def parse_variant(text: str) -> tuple[str, dict[str, str]]:
    """``NAME=VAR=VALUE[,VAR=VALUE...]`` (``NAME=`` alone: no variables) -> (NAME, env)."""
    name, sep, spec = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"--variant {text!r}: expected NAME=VAR=VALUE,...")
    env = {}
    for item in filter(None, spec.split(",")):
        k, sep, v = item.partition("=")
        if not sep:
            raise argparse.ArgumentTypeError(f"--variant {text!r}: {item!r} is not VAR=VALUE")
        env[k] = v
    return name, env


def resident_table(a: argparse.Namespace, results: list[tuple[str, dict]], stamp) -> None:
    """Print, and unless ``--no-append`` record, one row per variant of a ``--vary`` run."""
    for name, r in results:
        total = r["user_s"] + r["sys_s"]
        print(f"{name:>28}: RSS MiB first {r['rss_first']:.0f}, max {r['rss_max']:.0f}, "
              f"last-half median {r['rss_median']:.0f} (slope {r['rss_slope']:+.1f}/update); "
              f"peak in an update {r['peak_mb']:.0f}; {r['faults']:.0f} page faults, system "
              f"{100 * r['sys_s'] / total:.1f} % per update; {r['samples_per_s']:.0f} "
              f"samples/s; {r['arenas']:.0f} arenas")
    ref = results[0][1]["losses"]
    same = [name for name, r in results if r["losses"] == ref]
    print(f"losses identical to {results[0][0]}'s: {', '.join(same)}")
    if a.no_append:
        return
    for name, r in results:
        frac = 100 * r["sys_s"] / (r["user_s"] + r["sys_s"])
        append_row(
            RESIDENT_SECTION,
            ["rows per update (seed)", "updates", "variant", "threads",
             "RSS MiB: first / max / last-half median", "slope MiB/update (last half)",
             "peak in an update MiB", "faults per update", "system CPU", "samples/s (loaded)",
             "machine"],
            [f"{r['rows_min']:.0f}-{r['rows_max']:.0f} ({a.seed})", str(a.updates), name,
             f"{r['threads']:.0f}",
             f"{r['rss_first']:.0f} / {r['rss_max']:.0f} / {r['rss_median']:.0f}",
             f"{r['rss_slope']:+.1f}", f"{r['peak_mb']:.0f}", f"{r['faults']:.0f}",
             f"{frac:.1f} %", f"{r['samples_per_s']:.0f}", machine()],
            ("python benchmarks/memory_churn.py " + " ".join(sys.argv[1:])).strip(), when=stamp)


RESIDENT_SECTION = "Learner resident memory over updates of varying size (learner, CPU)"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", choices=("malloc-off", "ref", "none"), default="malloc-off")
    p.add_argument("--ref", default="HEAD", help="the baseline commit of --baseline ref")
    p.add_argument("--samples", type=int, default=4096, help="rows per update (the default's)")
    p.add_argument("--updates", type=int, default=16, help="updates per process")
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds of the variants")
    p.add_argument("--vary", type=float, default=0.0,
                   help="draw each update's rows from (1 -+ VARY) x --samples, from a pool of "
                        "fragments decoded afresh per update (0: the same update again)")
    p.add_argument("--seed", type=int, default=0, help="the draw of --vary")
    p.add_argument("--variant", type=parse_variant, action="append", default=[],
                   metavar="NAME=VAR=VALUE,...",
                   help="another variant: this checkout with these environment variables")
    p.add_argument("--skip-default", action="store_true",
                   help="measure only the baseline and the --variant ones")
    p.add_argument("--log-dir", type=Path, help="write each process's per-update lines here")
    p.add_argument("--no-append", action="store_true", help="do not write BENCHMARKS.md")
    a = p.parse_args()
    stamp = datetime.datetime.now()
    with contextlib.ExitStack() as stack:
        variants = [] if a.skip_default else [("default", ROOT, {})]
        if a.baseline == "malloc-off":
            tag = "DEPTHSWARM_MALLOC=off"
            variants.append((tag, ROOT, {"DEPTHSWARM_MALLOC": "off"}))
        elif a.baseline == "ref":
            tag, base_root = stack.enter_context(commit_worktree(a.ref))
            variants.append((tag, base_root, {}))
        variants += [(name, ROOT, env) for name, env in a.variant]
        if a.log_dir:
            a.log_dir.mkdir(parents=True, exist_ok=True)
        runs: dict[str, list[dict]] = {name: [] for name, _, _ in variants}
        for i in range(a.rounds):
            for name, root, env in variants:
                log = (a.log_dir / f"{name.replace('/', '_')}.{i + 1}.log" if a.log_dir
                       else None)
                runs[name].append(measure(root, env, a.samples, a.updates, a.vary, a.seed,
                                          log))
                r = runs[name][-1]
                print(f"round {i + 1}/{a.rounds}: {name} {r['samples_per_s']:.0f} samples/s, "
                      f"RSS max {r['rss_max']:.0f} MiB", file=sys.stderr, flush=True)
    results = [(name, average(rs)) for name, rs in runs.items()]
    if a.vary > 0 or a.variant or a.baseline == "none" or a.skip_default:
        resident_table(a, results, stamp)
        return
    (_, n), (tag, b) = results[0], results[1]
    ratio = n["samples_per_s"] / b["samples_per_s"]
    for name, r in (("default", n), (tag, b)):
        total = r["user_s"] + r["sys_s"]
        print(f"{name:>22}: {r['samples_per_s']:.0f} samples/s; per update user "
              f"{r['user_s']:.2f} s, system {r['sys_s']:.2f} s ({100 * r['sys_s'] / total:.1f} "
              f"%), {r['faults']:.0f} page faults; resident {r['rss_mb']:.0f} MiB")
    print(f"ratio default/{tag}: {ratio:.2f} ({a.rounds} interleaved rounds)")
    if not a.no_append:
        def cell(r: dict) -> str:
            frac = 100 * r["sys_s"] / (r["user_s"] + r["sys_s"])
            return (f"{r['samples_per_s']:.0f} / {frac:.1f} % / {r['faults']:.0f} / "
                    f"{r['rss_mb']:.0f}")

        append_row(
            "Memory churn of the PPO update (learner, CPU)",
            ["samples x updates x rounds", "baseline", "threads",
             "default: samples/s / system CPU / faults per update / RSS MiB",
             "baseline: samples/s / system CPU / faults per update / RSS MiB", "ratio",
             "machine"],
            [f"{a.samples} x {a.updates} x {a.rounds}", tag, str(n["threads"]), cell(n),
             cell(b), f"{ratio:.2f}", machine()],
            ("python benchmarks/memory_churn.py " + " ".join(sys.argv[1:])).strip(),
            when=stamp)


if __name__ == "__main__":
    main()
