"""Compile ahead (identification/_ahead.py): a function compiled in the background
thread is found by the later call, and a job's error reaches the stage."""

import subprocess
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax._src.monitoring import unregister_event_duration_listener

from identification._ahead import Ahead

BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"


@pytest.fixture
def compiles():
    seen = []

    def listen(name, secs, **kw):
        if name == BACKEND_COMPILE:
            seen.append(secs)

    jax.monitoring.register_event_duration_secs_listener(listen)
    yield seen
    unregister_event_duration_listener(listen)


def test_a_function_compiled_ahead_is_not_compiled_again(compiles):
    f = eqx.filter_jit(lambda x, n: jnp.cumsum(jnp.sin(x) * n))
    x = jnp.linspace(0.0, 1.0, 13)
    expected = jnp.cumsum(jnp.sin(x) * 3)
    n0 = len(compiles)
    ahead = Ahead()
    ahead.submit("f", lambda: f.lower(x, 3).compile())
    ahead.wait("f")
    ahead.close()
    assert len(compiles) == n0 + 1
    out = np.asarray(f(x, 3))
    assert len(compiles) == n0 + 1, "the call found the executable compiled ahead"
    np.testing.assert_allclose(out, np.asarray(expected), rtol=1e-6)
    f(x, 4)  # another static argument: a new compilation
    assert len(compiles) == n0 + 2


def test_a_failed_job_raises_in_the_stage_that_waits_for_it():
    ahead = Ahead()
    ahead.submit("bad", lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        ahead.wait("bad")
    ahead.wait("never submitted")  # nothing to wait for
    ahead.close()


def test_disabled_runs_nothing():
    ran = []
    ahead = Ahead(enabled=False)
    ahead.submit("job", lambda: ran.append(1))
    ahead.wait("job")
    ahead.close()
    assert ran == []


EXIT_SCRIPT = """
import sys, time
from identification._ahead import Ahead, finish, still_compiling
ahead = Ahead()
ahead.submit("slow", lambda: time.sleep(60))  # a compilation nobody will wait for
ahead.submit("never", lambda: print("ran a cancelled job"))
time.sleep(0.2)
ahead.close()
print("busy" if still_compiling() else "idle", flush=True)
finish(int(sys.argv[1]))
"""


@pytest.mark.parametrize("code", [0, 2])
def test_a_command_exits_without_waiting_for_an_unneeded_compilation(code):
    """`finish` ends the process with its code, not after the running job (60 s);
    the job queued behind it never runs."""
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", EXIT_SCRIPT, str(code)], capture_output=True, text=True, timeout=50)
    assert out.returncode == code, out.stderr
    assert out.stdout.split() == ["busy"]
    assert time.perf_counter() - t0 < 40


def test_finish_exits_normally_when_nothing_compiles():
    script = "from identification._ahead import Ahead, finish\na = Ahead()\na.close()\nfinish(3)"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=50)
    assert out.returncode == 3, out.stderr
