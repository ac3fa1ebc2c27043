"""glibc malloc settings that keep freed memory in the process instead of returning it, up to
a limit.

Each PPO update allocates the same large tensors again (depth frames in metres, minibatch
gathers, the encoder's activations). glibc serves blocks above its mmap threshold (at most
32 MiB, adjusted at run time) with ``mmap`` and hands them back with ``munmap`` on free, and it
trims the heap's top above 128 KiB: the next update then faults every page in again, zeroed by
the kernel. On 2 cores that was a third of the learner's CPU time (``BENCHMARKS.md``, "Memory
churn"). With the thresholds raised, freed blocks stay on glibc's free lists and are reused.

Not all of them: updates of varying size fragment the main heap, which then holds several
times what an update uses (5.5 GB resident, nearly all free, for ~1 GB in use at the peak;
``BENCHMARKS.md``, "Learner resident memory"). The learner calls :func:`release_free_memory`
after each update: with ``DEPTHSWARM_MALLOC_KEEP_MB`` set, ``malloc_trim`` gives the free
pages back once the resident memory exceeds what is in use by more than that many MiB. It is
unset (never) by default:
every such trim refaults the next updates' working set (about 150,000 faults per update with
3 GiB, against 300 untrimmed).

Every process of a run applies the settings: the learner calls :func:`tune_allocator` at
start; the Ray actors and validation tasks get :func:`allocator_env` in their ``runtime_env``
(glibc reads ``MALLOC_*_`` at process start); spawned evaluation workers inherit the
variables that :func:`tune_allocator` exports. ``DEPTHSWARM_MALLOC=off`` leaves the allocator
as it is (and :func:`release_free_memory` does nothing); so does a preloaded tcmalloc or
jemalloc, or a non-glibc C library.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import platform
import resource

SWITCH = "DEPTHSWARM_MALLOC"
ON, OFF = "glibc", "off"

# mallopt parameter numbers (glibc's malloc.h)
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
GiB, MiB = 1 << 30, 1 << 20
SETTINGS = {  # mallopt parameter: (its environment variable, value)
    _M_MMAP_THRESHOLD: ("MALLOC_MMAP_THRESHOLD_", 1 * GiB),  # blocks below it come from the heap
    _M_TRIM_THRESHOLD: ("MALLOC_TRIM_THRESHOLD_", 1 * GiB),  # free top kept up to this much
    _M_TOP_PAD: ("MALLOC_TOP_PAD_", 256 * MiB),  # each heap extension asks for this much more
}


def enabled(environ: os._Environ | dict | None = None) -> bool:
    """Whether the settings apply: ``DEPTHSWARM_MALLOC`` is unset or ``glibc``, the C library
    is glibc, and no other allocator is preloaded. Any other value of the switch raises."""
    env = os.environ if environ is None else environ
    value = env.get(SWITCH, ON).strip().lower() or ON
    if value not in (ON, OFF):
        raise ValueError(f"{SWITCH}={env.get(SWITCH)!r} is invalid; allowed: {ON} | {OFF}")
    if value == OFF:
        return False
    preload = env.get("LD_PRELOAD", "")
    if "tcmalloc" in preload or "jemalloc" in preload or "mimalloc" in preload:
        return False
    return platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"


def allocator_env(environ: os._Environ | dict | None = None) -> dict[str, str]:
    """The ``MALLOC_*_`` variables for a child process (empty when :func:`enabled` is false);
    a value the user has set is kept."""
    env = os.environ if environ is None else environ
    if not enabled(env):
        return {}
    return {name: env.get(name, str(value)) for name, value in SETTINGS.values()}


_tuned = False  # tune_allocator() has applied the settings to this process


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def tune_allocator() -> dict[str, str]:
    """Apply the settings to this process with ``mallopt`` and export them to its children.

    Returns the variables set (empty when :func:`enabled` is false). Idempotent."""
    global _tuned
    wanted = allocator_env()
    if not wanted:
        return {}
    libc = _libc()
    for param, (name, _) in SETTINGS.items():
        if libc.mallopt(param, int(wanted[name])) != 1:
            raise OSError(f"mallopt({name.strip('_')}={wanted[name]}) was refused by glibc; "
                          f"set {SWITCH}={OFF} to run without it")
    os.environ.update(wanted)
    _tuned = True
    return wanted


class _MallInfo2(ctypes.Structure):
    _fields_ = [(k, ctypes.c_size_t) for k in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]


KEEP_SWITCH = "DEPTHSWARM_MALLOC_KEEP_MB"  # resident free MiB kept after an update; unset: all


def keep_free(environ: os._Environ | dict | None = None) -> int | None:
    """The bytes of free resident memory :func:`release_free_memory` keeps, from
    ``DEPTHSWARM_MALLOC_KEEP_MB`` (unset or empty: None, keep all); other values raise."""
    env = os.environ if environ is None else environ
    raw = env.get(KEEP_SWITCH, "").strip()
    if not raw:
        return None
    try:
        mb = float(raw)
    except ValueError:
        mb = float("nan")
    if not math.isfinite(mb) or mb < 0:
        raise ValueError(f"{KEEP_SWITCH}={raw!r} is invalid; allowed: a number of MiB >= 0, "
                         "or unset to keep all free memory")
    return int(mb * MiB)


def in_use_bytes() -> int | None:
    """Bytes glibc has handed out and not yet been given back (``mallinfo2``, every arena);
    None before glibc 2.33, which has no ``mallinfo2``."""
    f = getattr(_libc(), "mallinfo2", None)
    if f is None:
        return None
    f.restype = _MallInfo2
    m = f()
    return int(m.uordblks + m.hblkhd)


def release_free_memory(keep: int | None = None) -> float:
    """Give glibc's free pages back to the kernel (``malloc_trim``) when this process's own
    resident memory exceeds what it has in use by more than ``keep`` bytes (default
    :func:`keep_free`, from ``DEPTHSWARM_MALLOC_KEEP_MB``; None or negative: never); only in
    a process that :func:`tune_allocator` tuned.

    Returns the MiB of resident memory released (0 when nothing was done)."""
    keep = keep_free() if keep is None else keep
    if not _tuned or keep is None or keep < 0:
        return 0.0
    before, in_use = rss_mb(), in_use_bytes()
    if in_use is None or before * MiB - in_use <= keep:
        return 0.0
    _libc().malloc_trim(0)
    return max(before - rss_mb(), 0.0)


class ProcessCounters:
    """This process's CPU seconds (user, system), page faults, Python's full garbage
    collections and the objects they freed, as the change since the previous :meth:`delta`,
    and its own resident memory (the run's per-update ``proc/*`` metrics)."""

    def __init__(self) -> None:
        self._last = self._read()

    @staticmethod
    def _read() -> tuple[float, float, int, int, int, int]:
        r = resource.getrusage(resource.RUSAGE_SELF)
        full = gc.get_stats()[-1]  # the oldest generation: a full collection
        return (r.ru_utime, r.ru_stime, r.ru_minflt, r.ru_majflt, full["collections"],
                full["collected"])

    def delta(self) -> dict[str, float]:
        now = self._read()
        user, sys_, minflt, majflt, gcs, freed = (
            a - b for a, b in zip(now, self._last, strict=True))
        self._last = now
        return {"proc/cpu_user_s": user, "proc/cpu_sys_s": sys_,
                "proc/page_faults": float(minflt + majflt), "proc/rss_mb": rss_mb(),
                "proc/gc_full": float(gcs), "proc/gc_full_freed": float(freed)}


def rss_mb() -> float:
    """This process's own resident memory in MiB: resident less shared pages (``RssAnon``:
    not the libraries, nor Ray's object store mapped in); 0 where ``/proc`` has none."""
    try:
        with open("/proc/self/statm") as f:
            fields = f.read().split()
        pages = int(fields[1]) - int(fields[2])
    except (OSError, IndexError, ValueError):
        return 0.0
    return pages * os.sysconf("SC_PAGE_SIZE") / MiB
