"""Blind- and pair-benchmark cases rebuilt for tests from their recorded
configurations (full-precision truth, rig and seeds; blind_benchmark_runN.json
in experiments/results/, or regenerated from a pair run's entropy), so that a
test pins what a run found on that very log."""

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

# pair run 9 (entropy 256367265180535918647338961521851931245), case 6: strand
# friction beside a 13 ms delay; the log's noise seed follows from its seed
PAIR9_CASE6 = {
    "values": {
        "R": 10.053078959275327, "K_t": 0.10134685991112008, "K_b": 0.05448313398634099,
        "J": 0.00034821966856406336, "b": 0.00015635327406375758, "r": 0.0007921855215949276,
        "k_s": 58342.56842156421, "c_s": 2.4971594360184417, "f_c": 0.17539039868550427,
        "c_v": 0.6182056988329211, "mu_s": 0.06150582440722753, "d": 0.013006898252484727,
    },
    "rig": (0.5768699763746419, 386.2258420815236, -0.017736489708682385),
    "seeds": (86069322, None),
}  # fmt: skip


def blind_log(case: dict, duration_s: float = 60.0):
    """The case's synthetic log and truth document (`tsa_jax.synth.generate`)."""
    mass, k, x_free = case["rig"]
    rig = RigConfig(load_mass_kg=mass, spring_k_n_per_m=k, spring_free_x_m=x_free)
    seed, noise_seed = case["seeds"]
    return generate(
        SynthConfig(rig=rig, values=case["values"], duration_s=duration_s, seed=seed, noise_seed=noise_seed)
    )
