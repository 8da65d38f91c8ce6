"""How JAX is set up for identification: the CLI's configuration, shared with
the experiments that stand for it (the blind benchmark, the calibration,
detectability)."""

from __future__ import annotations

import os
import re
from pathlib import Path

# XLA's CPU fusion emitters off (`experiments/bench_compile.py`, at -O1): the
# Levenberg-Marquardt chunk compiles 1.6x faster on the baseline's problem and
# 1.4x on the correction's, the window simulation 2.1x and 2.0x, and a chunk
# runs as fast (sums of squares equal to 2e-11 relative). XLA aborts the
# process on a flag it does not know, so it is set only for the jaxlib
# versions it was measured on (0.10.2).
FUSION_EMITTERS_OFF = "--xla_cpu_use_fusion_emitters=false"
FUSION_EMITTERS_JAXLIB = ((0, 10), (0, 11))  # [from, to)


def _jaxlib_version() -> tuple[int, ...]:
    from importlib.metadata import version

    return tuple(int(p) for p in re.findall(r"\d+", version("jaxlib"))[:2])


def xla_flags(flags: str, jaxlib: tuple[int, ...] | None = None) -> str:
    """`flags` (XLA_FLAGS) with the compile-time settings added where not set,
    for `jaxlib` (major, minor; default: the installed one)."""
    jaxlib = _jaxlib_version() if jaxlib is None else jaxlib
    out = flags.split()
    if not any("xla_backend_optimization_level" in f for f in out):
        out.append("--xla_backend_optimization_level=1")
    lo, hi = FUSION_EMITTERS_JAXLIB
    if lo <= jaxlib[:2] < hi and not any("xla_cpu_use_fusion_emitters" in f for f in out):
        out.append(FUSION_EMITTERS_OFF)
    return " ".join(out)


def configure_jax(cache: bool = True) -> None:
    """float64 for fitting; LLVM at -O1, which halves compile time on CPU for the
    same run time, and XLA's CPU fusion emitters off (`FUSION_EMITTERS_OFF`);
    with `cache`, a persistent compilation cache (TSA_JAX_CACHE,
    'off' to disable) so that a second run skips XLA compilation. XLA reads its
    flags when the backend starts, so this must run before the first computation.

    Both settings change results in the last digits, and a diagnosis near a
    decision can follow them (blind run 9's second cable: the CLI and the
    benchmark, at -O1 and the default level, took different correction groups),
    so whatever measures the CLI's behaviour runs under this same setting."""
    os.environ["XLA_FLAGS"] = xla_flags(os.environ.get("XLA_FLAGS", ""))
    import jax

    jax.config.update("jax_enable_x64", True)
    where = os.environ.get("TSA_JAX_CACHE", str(Path.home() / ".cache" / "tsa-jax" / "xla"))
    if cache and where != "off":
        jax.config.update("jax_compilation_cache_dir", where)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
