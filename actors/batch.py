"""The TrajectoryBatch: one fragment of agent-steps from one actor, and its msgpack wire format.

Rows are the valid agent-steps, ordered slot-major then time (``slot = env_index * n_agents +
agent_index``). Depth travels once per row as the newest uint16 millimetre frame of the row's
observation; the learner rebuilds the 10-frame history with :func:`actors.rebuild_history` from
the frame sequence, the episode starts and the context frames (the older history of each slot
whose first row is not an episode start). A row needs a bootstrap value when it is not terminal
and either was truncated or is the last row of its slot in the fragment; ``boot_*`` carry the
observation after such a row and the acting policy's value of it. A policy with a recurrent
core (``memory`` = M > 0) also sends, per row, the state the robot acted from (``memory_in``,
zeros at an episode start), where the learner's replay of the core starts.

Wire format (version 1), msgpack only, never pickle::

    {"header": {"schema": "depthswarm.TrajectoryBatch", "version": 1, "actor_id": int,
                "policy_version": int, "n_agents": int, "envs": int, "height": int,
                "width": int, "history": int,
                "counts": {"rows": N, "contexts": C, "boots": B, "episodes": E}},
     "arrays": {name: [dtype str (numpy, explicit byte order), shape list, raw bytes]}}

A batch of a policy with a recurrent core adds the header key ``"memory": M`` (1..1024) and
the array ``"memory_in"`` (``<f4``, (N, M), values in [-1, 1], zero on episode-start rows);
without a core (M = 0) both are absent and the bytes are those of a batch from before the
core, which this decoder reads as M = 0.

:meth:`TrajectoryBatch.from_bytes` trusts nothing: every problem (not bytes, not msgpack, wrong
structure, schema, version, dtype, shape, size, limit, NaN/inf, inconsistent indices, unknown
keys; with ``depth_mm_range``, depth the configured sensor cannot write) raises
:class:`BatchFormatError` naming the field and what is allowed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import msgpack
import numpy as np

SCHEMA = "depthswarm.TrajectoryBatch"
VERSION = 1
SUPPORTED_VERSIONS = (1,)

# Limits a decoder enforces before trusting sizes (generous for real use, small enough that a
# hostile header cannot make the learner allocate without bound).
MAX_ROWS = 1_000_000
MAX_SIDE_PX = 2048
MAX_HISTORY = 64
MAX_ENVS = 4096
MAX_AGENTS = 1024
MAX_SLOTS = 65_536  # slots travel as uint16
MAX_WIRE_BYTES = 1 << 30
# Maps and arrays in one batch: a real one has ~70 (the top level, header, counts, and a list
# and a shape per array). Counted before msgpack builds anything, so a nested-container bomb
# costs constant memory.
MAX_CONTAINERS = 1024
MAX_CONTAINER_LEN = 64  # entries of one map or array (as unpackb's max_map/array_len)
MAX_ABS_ID = 1 << 62
MAX_MEMORY = 1024  # actors.policy.MAX_MEMORY: the largest recurrent state a row carries
# Physical bounds of every float array (generous multiples of the env's own limits: speeds of
# at most 1 m/s and pi/2 rad/s, arenas of at most 100 m with robots parked outside, rewards of
# +-15 per step, log-probabilities of a 2-D Gaussian with log-std in [-10, 2]). Finite values
# outside them are poison (a row with logp = -200 or a reward of 3e38 turns the weights into
# NaN in one update), so the decoder rejects them like any other malformed batch.
FLOAT_BOUNDS: dict[str, tuple[float, float]] = {
    "velocity": (-10.0, 10.0), "boot_velocity": (-10.0, 10.0),
    "goal": (-1e4, 1e4), "boot_goal": (-1e4, 1e4),
    "pose": (-1e5, 1e5),
    "action": (-100.0, 100.0),
    "logp": (-60.0, 30.0),
    "value": (-1e4, 1e4), "boot_value": (-1e4, 1e4),
    "reward": (-1e4, 1e4),
    "ep_return": (-1e7, 1e7),
    "ep_mean_speed": (-10.0, 10.0),
    "memory_in": (-1.0, 1.0),  # a GRU state: (1 - z) * tanh(.) + z * h from zeros
}

HEADER_INTS = ("actor_id", "policy_version", "n_agents", "envs", "height", "width", "history")
HEADER_KEYS = frozenset(("schema", "version", "counts", *HEADER_INTS))
MEMORY_KEY = "memory"  # the optional header key: the recurrent state size M
COUNT_KEYS = ("rows", "contexts", "boots", "episodes")

# name -> (dtype string, shape template). Symbols: N rows, C contexts, B bootstraps,
# E finished episodes, H height, W width, K = history - 1.
ARRAYS: dict[str, tuple[str, tuple[str | int, ...]]] = {
    # per row
    "slot": ("<u2", ("N",)),
    "episode_start": ("|b1", ("N",)),
    "depth_mm": ("<u2", ("N", "H", "W")),
    "velocity": ("<f4", ("N", 2)),
    "goal": ("<f4", ("N", 2)),
    "pose": ("<f4", ("N", 3)),
    "action": ("<f4", ("N", 2)),
    "logp": ("<f4", ("N",)),
    "value": ("<f4", ("N",)),
    "reward": ("<f4", ("N",)),
    "terminated": ("|b1", ("N",)),
    "truncated": ("|b1", ("N",)),
    # context: older history frames of slots whose first row is not an episode start
    "context_slot": ("<u2", ("C",)),
    "context_mm": ("<u2", ("C", "K", "H", "W")),
    # bootstrap: the observation after a non-terminal truncated or slot-last row
    "boot_row": ("<u4", ("B",)),
    "boot_depth_mm": ("<u2", ("B", "H", "W")),
    "boot_velocity": ("<f4", ("B", 2)),
    "boot_goal": ("<f4", ("B", 2)),
    "boot_value": ("<f4", ("B",)),
    # episodes (per agent) that finished in this fragment
    "ep_return": ("<f4", ("E",)),
    "ep_length": ("<u4", ("E",)),
    "ep_success": ("|b1", ("E",)),
    "ep_collision": ("|b1", ("E",)),
    "ep_mean_speed": ("<f4", ("E",)),
}
# Optional per-row arrays: present exactly when the header has MEMORY_KEY (M = memory).
MEMORY_ARRAYS: dict[str, tuple[str, tuple[str | int, ...]]] = {
    "memory_in": ("<f4", ("N", "M")),  # the state each row acted from
}
_COUNT_OF = {"N": "rows", "C": "contexts", "B": "boots", "E": "episodes"}


class BatchFormatError(ValueError):
    """A TrajectoryBatch is malformed; the message names the field and what is allowed."""


def slot_first_rows(slot: np.ndarray) -> np.ndarray:
    """(N,) bool: rows that are the first row of their slot (``slot`` is non-decreasing)."""
    first = np.ones(len(slot), dtype=bool)
    first[1:] = slot[1:] != slot[:-1]
    return first


def slot_last_rows(slot: np.ndarray) -> np.ndarray:
    """(N,) bool: rows that are the last row of their slot (``slot`` is non-decreasing)."""
    last = np.ones(len(slot), dtype=bool)
    last[:-1] = slot[1:] != slot[:-1]
    return last


def needs_bootstrap(slot: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> np.ndarray:
    """(N,) bool: rows that need a bootstrap value.

    A row needs one when it is not terminal and either was truncated or is the last row of its
    slot in the fragment (the episode goes on in the next fragment). A row both terminated and
    truncated counts as terminal.
    """
    return ~terminated & (truncated | slot_last_rows(slot))


def blank_batch(rows: int, fragment_steps: int, height: int, width: int, history: int,
                depth_mm: int, memory: int = 0) -> TrajectoryBatch:
    """A structurally valid batch of ``rows`` rows, every value constant: slots of
    ``fragment_steps`` rows (the last one shorter), none starting an episode, so each slot
    has a context and the most distinct frames a real batch of that size can have (what
    :meth:`learner.learner.Learner.warm_up` trains on)."""
    if rows < 1 or fragment_steps < 1:
        raise ValueError(f"rows = {rows}, fragment_steps = {fragment_steps}; allowed: >= 1")
    n_slots = -(-rows // fragment_steps)
    slot = (np.arange(rows) // fragment_steps).astype(np.uint16)
    no = np.zeros(rows, dtype=bool)
    boot_row = np.flatnonzero(needs_bootstrap(slot, no, no)).astype(np.uint32)
    c, b = n_slots, len(boot_row)

    def f32(*shape):
        return np.zeros(shape, dtype=np.float32)

    def mm(*shape):
        return np.full(shape, depth_mm, dtype=np.uint16)

    return TrajectoryBatch(
        actor_id=0, policy_version=0, n_agents=n_slots, envs=1, height=height, width=width,
        history=history, slot=slot, episode_start=no.copy(), depth_mm=mm(rows, height, width),
        velocity=f32(rows, 2), goal=f32(rows, 2), pose=f32(rows, 3), action=f32(rows, 2),
        logp=f32(rows), value=f32(rows), reward=f32(rows), terminated=no.copy(),
        truncated=no.copy(), context_slot=np.arange(c, dtype=np.uint16),
        context_mm=mm(c, history - 1, height, width), boot_row=boot_row,
        boot_depth_mm=mm(b, height, width), boot_velocity=f32(b, 2), boot_goal=f32(b, 2),
        boot_value=f32(b), ep_return=f32(0), ep_length=np.zeros(0, dtype=np.uint32),
        ep_success=np.zeros(0, dtype=bool), ep_collision=np.zeros(0, dtype=bool),
        ep_mean_speed=f32(0), memory_in=f32(rows, memory) if memory else None)


@dataclass(eq=False)
class TrajectoryBatch:
    """One fragment of agent-steps (see the module docstring for the layout and wire format).

    Arrays have exactly the dtypes and shapes in :data:`ARRAYS` (and ``memory_in`` those in
    :data:`MEMORY_ARRAYS`; None becomes ``(N, 0)``, no recurrent core). ``nbytes_wire`` is
    the size of the last encoding (set by :meth:`to_bytes` and :meth:`from_bytes`), so the
    learner can report bytes per agent-step.
    """

    actor_id: int
    policy_version: int
    n_agents: int
    envs: int
    height: int
    width: int
    history: int
    slot: np.ndarray
    episode_start: np.ndarray
    depth_mm: np.ndarray
    velocity: np.ndarray
    goal: np.ndarray
    pose: np.ndarray
    action: np.ndarray
    logp: np.ndarray
    value: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    context_slot: np.ndarray
    context_mm: np.ndarray
    boot_row: np.ndarray
    boot_depth_mm: np.ndarray
    boot_velocity: np.ndarray
    boot_goal: np.ndarray
    boot_value: np.ndarray
    ep_return: np.ndarray
    ep_length: np.ndarray
    ep_success: np.ndarray
    ep_collision: np.ndarray
    ep_mean_speed: np.ndarray
    memory_in: np.ndarray | None = None
    nbytes_wire: int = field(default=0, compare=False)

    def __post_init__(self) -> None:
        if self.memory_in is None and isinstance(self.slot, np.ndarray):
            self.memory_in = np.zeros((len(self.slot), 0), np.float32)

    @property
    def memory(self) -> int:
        """M, the recurrent state size of the acting policy (0: no core)."""
        m = self.memory_in
        return int(m.shape[1]) if isinstance(m, np.ndarray) and m.ndim == 2 else 0

    # ----------------------------------------------------------------- sizes
    @property
    def n_rows(self) -> int:
        """N, the number of agent-steps."""
        return int(len(self.slot))

    @property
    def counts(self) -> dict[str, int]:
        """The header's counts: rows N, contexts C, boots B, episodes E."""
        return {
            "rows": int(len(self.slot)),
            "contexts": int(len(self.context_slot)),
            "boots": int(len(self.boot_row)),
            "episodes": int(len(self.ep_return)),
        }

    def array_specs(self) -> dict[str, tuple[str, tuple[str | int, ...]]]:
        """:data:`ARRAYS`, and :data:`MEMORY_ARRAYS` for a batch with a recurrent state."""
        return {**ARRAYS, **MEMORY_ARRAYS} if self.memory else ARRAYS

    def arrays(self) -> dict[str, np.ndarray]:
        """The named arrays, in wire order."""
        return {name: getattr(self, name) for name in self.array_specs()}

    def header(self) -> dict[str, Any]:
        """The wire header (schema, version, ids, geometry, counts; ``memory`` when M > 0)."""
        h: dict[str, Any] = {"schema": SCHEMA, "version": VERSION}
        h.update({k: getattr(self, k) for k in HEADER_INTS})
        h["counts"] = self.counts
        if self.memory:
            h[MEMORY_KEY] = self.memory
        return h

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TrajectoryBatch):
            return NotImplemented
        if any(getattr(self, k) != getattr(other, k) for k in HEADER_INTS):
            return False
        for name in (*ARRAYS, *MEMORY_ARRAYS):
            a, b = getattr(self, name), getattr(other, name)
            if a.dtype != b.dtype or a.shape != b.shape or not np.array_equal(a, b):
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # mutable arrays

    # ----------------------------------------------------------------- checks
    def validate(self) -> None:
        """Check dtypes, shapes, limits and index consistency; raise :class:`BatchFormatError`."""
        for k in HEADER_INTS:
            _check_int(k, getattr(self, k))
        _check_geometry({k: getattr(self, k) for k in HEADER_INTS})
        counts = {}
        for name, sym in (("slot", "N"), ("context_slot", "C"), ("boot_row", "B"),
                          ("ep_return", "E")):
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray):
                raise BatchFormatError(f"array {name!r} must be a numpy array, got {type(arr)}")
            counts[_COUNT_OF[sym]] = int(arr.shape[0]) if arr.ndim else -1
        _check_counts(counts, self.envs * self.n_agents)
        m = self.memory_in
        memory = int(m.shape[1]) if isinstance(m, np.ndarray) and m.ndim == 2 else -1
        if not 0 <= memory <= MAX_MEMORY:
            shape = list(m.shape) if isinstance(m, np.ndarray) else type(m).__name__
            raise BatchFormatError(
                f"array 'memory_in' has shape {shape}; allowed (N, M) with M in "
                f"0..{MAX_MEMORY} (the acting policy's recurrent state size, 0 = none)")
        for name, (dtype, template) in {**ARRAYS, **MEMORY_ARRAYS}.items():
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray):
                raise BatchFormatError(f"array {name!r} must be a numpy array, got {type(arr)}")
            if arr.dtype.str != dtype:
                raise BatchFormatError(
                    f"array {name!r} has dtype {arr.dtype.str}, expected exactly {dtype}"
                )
            expected = _expected_shape(template, counts, self.height, self.width, self.history,
                                       memory)
            if arr.shape != expected:
                raise BatchFormatError(
                    f"array {name!r} has shape {list(arr.shape)}, expected {list(expected)}"
                )
        _check_semantics(self)

    # ----------------------------------------------------------------- codec
    def to_bytes(self) -> bytes:
        """Validate and encode as msgpack; also sets ``nbytes_wire``."""
        self.validate()
        arrays = {
            name: [arr.dtype.str, list(arr.shape), np.ascontiguousarray(arr).tobytes()]
            for name, arr in self.arrays().items()
        }
        b = msgpack.packb({"header": self.header(), "arrays": arrays}, use_bin_type=True)
        if len(b) > MAX_WIRE_BYTES:
            raise BatchFormatError(
                f"encoded batch is {len(b)} bytes, over the {MAX_WIRE_BYTES}-byte limit; "
                "collect shorter fragments or fewer envs per actor"
            )
        self.nbytes_wire = len(b)
        return b

    @classmethod
    def from_bytes(cls, b: bytes, depth_mm_range: tuple[int, int] | None = None
                   ) -> TrajectoryBatch:
        """Decode and fully check a batch; every failure raises :class:`BatchFormatError`.
        ``depth_mm_range`` (:func:`depth_mm_range` of the sensor) also refuses depth frames
        with values the configured sensor cannot write."""
        try:
            batch = _decode(b)
            if depth_mm_range is not None:
                _check_depth(batch, depth_mm_range)
            return batch
        except BatchFormatError:
            raise
        except Exception as exc:  # the contract: nothing else escapes
            msg = f"batch could not be decoded: {type(exc).__name__}: {exc}"
            raise BatchFormatError(msg) from exc


