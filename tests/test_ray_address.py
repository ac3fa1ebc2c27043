"""learner.main's Ray: without --address a private local Ray, never one already running (not
even the one RAY_ADDRESS names); with --address the cluster it names, and it says which."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from learner import config as C
from learner.main import _start_ray

ray = pytest.importorskip("ray")

HEAD = textwrap.dedent("""
    import sys, time, ray
    info = ray.init(address="local", num_cpus=1, include_dashboard=False)
    print(info.address_info["gcs_address"], flush=True)
    time.sleep(600)
""")


def one_actor(address: str | None) -> C.TrainConfig:
    return C.apply(C.default(), {"rollout": {"actors": 1},
                                 "run": {"address": address or C.NONE}})


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_no_address_never_joins_a_running_ray(monkeypatch, capsys):
    head = subprocess.Popen([sys.executable, "-c", HEAD], stdout=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "RAY_ADDRESS": ""})
    try:
        gcs = head.stdout.readline().strip()
        assert gcs, "the other Ray did not start"
        monkeypatch.setenv("RAY_ADDRESS", gcs)  # what `ray start` or a job would leave set
        _start_ray(one_actor(None))
        try:
            mine = ray.get_runtime_context().gcs_address
        finally:
            ray.shutdown()
        err = capsys.readouterr().err
        assert mine != gcs, "the embedded Ray joined the Ray already running"
        assert "[ray] started a private local Ray" in err and "--address auto" in err

        monkeypatch.delenv("RAY_ADDRESS")
        _start_ray(one_actor(gcs))
        try:
            joined = ray.get_runtime_context().gcs_address
        finally:
            ray.shutdown()
        assert joined == gcs
        assert f"[ray] joined the cluster at {gcs} (--address {gcs}): 1 nodes" in \
            capsys.readouterr().err
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(timeout=60)
