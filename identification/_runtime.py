"""How JAX is set up for identification: the CLI's configuration, shared with
the experiments that stand for it (the blind benchmark, the calibration,
detectability)."""

from __future__ import annotations

import os
from pathlib import Path


def configure_jax(cache: bool = True) -> None:
    """float64 for fitting; LLVM at -O1, which halves compile time on CPU for the
    same run time; with `cache`, a persistent compilation cache (TSA_JAX_CACHE,
    'off' to disable) so that a second run skips XLA compilation. XLA reads its
    flags when the backend starts, so this must run before the first computation.

    The optimisation level changes results in the last digits, and a diagnosis
    near a decision can follow them (blind run 9's second cable: the CLI and the
    benchmark, at -O1 and the default level, took different correction groups),
    so whatever measures the CLI's behaviour runs under this same setting."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " --xla_backend_optimization_level=1").strip()
    import jax

    jax.config.update("jax_enable_x64", True)
    where = os.environ.get("TSA_JAX_CACHE", str(Path.home() / ".cache" / "tsa-jax" / "xla"))
    if cache and where != "off":
        jax.config.update("jax_compilation_cache_dir", where)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