# --------------------------------------------------------------------- decoding helpers
def _decode(b: Any) -> TrajectoryBatch:
    if not isinstance(b, bytes | bytearray):
        raise BatchFormatError(f"batch must be bytes, got {type(b).__name__}")
    if len(b) > MAX_WIRE_BYTES:
        raise BatchFormatError(f"batch is {len(b)} bytes, over the {MAX_WIRE_BYTES}-byte limit")
    _check_containers(b)
    try:
        obj = msgpack.unpackb(
            b,
            raw=False,
            use_list=True,
            strict_map_key=True,
            max_bin_len=MAX_WIRE_BYTES,
            max_str_len=1024,
            max_array_len=MAX_CONTAINER_LEN,
            max_map_len=MAX_CONTAINER_LEN,
            max_ext_len=0,
        )
    except Exception as exc:  # msgpack raises several types
        raise BatchFormatError(f"batch is not valid msgpack: {type(exc).__name__}: {exc}") from exc
    if not isinstance(obj, dict):
        raise BatchFormatError(f"top level must be a map, got {type(obj).__name__}")
    _check_keys("top level", obj, {"header", "arrays"})
    header, arrays = obj["header"], obj["arrays"]
    if not isinstance(header, dict):
        raise BatchFormatError(f"'header' must be a map, got {type(header).__name__}")
    schema = header.get("schema")
    if schema != SCHEMA:
        raise BatchFormatError(f"header 'schema' is {schema!r}, expected {SCHEMA!r}")
    version = header.get("version")
    if type(version) is not int or version not in SUPPORTED_VERSIONS:
        raise BatchFormatError(
            f"header 'version' is {version!r}; this build reads version(s) "
            f"{list(SUPPORTED_VERSIONS)}: run the same release on actors and learner"
        )
    _check_keys("header", header, HEADER_KEYS | ({MEMORY_KEY} & set(header)))
    memory = 0
    if MEMORY_KEY in header:
        memory = _check_int(MEMORY_KEY, header[MEMORY_KEY])
        _check_range(MEMORY_KEY, memory, 1, MAX_MEMORY)
    ints = {}
    for k in HEADER_INTS:
        ints[k] = _check_int(k, header[k])
    _check_geometry(ints)
    counts = header["counts"]
    if not isinstance(counts, dict):
        raise BatchFormatError(f"header 'counts' must be a map, got {type(counts).__name__}")
    _check_keys("header 'counts'", counts, set(COUNT_KEYS))
    for k in COUNT_KEYS:
        _check_int(f"counts.{k}", counts[k])
    _check_counts(counts, ints["envs"] * ints["n_agents"])
    if not isinstance(arrays, dict):
        raise BatchFormatError(f"'arrays' must be a map, got {type(arrays).__name__}")
    specs = {**ARRAYS, **MEMORY_ARRAYS} if memory else ARRAYS
    if not memory and set(MEMORY_ARRAYS) & set(arrays):
        raise BatchFormatError(
            f"arrays {sorted(set(MEMORY_ARRAYS) & set(arrays))} need the header key "
            f"{MEMORY_KEY!r} (the recurrent state size M, 1..{MAX_MEMORY}); a batch without a "
            "recurrent core has neither")
    _check_keys("arrays", arrays, set(specs))
    decoded = {}
    for name, (dtype, template) in specs.items():
        shape = _expected_shape(template, counts, ints["height"], ints["width"], ints["history"],
                                memory)
        decoded[name] = _decode_array(name, arrays[name], dtype, shape)
    batch = TrajectoryBatch(**ints, **decoded)
    _check_semantics(batch)
    batch.nbytes_wire = len(b)
    return batch


