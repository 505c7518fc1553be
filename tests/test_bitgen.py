"""NumPy's standard normal drawn inside compiled code from a Generator's C interface
(``quadsmc_gym._bitgen``): the same values and the same generator state as
``Generator.standard_normal``, for every bit generator NumPy ships."""

import numpy as np
import pytest
from numba import config

from quadsmc_gym import _bitgen

pytestmark = pytest.mark.skipif(config.DISABLE_JIT, reason="the compiled draw needs numba's JIT")

BIT_GENERATORS = [np.random.PCG64, np.random.PCG64DXSM, np.random.MT19937, np.random.Philox,
                  np.random.SFC64]


def _same(a, b) -> bool:
    """Equal bit-generator states (dicts of ints, strings and arrays)."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


def _gens(kind, seeds):
    return [np.random.Generator(kind(s)) for s in seeds]


@pytest.mark.parametrize("kind", BIT_GENERATORS, ids=lambda k: k.__name__)
def test_normals_equal_numpy_and_leave_its_state(kind):
    """Row ``j`` drawn from generator ``j`` equals ``standard_normal(out=...)`` bit for bit
    (50,000 draws per row: the ziggurat's tail and wedge branches, about 1 in 1,000 and 1 in
    100 draws, are taken), twice in a row, and leaves each generator where NumPy leaves it."""
    seeds = [0, 1, 2021, 2**40 + 7]
    ours, ref = _gens(kind, seeds), _gens(kind, seeds)
    addr = np.empty((len(seeds), _bitgen.N_ADDR), dtype=np.int64)
    for j, g in enumerate(ours):
        _bitgen.addresses(g, addr[j])
    for _ in range(2):
        got = np.empty((len(seeds), 50_000))
        _bitgen.normals_into(addr, got)
        want = np.empty_like(got)
        for j, g in enumerate(ref):
            g.standard_normal(out=want[j])
        assert got.tobytes() == want.tobytes()
        assert (np.abs(got) > 3.6541528853610088).any()  # the tail branch was taken
    for a, b in zip(ours, ref, strict=True):
        assert _same(a.bit_generator.state, b.bit_generator.state)
        assert a.random() == b.random()  # (and the generators go on alike)


def test_available_checks_against_numpy(monkeypatch):
    """``available()`` is the result of a check against NumPy, made once: a compiled draw that
    differed from NumPy's would turn the compiled path off."""
    assert _bitgen.available()
    monkeypatch.setattr(_bitgen, "_AVAILABLE", None)
    monkeypatch.setattr(_bitgen, "normals_into", lambda addr, out: out.fill(0.0))
    assert not _bitgen.available()
    monkeypatch.setattr(_bitgen, "_AVAILABLE", None)
    monkeypatch.setattr(_bitgen.config, "DISABLE_JIT", True)
    assert not _bitgen.available()
