"""MOR-Physics (Eqs. 19-20): the operator, training on balance-model data, reproducibility, bad input."""

import numpy as np
import pytest
import scipy.fft
import torch

from continuum.profiles import Profiles
from continuum.sbm import SBMParams, solve_forward
from inverse.mor import (MORError, MOROperator, MORModel, MORSettings, dct_matrix, snapshots_for,
                         snapshots_from_profiles, split_indices, train)

torch.set_num_threads(1)
SMALL = dict(width=32, depth=4, steps=1500, batch=8)


@pytest.fixture(scope="module")
def mono():
    return solve_forward(SBMParams(), y=np.linspace(0, 40, 201), gamma=np.linspace(20, 200, 91))


def test_dct_is_orthonormal_and_scipys_type_two():
    C = dct_matrix(32)
    np.testing.assert_allclose(C @ C.T, np.eye(32), atol=1e-13)
    x = np.random.default_rng(0).standard_normal(32)
    np.testing.assert_allclose(C @ x, scipy.fft.dct(x, type=2, norm="ortho"), atol=1e-12)


def test_operator_with_unit_filter_is_h():
    """N(u) = C^T (g . C h(u)): with g = 1 the transform pair cancels."""
    op = MOROperator(2, 16, 8, 2, dtype=torch.float64)
    with torch.no_grad():
        for p in op.g.parameters():
            p.zero_()
        op.g.out.bias.fill_(1.0)
        u, t = torch.randn(3, 16, 2, dtype=torch.float64), torch.rand(3, dtype=torch.float64)
        hu = op.h(torch.cat((u, t[:, None, None].expand(3, 16, 1)), dim=2))
        torch.testing.assert_close(op(u, t), hu, rtol=1e-12, atol=1e-12)


def test_learns_the_balance_models_stress_from_velocity(mono, tmp_path):
    """A small operator (width 32, depth 4, 1500 steps) on the SBM channel: test RMSE below 0.005 sigma_w."""
    st = MORSettings(**SMALL)
    snaps = snapshots_for(mono, st)
    model = train(snaps, st)
    r = model.report
    assert r["n_train"] == 55 and r["n_validation"] == 18 and r["n_test"] == 18
    assert r["test_rmse"][0] < 0.005 and r["train_rmse"][0] < 0.005
    model.save(tmp_path / "m.pt")
    again = MORModel.load(tmp_path / "m.pt")
    np.testing.assert_array_equal(again.predict_snapshots(snaps.x, snaps.gamma), model.predict_snapshots(snaps.x, snaps.gamma))
    y, gamma, iy, pred = again.predict_profiles(mono)
    true = mono.field("sigma22")[np.ix_(iy, np.isin(mono.gamma, gamma))]
    assert np.sqrt(np.mean((pred["all"] - true) ** 2)) / mono.attrs["sigma_w"] < 0.01


def test_residual_form_trains_where_a_plain_deep_stack_does_not(mono):
    """Depth 32 at the paper's width: after 150 steps the residual operator is far ahead of the plain ELU stack."""
    st = dict(width=64, depth=32, steps=150, batch=4)
    snaps = snapshots_for(mono, MORSettings(n_y=16))
    res = train(snaps, MORSettings(**st, n_y=16))
    plain = train(snaps, MORSettings(**st, n_y=16, residual=False))
    assert res.report["validation_rmse"][0] < 0.5 * plain.report["validation_rmse"][0]


def test_same_seed_same_model_bitwise(mono):
    st = MORSettings(width=16, depth=3, steps=60, batch=4, seed=7)
    snaps = snapshots_for(mono, st)
    a, b = train(snaps, st), train(snaps, st)
    for (k, va), (_, vb) in zip(a.operator.state_dict().items(), b.operator.state_dict().items()):
        assert torch.equal(va, vb), k
    c = train(snaps, MORSettings(width=16, depth=3, steps=60, batch=4, seed=8))
    assert not torch.equal(a.operator.h.out.weight, c.operator.h.out.weight)


def test_split_is_sixty_twenty_twenty_and_disjoint():
    tr, va, te = split_indices(100, (0.6, 0.2, 0.2), 3)
    assert (tr.size, va.size, te.size) == (60, 20, 20)
    assert np.unique(np.concatenate([tr, va, te])).size == 100


