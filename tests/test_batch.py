"""TrajectoryBatch codec: exact round trips, and every malformed input gives BatchFormatError."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actors import BatchFormatError, RolloutWorker, TrajectoryBatch
from actors import batch as batch_mod
from actors.batch import ARRAYS, HEADER_INTS, needs_bootstrap, slot_first_rows

torch.set_num_threads(1)


def random_batch(seed: int) -> TrajectoryBatch:
    """A small, structurally valid batch with random layout and contents."""
    rng = np.random.default_rng(seed)
    envs, n_agents = int(rng.integers(1, 3)), int(rng.integers(1, 4))
    h, w, hist = int(rng.integers(1, 6)), int(rng.integers(1, 6)), int(rng.integers(1, 5))
    n_slots = envs * n_agents
    slot = np.repeat(np.arange(n_slots), rng.integers(0, 6, size=n_slots)).astype(np.uint16)
    n = len(slot)
    terminated = rng.random(n) < 0.2
    truncated = (rng.random(n) < 0.2) & ~terminated
    # A slot's first row may or may not start an episode; later rows start one exactly after
    # an ended row of the same slot.
    episode_start = (rng.random(n) < 0.3) & slot_first_rows(slot)
    if n > 1:
        episode_start[1:] |= (slot[1:] == slot[:-1]) & (terminated | truncated)[:-1]
    ctx_slot = slot[slot_first_rows(slot) & ~episode_start]
    boot_row = np.flatnonzero(needs_bootstrap(slot, terminated, truncated)).astype(np.uint32)
    c, b, e = len(ctx_slot), len(boot_row), int(rng.integers(0, n + 1))

    def f32(*shape):
        return rng.normal(size=shape).astype(np.float32)

    def mm(*shape):
        return rng.integers(0, 65536, size=shape).astype(np.uint16)

    return TrajectoryBatch(
        actor_id=int(rng.integers(0, 100)), policy_version=int(rng.integers(-1, 1000)),
        n_agents=n_agents, envs=envs, height=h, width=w, history=hist,
        slot=slot, episode_start=episode_start, depth_mm=mm(n, h, w), velocity=f32(n, 2),
        goal=f32(n, 2), pose=f32(n, 3), action=f32(n, 2), logp=f32(n), value=f32(n),
        reward=f32(n), terminated=terminated, truncated=truncated,
        context_slot=ctx_slot, context_mm=mm(c, hist - 1, h, w),
        boot_row=boot_row, boot_depth_mm=mm(b, h, w), boot_velocity=f32(b, 2),
        boot_goal=f32(b, 2), boot_value=f32(b),
        ep_return=f32(e), ep_length=rng.integers(1, 1000, size=e).astype(np.uint32),
        ep_success=rng.random(e) < 0.5, ep_collision=rng.random(e) < 0.5,
        ep_mean_speed=f32(e),
    )


def assert_same(a: TrajectoryBatch, b: TrajectoryBatch) -> None:
    for k in HEADER_INTS:
        assert getattr(a, k) == getattr(b, k), k
    for name, (dtype, _) in ARRAYS.items():
        x, y = getattr(a, name), getattr(b, name)
        assert y.dtype.str == dtype, name
        assert x.shape == y.shape, name
        assert np.array_equal(x, y), name
    assert a == b


def repack(raw: bytes, edit) -> bytes:
    """Decode raw msgpack (not through the codec), let ``edit`` change it, encode again."""
    obj = msgpack.unpackb(raw, raw=False)
    edit(obj)
    return msgpack.packb(obj, use_bin_type=True)


def rejects(raw, *words: str) -> str:
    with pytest.raises(BatchFormatError) as info:
        TrajectoryBatch.from_bytes(raw)
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)
    return msg


@pytest.fixture(scope="module")
def real_batch() -> TrajectoryBatch:
    w = RolloutWorker(3, None, "square", n_envs=2, fragment_steps=3, seed=1)
    try:
        w.collect()
        return w.collect()  # the second fragment carries context frames
    finally:
        w.close()


@pytest.fixture(scope="module")
def full_batch() -> TrajectoryBatch:
    """A random batch in which every array is non-empty."""
    for seed in range(10_000):
        b = random_batch(seed)
        if all(getattr(b, n).size for n in ARRAYS) and len(b.ep_length) and b.history > 1:
            return b
    raise AssertionError("no seed gave a batch with every array non-empty")


@pytest.fixture(scope="module")
def valid_raw(full_batch) -> bytes:
    return full_batch.to_bytes()


# --------------------------------------------------------------------------- round trips
def test_round_trip_real_batch(real_batch):
    assert real_batch.n_rows == 2 * 4 * 3 and len(real_batch.context_slot) == 8
    raw = real_batch.to_bytes()
    back = TrajectoryBatch.from_bytes(raw)
    assert_same(real_batch, back)
    assert back.nbytes_wire == len(raw) == real_batch.nbytes_wire
    for name in ARRAYS:  # decoded arrays are writable and own their memory
        arr = getattr(back, name)
        assert arr.flags.writeable and arr.flags.owndata, name
    back.depth_mm[0, 0, 0] += 1  # and do not alias the input bytes
    assert TrajectoryBatch.from_bytes(raw) == real_batch


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_round_trip_random_layouts(seed):
    b = random_batch(seed)
    assert_same(b, TrajectoryBatch.from_bytes(b.to_bytes()))


def test_wire_is_msgpack_with_documented_header(real_batch):
    obj = msgpack.unpackb(real_batch.to_bytes(), raw=False)
    h = obj["header"]
    assert h["schema"] == "depthswarm.TrajectoryBatch" and h["version"] == 1
    assert h["counts"] == real_batch.counts
    assert {k: h[k] for k in HEADER_INTS} == {k: getattr(real_batch, k) for k in HEADER_INTS}
    assert obj["arrays"]["depth_mm"][:2] == ["<u2", [real_batch.n_rows, 64, 80]]


# --------------------------------------------------------------------------- fuzzing
@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_rejected(data):
    rejects(data)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_truncations_rejected(valid_raw, data):
    k = data.draw(st.integers(0, len(valid_raw) - 1))
    rejects(valid_raw[:k])


@settings(max_examples=400, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(0, 2**31), min_size=1, max_size=4))
def test_bit_flips_decode_or_raise_format_error(seed, positions):
    raw = bytearray(random_batch(seed).to_bytes())
    for p in positions:
        p %= len(raw) * 8
        raw[p // 8] ^= 1 << (p % 8)
    try:
        out = TrajectoryBatch.from_bytes(bytes(raw))
    except BatchFormatError:
        return
    out.validate()  # a flip inside payload bytes may leave a valid batch; it must be one


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.binary(min_size=1, max_size=8), st.integers(0, 2**31))
def test_byte_insertions_rejected_or_valid(seed, junk, pos):
    raw = random_batch(seed).to_bytes()
    pos %= len(raw) + 1
    try:
        TrajectoryBatch.from_bytes(raw[:pos] + junk + raw[pos:]).validate()
    except BatchFormatError:
        pass


# --------------------------------------------------------------------------- targeted
@pytest.mark.parametrize("value", ["not bytes", None, 12, [1, 2], np.zeros(3)])
def test_non_bytes_rejected(value):
    rejects(value, "bytes")


@pytest.mark.parametrize("version", [0, 2, 99, "1", 1.0, None, True])
def test_wrong_version_names_found_and_supported(valid_raw, version):
    raw = repack(valid_raw, lambda o: o["header"].__setitem__("version", version))
    rejects(raw, "version", repr(version), "[1]")


def test_wrong_schema(valid_raw):
    raw = repack(valid_raw, lambda o: o["header"].__setitem__("schema", "other.Batch"))
    rejects(raw, "schema", "depthswarm.TrajectoryBatch")


@pytest.mark.parametrize("name", list(ARRAYS))
def test_wrong_dtype_rejected(valid_raw, name):
    def edit(o):
        entry = o["arrays"][name]
        entry[0] = {"<u2": ">u2", "<u4": "<i4", "<f4": "<f8", "|b1": "|u1"}[entry[0]]
        if entry[0] == "<f8":
            entry[2] = entry[2] * 2
    rejects(repack(valid_raw, edit), name, "dtype")


@pytest.mark.parametrize("name", list(ARRAYS))
def test_wrong_shape_rejected(valid_raw, name):
    def edit(o):
        entry = o["arrays"][name]
        entry[1] = [*entry[1], 1]  # one more dimension, same size
    rejects(repack(valid_raw, edit), name, "dimensions")

    def edit2(o):
        o["arrays"][name][1][-1] += 1
    rejects(repack(valid_raw, edit2), name, "shape")


@pytest.mark.parametrize("name", list(ARRAYS))
def test_byte_length_mismatch_rejected(valid_raw, name):
    def edit(o):
        o["arrays"][name][2] += b"\x00"
    rejects(repack(valid_raw, edit), name, "bytes")

    def edit2(o):
        o["arrays"][name][2] = o["arrays"][name][2][:-1]
    rejects(repack(valid_raw, edit2), name, "bytes")


@pytest.mark.parametrize("where", ["top", "header", "arrays", "counts"])
def test_unknown_and_missing_keys_rejected(valid_raw, where):
    def target(o):
        return {"top": o, "header": o["header"], "arrays": o["arrays"],
                "counts": o["header"]["counts"]}[where]
    rejects(repack(valid_raw, lambda o: target(o).__setitem__("extra", 1)), "unknown", "extra")
    key = {"top": "arrays", "header": "actor_id", "arrays": "slot", "counts": "rows"}[where]
    rejects(repack(valid_raw, lambda o: target(o).pop(key)), "missing", key)


@pytest.mark.parametrize(
    "key, value, word",
    [
        ("height", 4096, "height"), ("width", 0, "width"), ("history", 65, "history"),
        ("envs", 0, "envs"), ("n_agents", 10**6, "n_agents"), ("actor_id", -1, "actor_id"),
        ("policy_version", -2, "policy_version"), ("envs", 2**63, "envs"),
        ("height", 3.0, "integer"), ("width", True, "integer"), ("history", "3", "integer"),
    ],
)
def test_header_limits(valid_raw, key, value, word):
    rejects(repack(valid_raw, lambda o: o["header"].__setitem__(key, value)), word)


def test_row_limit(valid_raw):
    edit = lambda o: o["header"]["counts"].__setitem__("rows", 1_000_001)  # noqa: E731
    rejects(repack(valid_raw, edit), "counts.rows", "1000000")


def test_slot_product_limit(valid_raw):
    def edit(o):
        o["header"]["envs"], o["header"]["n_agents"] = 4096, 1000
    rejects(repack(valid_raw, edit), "slots")


def test_total_size_cap(monkeypatch, real_batch):
    raw = real_batch.to_bytes()
    monkeypatch.setattr(batch_mod, "MAX_WIRE_BYTES", len(raw) - 1)
    rejects(raw, "limit")
    with pytest.raises(BatchFormatError, match="limit"):
        real_batch.to_bytes()


def _edit_array(raw: bytes, name: str, fn) -> bytes:
    def edit(o):
        dtype, shape, data = o["arrays"][name]
        arr = np.frombuffer(data, dtype=dtype).reshape(shape).copy()
        fn(arr)
        o["arrays"][name][2] = arr.tobytes()
    return repack(raw, edit)


@pytest.mark.parametrize("name", [n for n, (d, _) in ARRAYS.items() if d == "<f4"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_floats_rejected(valid_raw, name, bad):
    raw = valid_raw
    rejects(_edit_array(raw, name, lambda a: a.reshape(-1).__setitem__(0, bad)), name, "NaN")


@pytest.mark.parametrize("name", [n for n, (d, _) in ARRAYS.items() if d == "|b1"])
def test_bool_bytes_other_than_0_1_rejected(valid_raw, name):
    def edit(o):
        data = bytearray(o["arrays"][name][2])
        data[0] = 2
        o["arrays"][name][2] = bytes(data)
    rejects(repack(valid_raw, edit), name, "bool")


def test_index_consistency_rejected(real_batch):
    raw = real_batch.to_bytes()
    rejects(_edit_array(raw, "slot", lambda a: a.__setitem__(-1, 8)), "slot", "0..7")
    rejects(_edit_array(raw, "slot", lambda a: a.__setitem__(0, 7)), "non-decreasing")
    rejects(_edit_array(raw, "boot_row", lambda a: a.__setitem__(0, 10**6)), "boot_row")
    rejects(_edit_array(raw, "boot_row", lambda a: a.__setitem__(0, 0)), "boot_row")
    rejects(_edit_array(raw, "context_slot", lambda a: a.__setitem__(0, 1)), "context_slot")
    rejects(_edit_array(raw, "episode_start", lambda a: a.__setitem__(0, True)), "context_slot")
    rejects(_edit_array(raw, "terminated", lambda a: a.__setitem__(0, True)), "episode_start")


def test_ep_length_zero_rejected(valid_raw):
    rejects(_edit_array(valid_raw, "ep_length", lambda a: a.__setitem__(0, 0)), "ep_length")


def test_validate_refuses_bad_batches_before_sending(real_batch):
    b = TrajectoryBatch.from_bytes(real_batch.to_bytes())
    b.value = b.value.astype(np.float64)
    with pytest.raises(BatchFormatError, match="value"):
        b.to_bytes()
    b = TrajectoryBatch.from_bytes(real_batch.to_bytes())
    b.depth_mm = b.depth_mm[:, :-1]
    with pytest.raises(BatchFormatError, match="depth_mm"):
        b.validate()
    b = TrajectoryBatch.from_bytes(real_batch.to_bytes())
    b.reward = [0.0] * b.n_rows
    with pytest.raises(BatchFormatError, match="reward"):
        b.validate()


def test_msgpack_ext_and_odd_types_rejected(valid_raw):
    rejects(msgpack.packb(msgpack.ExtType(1, b"xx")))
    rejects(msgpack.packb([1, 2, 3]), "map")
    rejects(repack(valid_raw, lambda o: o.__setitem__("header", [1])), "header")
    rejects(repack(valid_raw, lambda o: o["arrays"].__setitem__("slot", "x")), "slot")
    rejects(repack(valid_raw, lambda o: o["arrays"]["slot"].__setitem__(1, "3")), "slot")
    rejects(repack(valid_raw, lambda o: o["arrays"]["slot"].__setitem__(2, "s")), "slot")