# msgpack type bytes -> (bytes of length prefix, fixed payload bytes) for the skippable types
_SIZED = {0xc4: (1, 0), 0xc5: (2, 0), 0xc6: (4, 0),  # bin
          0xd9: (1, 0), 0xda: (2, 0), 0xdb: (4, 0),  # str
          0xc7: (1, 1), 0xc8: (2, 1), 0xc9: (4, 1)}  # ext (+ its type byte)
_FIXED = {0xc0: 0, 0xc2: 0, 0xc3: 0, 0xca: 4, 0xcb: 8, 0xcc: 1, 0xcd: 2, 0xce: 4, 0xcf: 8,
          0xd0: 1, 0xd1: 2, 0xd2: 4, 0xd3: 8, 0xd4: 2, 0xd5: 3, 0xd6: 5, 0xd7: 9, 0xd8: 17}
_CONTAINER = {0xdc: (2, 1), 0xdd: (4, 1), 0xde: (2, 2), 0xdf: (4, 2)}  # (len bytes, items per)


def _check_containers(b: bytes | bytearray) -> None:
    """Walk the msgpack structure without building it and refuse more than
    ``MAX_CONTAINERS`` maps/arrays or one longer than ``MAX_CONTAINER_LEN``: a tree of
    nested containers under any key would otherwise make unpackb allocate ~70x its size."""
    mv = memoryview(b)
    n, pos, pending, containers = len(mv), 0, 1, 0

    def read_len(k: int) -> int:
        nonlocal pos
        if pos + k > n:
            raise BatchFormatError("batch is not valid msgpack: truncated")
        v = int.from_bytes(mv[pos:pos + k], "big")
        pos += k
        return v

    while pending:
        if pos >= n:
            raise BatchFormatError("batch is not valid msgpack: truncated")
        t = mv[pos]
        pos += 1
        pending -= 1
        if t <= 0x7f or t >= 0xe0:
            continue
        if 0x80 <= t <= 0x9f or t in _CONTAINER:
            if t <= 0x8f:
                length, per = t & 0x0f, 2
            elif t <= 0x9f:
                length, per = t & 0x0f, 1
            else:
                k, per = _CONTAINER[t]
                length = read_len(k)
            containers += 1
            if containers > MAX_CONTAINERS or length > MAX_CONTAINER_LEN:
                raise BatchFormatError(
                    f"batch has more than {MAX_CONTAINERS} maps/arrays or one with more than "
                    f"{MAX_CONTAINER_LEN} entries; a batch has about 70 (nested containers "
                    "are not part of the format)")
            pending += per * length
        elif 0xa0 <= t <= 0xbf:
            pos += t & 0x1f
        elif t in _SIZED:
            k, extra = _SIZED[t]
            size = read_len(k)  # (read first: it moves pos past the length prefix)
            pos += size + extra
        elif t in _FIXED:
            pos += _FIXED[t]
        else:
            raise BatchFormatError(f"batch is not valid msgpack: type byte 0x{t:02x}")
    if pos > n:
        raise BatchFormatError("batch is not valid msgpack: truncated")


