"""Nested-container bombs (issue 10, item 2): the decoder refuses them before msgpack builds
anything, with memory bounded by a small multiple of the input."""

from __future__ import annotations

import tracemalloc

import msgpack
import pytest

from actors import BatchFormatError, RolloutWorker, TrajectoryBatch


@pytest.fixture(scope="module")
def real_bytes() -> bytes:
    w = RolloutWorker(0, None, "square", n_envs=1, fragment_steps=3, seed=0)
    try:
        return w.collect_bytes()
    finally:
        w.close()


def tree(depth: int, fan: int = 64):
    """A ``fan``-ary tree of lists ``depth`` levels deep (each leaf an empty list)."""
    node: list = []
    for _ in range(depth):
        node = [node] * fan  # msgpack writes every shared reference out in full
    return node


def peak_while_decoding(payload: bytes) -> int:
    tracemalloc.start()
    try:
        with pytest.raises(BatchFormatError, match="maps/arrays"):
            TrajectoryBatch.from_bytes(payload)
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("where", ["header", "arrays", "top"])
def test_nested_containers_cost_constant_memory(real_bytes, where):
    obj = msgpack.unpackb(real_bytes, raw=False)
    bomb = tree(3)  # 64**3 = 262,144 lists, ~270 KB of msgpack
    if where == "header":
        obj["header"]["counts"]["rows"] = bomb
    elif where == "arrays":
        obj["arrays"]["logp"][1] = bomb
    else:
        obj["extra"] = bomb
    payload = msgpack.packb(obj, use_bin_type=True)
    assert len(payload) > 250_000
    # unpackb alone would build every list (~30x the input); the walk builds nothing
    assert peak_while_decoding(payload) < 10 * len(payload)


def test_a_wide_container_is_refused(real_bytes):
    obj = msgpack.unpackb(real_bytes, raw=False)
    obj["header"]["schema"] = list(range(65))
    with pytest.raises(BatchFormatError, match="more than 64 entries"):
        TrajectoryBatch.from_bytes(msgpack.packb(obj, use_bin_type=True))


def test_real_batches_and_truncations(real_bytes):
    assert TrajectoryBatch.from_bytes(real_bytes).n_rows > 0
    for cut in (1, 17, len(real_bytes) // 2, len(real_bytes) - 1):
        with pytest.raises(BatchFormatError):
            TrajectoryBatch.from_bytes(real_bytes[:cut])
