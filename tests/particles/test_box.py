"""particles.Box owns the periodic flags and the minimum image; Eq. 1 has one definition for both backends."""

import math

import numpy as np
import pytest

from particles import Box
from particles.fcm.box import min_image
from particles.motion.contact import (R_REF_FACTOR, contact_force_magnitude, contact_force_stiffness,
                               contact_law)


def _old_minimum_image(d, lengths, periodic):
    """The formula every module inlined before: d_k -= L_k rint(d_k / L_k) on the periodic axes."""
    d = np.array(d, dtype=np.float64)
    for k in range(3):
        if periodic[k]:
            d[:, k] -= lengths[k] * np.rint(d[:, k] / lengths[k])
    return d


def _displacements():
    """Random displacements across one or more periodic faces, plus exact half-box ties."""
    rng = np.random.default_rng(7)
    d = rng.uniform(-35.0, 35.0, (2000, 3))
    d[:6] = [[5.0, 4.0, 6.0], [-5.0, -4.0, -6.0], [15.0, 12.0, 18.0], [25.0, 20.0, 30.0],
             [0.0, 0.0, 0.0], [9.999, -7.999, 11.999]]
    return d


def _bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


@pytest.mark.parametrize("walls", [True, False])
def test_periodic_flags(walls):
    assert Box(10.0, 8.0, 12.0, walls=walls).periodic.tolist() == [True, not walls, True]


@pytest.mark.parametrize("walls", [True, False])
def test_minimum_image_is_the_old_formula_bit_for_bit(walls):
    box = Box(10.0, 8.0, 12.0, walls=walls)
    d = _displacements()
    old = _old_minimum_image(d, box.lengths, [True, not walls, True])
    new = box.minimum_image(d)
    assert np.array_equal(_bits(new), _bits(old))
    assert np.array_equal(_bits(d), _bits(_displacements()))          # copy=True leaves d alone
    assert np.all(np.abs(new[:, [0, 2]]) <= 0.5 * box.lengths[[0, 2]])
    if walls:
        assert np.array_equal(_bits(new[:, 1]), _bits(d[:, 1]))        # wall-normal component untouched
    else:
        assert np.all(np.abs(new[:, 1]) <= 0.5 * box.H_y)
    # half-box ties round half to even (np.rint): x = 5, -5, 15, 25 in L_x = 10 give 5, -5, -5, 5
    assert new[0, 0] == 5.0 and new[1, 0] == -5.0 and new[2, 0] == -5.0 and new[3, 0] == 5.0
    # the Numba form the kernels call is the same arithmetic
    out, zero = np.empty(3), np.zeros((1, 3))
    for i in range(0, len(d), 7):
        r2 = min_image(d, i, zero, 0, box.lengths, box.periodic, out)
        assert np.array_equal(_bits(out), _bits(old[i]))
        assert r2 == out[0] * out[0] + out[1] * out[1] + out[2] * out[2]
    # in place on a fresh array, and on a single displacement (3,)
    fresh = d.copy()
    assert box.minimum_image(fresh, copy=False) is fresh and np.array_equal(_bits(fresh), _bits(old))
    assert np.array_equal(_bits(box.minimum_image(d[3])), _bits(old[3]))


@pytest.mark.parametrize("walls", [True, False])
def test_minimum_image_on_torch_tensors_is_the_same(walls):
    torch = pytest.importorskip("torch")
    box = Box(10.0, 8.0, 12.0, walls=walls)
    d = _displacements()
    t = box.minimum_image(torch.tensor(d))
    assert t.dtype == torch.float64
    assert np.array_equal(_bits(t.numpy()), _bits(box.minimum_image(d)))


def _old_numba_law(r, abar, f_ref, r_ref_factor):
    """contact.py's two laws before they became one (the ``if`` cutoff), in plain Python."""
    r_ref = r_ref_factor * abar
    if r >= r_ref:
        return 0.0, 0.0
    den = r_ref * r_ref - 4.0 * abar * abar
    x = (r_ref * r_ref - r * r) / den
    x2 = x * x
    c = 6.0 * math.pi * abar * f_ref
    return c * x2 * x2 * x2, c * 6.0 * x2 * x2 * x * 2.0 * r / den


def _grid(abar):
    """r / abar from deep overlap through contact (2) and the cutoff (2.01, and its neighbours in
    floating point) to beyond it."""
    r_ref = R_REF_FACTOR * abar
    r = list(np.linspace(1.5, 2.2, 1401) * abar)
    r += [2.0 * abar, r_ref, np.nextafter(r_ref, 0.0), np.nextafter(r_ref, 10.0), 3.0 * abar, 10.0 * abar]
    return np.array(r)


@pytest.mark.parametrize("abar", [1.0, 0.8, 0.5 * (1.0 + 0.6)])
def test_torch_and_numba_contact_laws_are_one_function(abar):
    torch = pytest.importorskip("torch")
    f_ref = 100.0
    r = _grid(abar)
    numba_f = np.array([contact_force_stiffness(float(x), abar, f_ref, R_REF_FACTOR) for x in r])
    numba_mag = np.array([contact_force_magnitude(float(x), abar, f_ref, R_REF_FACTOR) for x in r])
    old = np.array([_old_numba_law(float(x), abar, f_ref, R_REF_FACTOR) for x in r])
    tf, tk = contact_law(torch.tensor(r), torch.full((r.size,), abar, dtype=torch.float64), f_ref, R_REF_FACTOR)
    assert np.array_equal(_bits(numba_f), _bits(old))
    assert np.array_equal(_bits(numba_mag), _bits(old[:, 0]))
    assert np.array_equal(_bits(tf.numpy()), _bits(old[:, 0]))
    assert np.array_equal(_bits(tk.numpy()), _bits(old[:, 1]))
    inside = r < R_REF_FACTOR * abar
    assert np.all(old[inside, 0] > 0.0) and np.all(old[~inside] == 0.0)
    assert np.all(np.signbit(tf.numpy()[~inside]) == 0) and np.all(np.signbit(tk.numpy()[~inside]) == 0)
    assert contact_force_magnitude(2.0 * abar, abar, f_ref, R_REF_FACTOR) == pytest.approx(6 * math.pi * abar * f_ref)