def _check_keys(where: str, d: dict, expected: set[str] | frozenset[str]) -> None:
    keys = set(d)
    if keys != set(expected):
        missing = sorted(set(expected) - keys)
        extra = sorted(map(repr, keys - set(expected)))
        raise BatchFormatError(
            f"{where} keys wrong: missing {missing}, unknown {extra}; expected exactly "
            f"{sorted(expected)}"
        )


def _check_int(name: str, v: Any) -> int:
    if type(v) is not int and not isinstance(v, np.integer):
        raise BatchFormatError(f"header {name!r} must be an integer, got {type(v).__name__}")
    v = int(v)
    if not -MAX_ABS_ID <= v <= MAX_ABS_ID:
        raise BatchFormatError(f"header {name!r} = {v} is outside [-2**62, 2**62]")
    return v


def _check_range(name: str, v: int, lo: int, hi: int) -> None:
    if not lo <= v <= hi:
        raise BatchFormatError(f"header {name!r} = {v} is outside the allowed range [{lo}, {hi}]")


def _check_geometry(h: dict[str, int]) -> None:
    _check_range("policy_version", h["policy_version"], -1, MAX_ABS_ID)
    _check_range("actor_id", h["actor_id"], 0, MAX_ABS_ID)
    _check_range("n_agents", h["n_agents"], 1, MAX_AGENTS)
    _check_range("envs", h["envs"], 1, MAX_ENVS)
    _check_range("height", h["height"], 1, MAX_SIDE_PX)
    _check_range("width", h["width"], 1, MAX_SIDE_PX)
    _check_range("history", h["history"], 1, MAX_HISTORY)
    slots = h["envs"] * h["n_agents"]
    if slots > MAX_SLOTS:
        raise BatchFormatError(
            f"envs * n_agents = {slots} slots, over the {MAX_SLOTS} a uint16 slot can address"
        )


