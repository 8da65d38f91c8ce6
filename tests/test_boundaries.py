"""Module boundaries: what must run without JAX does not import it."""

import subprocess
import sys

import pytest


@pytest.mark.parametrize(
    "module", ["tsa_jax.logs", "tsa_jax.numpy_plant", "tsa_jax.paramsfile", "tsa_jax.sensors", "tsa_jax"]
)
def test_imports_without_jax(module):
    code = f"import sys, {module}; sys.exit('jax' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
