"""Blind-benchmark cases rebuilt for tests from their recorded configurations
(full-precision truth, rig and seeds; experiments/results/blind_benchmark_runN.json),
so that a test pins what a run found on that very log."""

from tsa_jax import RigConfig
from tsa_jax.synth import SynthConfig, generate

# blind run 31, case 9: a 27.5 ms lag on the load's channels
RUN31_CASE9 = {
    "values": {
        "R": 10.182533201180876, "K_t": 0.13326573900868652, "K_b": 0.06713820506377963,
        "J": 0.00035612843309873937, "b": 0.0002430261507876721, "r": 0.0008566461404245008,
        "k_s": 44225.627783201264, "c_s": 9.293563888886615, "f_c": 0.3856130366359558,
        "c_v": 3.958676853401038, "d": 0.02750624087734529,
    },
    "rig": (1.1514094987526928, 1696.8294317588766, -0.01446277311206692),
    "seeds": (1221622251, 799401693),
}  # fmt: skip
# blind run 32, case 5: a 2.9 ms delay, under a third of a sample
RUN32_CASE5 = {
    "values": {
        "R": 9.377895933909755, "K_t": 0.11407902121051365, "K_b": 0.06976904383988562,
        "J": 0.00031507022524437196, "b": 0.00023103175086902993, "r": 0.0007672153141249114,
        "k_s": 61784.25628088716, "c_s": 4.679098431686972, "f_c": 0.17234272815649637,
        "c_v": 1.5533454135967135, "d": 0.002908430866897908,
    },
    "rig": (0.3596168806530861, 986.7472629556198, -0.013791554530474147),
    "seeds": (261793567, 227157879),
}  # fmt: skip


def blind_log(case: dict, duration_s: float = 60.0):
    """The case's synthetic log and truth document (`tsa_jax.synth.generate`)."""
    mass, k, x_free = case["rig"]
    rig = RigConfig(load_mass_kg=mass, spring_k_n_per_m=k, spring_free_x_m=x_free)
    seed, noise_seed = case["seeds"]
    return generate(
        SynthConfig(rig=rig, values=case["values"], duration_s=duration_s, seed=seed, noise_seed=noise_seed)
    )