def _check_counts(counts: dict[str, int], slots: int) -> None:
    n = counts["rows"]
    _check_range("counts.rows", n, 0, MAX_ROWS)
    _check_range("counts.contexts", counts["contexts"], 0, min(slots, n))
    _check_range("counts.boots", counts["boots"], 0, n)
    _check_range("counts.episodes", counts["episodes"], 0, n)


def _expected_shape(
    template: tuple[str | int, ...], counts: dict[str, int], h: int, w: int, history: int,
    memory: int = 0,
) -> tuple[int, ...]:
    dims = {"H": h, "W": w, "K": history - 1, "M": memory}
    dims.update({sym: counts[key] for sym, key in _COUNT_OF.items()})
    return tuple(d if isinstance(d, int) else dims[d] for d in template)


def _decode_array(name: str, entry: Any, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    if not isinstance(entry, list) or len(entry) != 3:
        raise BatchFormatError(f"array {name!r} must be [dtype, shape, bytes]")
    got_dtype, got_shape, raw = entry
    if got_dtype != dtype:
        raise BatchFormatError(
            f"array {name!r} has dtype {got_dtype!r}, expected exactly {dtype!r}"
        )
    if not isinstance(got_shape, list) or not all(
        type(d) is int and d >= 0 for d in got_shape
    ):
        raise BatchFormatError(f"array {name!r} shape must be a list of non-negative integers")
    if len(got_shape) != len(shape):
        raise BatchFormatError(
            f"array {name!r} has {len(got_shape)} dimensions, expected {len(shape)} {list(shape)}"
        )
    if tuple(got_shape) != shape:
        raise BatchFormatError(
            f"array {name!r} has shape {got_shape}, expected {list(shape)} from the header"
        )
    if not isinstance(raw, bytes):
        raise BatchFormatError(f"array {name!r} data must be bytes, got {type(raw).__name__}")
    dt = np.dtype(dtype)
    nbytes = math.prod(shape) * dt.itemsize
    if len(raw) != nbytes:
        raise BatchFormatError(
            f"array {name!r} has {len(raw)} bytes, expected prod({list(shape)}) * "
            f"{dt.itemsize} = {nbytes}"
        )
    if dt.kind == "b" and nbytes and np.frombuffer(raw, dtype=np.uint8).max() > 1:
        raise BatchFormatError(f"array {name!r} is bool but holds bytes other than 0 and 1")
    return np.frombuffer(raw, dtype=dt).reshape(shape).copy()


def _check_semantics(b: TrajectoryBatch) -> None:
    """Values and cross-array consistency (run by both validate() and from_bytes())."""
    for name, (dtype, _) in b.array_specs().items():
        arr = getattr(b, name)
        if dtype == "<f4" and arr.size:
            if not np.isfinite(arr).all():
                raise BatchFormatError(
                    f"array {name!r} holds NaN or inf; only finite values allowed")
            lo, hi = FLOAT_BOUNDS[name]
            if arr.min() < lo or arr.max() > hi:
                raise BatchFormatError(
                    f"array {name!r} holds values in [{arr.min():.9g}, {arr.max():.9g}]; "
                    f"allowed [{lo:g}, {hi:g}] (physical bounds of the env)")
        if dtype == "|b1" and arr.size and arr.view(np.uint8).max() > 1:
            raise BatchFormatError(f"array {name!r} is bool but holds values other than 0 and 1")
    slots = b.envs * b.n_agents
    slot = b.slot
    if len(slot):
        if int(slot.max()) >= slots:
            raise BatchFormatError(
                f"array 'slot' holds {int(slot.max())}, allowed 0..{slots - 1} "
                f"(envs {b.envs} * n_agents {b.n_agents})"
            )
        if np.any(slot[1:] < slot[:-1]):
            raise BatchFormatError("array 'slot' must be non-decreasing (rows are slot-major)")
    # Episode boundaries: after a terminated or truncated row the slot's next row starts anew.
    ended = b.terminated | b.truncated
    if len(slot) > 1:
        same = slot[1:] == slot[:-1]
        if np.any(same & ended[:-1] & ~b.episode_start[1:]):
            raise BatchFormatError(
                "a row after a terminated/truncated row of the same slot must be an episode_start"
            )
        if np.any(same & ~ended[:-1] & b.episode_start[1:]):
            # GAE would chain the two episodes through the missing ending.
            raise BatchFormatError(
                "an episode_start row must follow a terminated/truncated row of its slot (or be "
                "the slot's first row); this one follows a row that did not end")
    # Contexts: exactly the slots whose first row is not an episode start, in increasing order.
    first = slot_first_rows(slot)
    need_ctx = slot[first & ~b.episode_start]
    cs = b.context_slot
    if cs.shape != need_ctx.shape or not np.array_equal(cs, need_ctx):
        raise BatchFormatError(
            "array 'context_slot' must list, in increasing order, exactly the slots whose first "
            f"row is not an episode_start ({need_ctx.tolist()[:8]}...), got {cs.tolist()[:8]}..."
        )
    # Bootstraps: exactly the rows needs_bootstrap() selects, in increasing order.
    br = b.boot_row
    if len(br) and int(br.max()) >= len(slot):
        raise BatchFormatError(
            f"array 'boot_row' holds {int(br.max())}, allowed 0..{len(slot) - 1} (row indices)"
        )
    need_boot = np.flatnonzero(needs_bootstrap(slot, b.terminated, b.truncated))
    if br.shape != need_boot.shape or not np.array_equal(br, need_boot):
        raise BatchFormatError(
            "array 'boot_row' must list, in increasing order, exactly the rows that are not "
            "terminated and are truncated or last in their slot"
        )
    if b.memory and np.any(b.memory_in[b.episode_start]):
        raise BatchFormatError(
            "array 'memory_in' must be zero on episode_start rows (a robot's recurrent state "
            "starts from zeros at its episode start)")
    if len(b.ep_length) and int(b.ep_length.min()) < 1:
        raise BatchFormatError("array 'ep_length' must be >= 1 (a finished episode has a step)")


DEPTH_ARRAYS = ("depth_mm", "context_mm", "boot_depth_mm")


def depth_mm_range(min_range_m: float, max_range_m: float) -> tuple[int, int]:
    """The uint16 millimetres a depth sensor clipped to ``[min_range_m, max_range_m]`` writes
    (no return reads as the far clip), with 1 mm each side for the float32 rounding."""
    return max(0, round(min_range_m * 1000) - 1), round(max_range_m * 1000) + 1


def _check_depth(b: TrajectoryBatch, mm_range: tuple[int, int]) -> None:
    lo, hi = mm_range
    for name in DEPTH_ARRAYS:
        arr = getattr(b, name)
        if arr.size and (int(arr.min()) < lo or int(arr.max()) > hi):
            bad = int(arr.min()) if int(arr.min()) < lo else int(arr.max())
            raise BatchFormatError(
                f"array {name!r} holds depth {bad} mm; allowed {lo}..{hi} mm (what the "
                "configured sensor writes: its clip range, no return as the far clip)")


def empty_arrays(height: int, width: int, history: int) -> dict[str, np.ndarray]:
    """Zero-row arrays with the right dtypes and shapes (for building or testing batches)."""
    counts = dict.fromkeys(COUNT_KEYS, 0)
    return {
        name: np.zeros(_expected_shape(t, counts, height, width, history), dtype=np.dtype(d))
        for name, (d, t) in ARRAYS.items()
    }


def batch_field_names() -> list[str]:
    """All dataclass field names of :class:`TrajectoryBatch` (header ints, then arrays)."""
    return [f.name for f in fields(TrajectoryBatch) if f.name != "nbytes_wire"]
