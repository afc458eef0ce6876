"""The table of cost terms (core/terms.py) against the engines, mechanically: every feature a cost model
can have is a row; the engines' feature sets are the table's; every kernel field of a row is in the
kernel's parameter struct, read by its source and packed from the row's weights; the batched kernel's
term bits are the source's. (Each row's example is flown on every engine that claims it against the
array path in test_jit_backend.py and test_gpu_backend.py.)"""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest

from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.costs import HEADING_REFERENCES, cost_from_config
from mppi_guidance_ros.core.mppi import KERNEL_FEATURES, MPPI, MPPIConfig
from mppi_guidance_ros.core.fused_params import PRM_FIELDS, TERM_BITS, build_parameters, kernel_source
from mppi_guidance_ros.core.path import Path
from mppi_guidance_ros.core.terms import ENGINES, TERMS, engine_features, term

V, R_LA, GAIN = 10.0, 5.0, 2.0
TRAP = Path([[0, 0], [20, 0], [30, 20], [0, 20]])
SRC = kernel_source()


def _cost(cfg):
    return cost_from_config(cfg, V, R_LA, GAIN)


def test_every_feature_a_cost_can_have_is_one_row_and_each_rows_example_turns_it_on():
    seen = set()
    for cfg in ["pursuit", "complex", "robust", {"cost": "wind_track", "cost_to_go": {"weight": 1.0}}] + \
            [{"cost": "weights", "heading_error": {"weight": 1.0, "reference": r}} for r in HEADING_REFERENCES] + \
            [t.example for t in TERMS]:
        seen |= _cost(cfg).features()
    rows = {t.feature for t in TERMS}
    assert seen <= rows, seen - rows
    for t in TERMS:
        assert t.feature in _cost(t.example).features(), t.feature
        assert set(t.engines) <= set(ENGINES)


def test_the_engines_feature_sets_are_the_tables():
    for engine in ("kernel", "jit"):
        assert KERNEL_FEATURES[engine] == engine_features(engine)
    assert engine_features("array") == {t.feature for t in TERMS}  # the reference flies every term


def _prm(cfg):
    like = SimpleNamespace(config=MPPIConfig(samples=64, horizon=10), cost=_cost(cfg), path=TRAP, seed=0,
                           airspeed=V, look_ahead=R_LA, value_grid=None)
    return build_parameters(like)[0][0]


@pytest.mark.parametrize("t", [t for t in TERMS if "kernel" in t.engines], ids=lambda t: t.feature)
def test_each_kernel_term_is_in_the_struct_read_by_the_source_and_packed_from_its_weights(t):
    names = {n for n, _ in PRM_FIELDS}
    assert set(t.kernel) <= names, set(t.kernel) - names
    for f in t.kernel:
        assert re.search(rf"\bP\.{f}\b", SRC), f"the kernel source never reads P.{f}"
    if t.pack is not term("cost_to_go").pack:  # (the cost-to-go term is packed with its grid)
        on = _prm(t.example)
        assert float(on[t.kernel[0]]) != 0.0, (t.feature, t.kernel[0])   # the example turns it on
        for f, v in t.pack(_cost(t.example)).items():
            assert np.float32(on[f]) == np.float32(v), (t.feature, f)


def test_the_term_bits_are_the_sources_and_the_default_mask_holds_them_all():
    defined = {int(v): n for n, v in re.findall(r"#define (MPPI_T_\w+) (\d+)", SRC)}
    default = int(re.search(r"#define MPPI_TERMS (\d+)", SRC).group(1))
    bits = [b for _, b in TERM_BITS]
    assert len(set(bits)) == len(bits) and set(bits) <= set(defined), (bits, defined)
    assert all(default & b for b in defined), (default, defined)
    # the corridor's bit guards its body: a kernel compiled without it evaluates no corridor
    assert re.search(r"MPPI_HAS\(MPPI_T_CORR\)", SRC)


def test_a_backend_that_lacks_a_term_refuses_it_by_name(monkeypatch):
    from mppi_guidance_ros.core import mppi as mppi_mod

    monkeypatch.setitem(mppi_mod.KERNEL_FEATURES, "jit", engine_features("jit") - {"corridor"})
    pytest.importorskip("numba")
    with pytest.raises(ConfigError, match=r"corridor"):
        MPPI(MPPIConfig(samples=64, horizon=10), _cost(term("corridor").example), TRAP, V, R_LA, device="cpu",
             backend="jit")
