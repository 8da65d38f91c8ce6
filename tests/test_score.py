"""The score test (identification/_candidates.py): the sensitivities it takes as
the columns of one Jacobian with every effect free are each effect's own, a
Jacobian-vector product with that effect alone free, so its scores are those
computed that way (float64); away from the held values it refuses."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification._stage as D
import tsa_jax as T
from identification._candidates import _qr_basis, score_test
from identification._fit import DEFAULT_OPTIONS, initial_point, jacobian, residuals
from tsa_jax import RigConfig
from tsa_jax._effects import effects_from_public
from tsa_jax.synth import SynthConfig, generate


@pytest.fixture(scope="module")
def case():
    truth = effects_from_public({"asymmetric_friction": {"f_up": 0.5, "f_down": 0.1}})
    rig = RigConfig(spring_k_n_per_m=600.0, spring_free_x_m=-0.01)
    log, _ = generate(SynthConfig(rig=rig, duration_s=12.0, seed=4, values=truth))
    models, datas, values, free = D.catalogue_models(log)
    opts = dataclasses.replace(DEFAULT_OPTIONS, progress=False)
    n = len(log)
    sigma = np.stack([d.sigma for d in datas])
    train = D._problems(models, datas, free, values, opts, int(round(0.7 * n)), n, D._mask(free), sigma, 12)[0]
    z, nu = initial_point(train, values)
    nu = nu + 0.3 * jnp.asarray(np.random.default_rng(2).standard_normal(nu.shape))
    index = {e: free.index(D.EFFECTS[e].internal[0]) for e in D.EFFECTS}
    one_sided = {e: T.SPECS[D.EFFECTS[e].internal[0]].lower >= 0.0 for e in D.EFFECTS}
    return train, (z, nu), index, one_sided


def _reference(problem, y, index, one_sided):
    """The robust scores from one Jacobian-vector product per effect, that
    effect alone made free."""
    n_data = problem.weight.size
    W = problem.weight.shape[0]
    r = np.asarray(residuals(y, problem))[:n_data]
    Jz, Jnu = jacobian(y, problem)
    active = np.asarray(problem.mask) > 0
    A = np.concatenate([np.asarray(Jz)[:n_data][:, active], np.asarray(Jnu)[:n_data].reshape(n_data, -1)], 1)
    scale = np.linalg.norm(A, axis=0)
    keep = scale > 1e-12 * scale.max()
    Q = _qr_basis(A[:, keep] / scale[keep])[0]
    out = {}
    for e, k in index.items():
        p = eqx.tree_at(lambda q: q.mask, problem, problem.mask.at[k].set(1.0))
        unit = jnp.zeros_like(y[0]).at[k].set(1.0)
        s = np.asarray(jax.jvp(lambda zz, p=p: residuals((zz, y[1]), p), (y[0],), (unit,))[1])[:n_data]
        g = (s - Q @ (Q.T @ s)) * r
        zk = float(np.sum(g) / np.sqrt(np.sum(g.reshape(W, -1).sum(axis=1) ** 2)))
        out[e] = max(-zk, 0.0) if one_sided[e] else abs(zk)
    return out


def test_the_scores_are_those_of_each_effect_alone(case):
    train, y, index, one_sided = case
    got = score_test(train, y, index, one_sided)
    ref = _reference(train, y, index, one_sided)
    assert got.keys() == ref.keys()
    assert sum(v > 0.1 for v in ref.values()) >= 3  # not a comparison of zeros
    for e in ref:
        assert got[e] == pytest.approx(ref[e], rel=1e-8, abs=1e-8), e


def test_a_point_away_from_the_held_values_is_refused(case):
    train, (z, nu), index, one_sided = case
    k = index["strand_friction"]
    with pytest.raises(ValueError, match="away from the held values of \\['strand_friction'\\]"):
        score_test(train, (z.at[k].set(0.5), nu), index, one_sided)