def test_bad_inputs_are_one_line_errors(mono):
    st = MORSettings(**SMALL)
    snaps = snapshots_for(mono, st)
    flat = snaps.__class__(np.ones_like(snaps.x), snaps.sigma, snaps.gamma, snaps.source, snaps.sigma_w, snaps.species)
    cases = [
        (lambda: train(flat, st), "constant"),
        (lambda: train(snaps.__class__(snaps.x[:2], snaps.sigma[:2], snaps.gamma[:2], snaps.source[:2], 1.0, ("all",)),
                       st), "at least 3"),
        (lambda: train(snaps.__class__(np.where(snaps.x > 1, np.nan, snaps.x), snaps.sigma, snaps.gamma, snaps.source,
                                       1.0, ("all",)), st), "NaN"),
        (lambda: snapshots_from_profiles(mono, (0.0, 45.0, 20.0, 200.0), 32), "do not cover"),
        (lambda: snapshots_from_profiles(mono, (5.0, 35.0, 300.0, 400.0), 32), "no strain snapshot"),
        (lambda: snapshots_from_profiles(mono, st.window, 32, species=("large", "small")), "no species 'large'"),
        (lambda: MORSettings(depth=-1).validate(), "depth"),
        (lambda: MORSettings(split=(0.5, 0.5, 0.5)).validate(), "split"),
        (lambda: MORSettings(dtype="float16").validate(), "dtype"),
        (lambda: MORSettings(inputs=("phi",)).validate(), "including u"),
        (lambda: train(snaps, MORSettings(**SMALL, inputs=("u",))), "input channels"),
    ]
    for fn, needle in cases:
        with pytest.raises(MORError, match=needle) as exc:
            fn()
        assert "\n" not in str(exc.value)


def test_model_refuses_data_it_cannot_take(mono, tmp_path):
    st = MORSettings(width=8, depth=1, steps=20, batch=4)
    model = train(snapshots_for(mono, st), st)
    bi = solve_forward(SBMParams(kind="bidisperse", lam=0.6, beta=0.5), y=np.linspace(0, 40, 81),
                       gamma=np.linspace(20, 200, 10))
    with pytest.raises(MORError, match="no species 'all'|shape"):
        model.predict_profiles(Profiles(bi.y, bi.gamma, {"large": bi.fields["large"], "small": bi.fields["small"]},
                                        bi.attrs))
    narrow = Profiles(mono.y[40:120], mono.gamma, {"all": {k: v[40:120] for k, v in mono.fields["all"].items()}},
                      mono.attrs)
    with pytest.raises(MORError, match="do not cover"):
        model.predict_profiles(narrow)
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(MORError, match="not a readable"):
        MORModel.load(tmp_path / "junk.pt")


def generalisation(case, st, n_strains):
    from inverse.mor import concatenate

    y, g = np.linspace(0, 40, 201), np.linspace(20, 200, n_strains)
    if case == "beta":
        make = [SBMParams(kind="bidisperse", lam=0.6, beta=b) for b in (0.25, 0.75, 0.5)]
    else:
        make = [SBMParams(phi_B=p) for p in (0.35, 0.45, 0.4)]
    snaps = [snapshots_for(solve_forward(p, y=y, gamma=g), st, name=str(i)) for i, p in enumerate(make)]
    return train(concatenate(snaps[:2]), st, test=snaps[2]).report


@pytest.mark.parametrize("case", ["beta", "phi_B"])
def test_generalises_to_an_unseen_suspension(case):
    """Item 2 on a small operator (width 32, depth 4, 2000 steps): trained on beta = 0.25, 0.75 (phi_B = 0.35,
    0.45), tested on beta = 0.5 (phi_B = 0.4), held out entirely. The default inputs u_z and phi make this
    possible (u_z alone: ~0.04); the small operator reaches 0.007-0.025, the default one below 0.01 (slow test)."""
    r = generalisation(case, MORSettings(width=32, depth=4, steps=2000, batch=8), 181)
    assert max(r["heldout_rmse"]) < 0.03, r["heldout_rmse"]
    assert max(r["test_rmse"]) < 0.005


@pytest.mark.slow
@pytest.mark.parametrize("case", ["beta", "phi_B"])
def test_generalises_with_the_default_settings(case):
    """Item 2 with the paper's settings (width 64, depth 32, 10000 steps; ~10-15 min each on one core): < 0.02."""
    r = generalisation(case, MORSettings(), 181)
    assert max(r["heldout_rmse"]) < 0.02, r["heldout_rmse"]
