"""Stiffness policies of paper §IV: formulas, ranges and the documented singularities."""

from __future__ import annotations

import numpy as np
import pytest

from controller.config.cforce import StiffnessConfig
from controller.safety.stiffness import (
    CForceVST,
    CombinedVST,
    ConstantStiffness,
    RiseLimited,
    VelocityVST,
    make_stiffness_policy,
    stiffness_pct,
)

PT = 5.0  # bar, MAX


def arr(*v: float) -> np.ndarray:
    return np.array(v, dtype=float)


def test_v_vst_formula_range_and_rest_singularity() -> None:
    p = VelocityVST(k1=3.4, lo_bar=3.4, hi_bar=5.0)  # 100-68 %
    out = p.total_pressure(arr(0.0, 0.5, 0.8, -2.0), arr(0, 0, 0, 0))
    # qd = 0 -> max; 3.4/0.5 = 6.8 -> max; 3.4/0.8 = 4.25; |-2| -> 1.7 -> min
    assert out == pytest.approx([5.0, 5.0, 4.25, 3.4])


def test_cf_vst_formula_and_free_motion_equals_max() -> None:
    p = CForceVST(k2=2.0, lo_bar=1.5, hi_bar=5.0)  # 100-30 %
    out = p.total_pressure(arr(1, 1, 1, 1), arr(0.0, 0.2, 0.8, -4.0))
    assert out == pytest.approx([5.0, 5.0, 2.5, 1.5])
    mx = make_stiffness_policy(StiffnessConfig(policy="max"), PT)
    free = make_stiffness_policy(StiffnessConfig(policy="cf_vst", min_pct=30, k2=2.0), PT)
    qd = arr(0.9, -1.2, 0.3)
    assert free.total_pressure(qd, np.zeros(3)) == pytest.approx(mx.total_pressure(qd, np.zeros(3)))


def test_combined_formula_and_singularities() -> None:
    p = CombinedVST(k1=4.0, gamma=1.0, lo_bar=1.5, hi_bar=5.0)
    qd = arr(1.0, 1.0, 0.0, 0.0, 2.0)
    fr = arr(0.0, 1.5, 0.0, 5.0, -5.0)
    # (4-0)/1 = 4; (4-1.5)/1 = 2.5; qd=0 with K1 > gamma F -> max; numerator < 0 -> min even at rest
    assert p.total_pressure(qd, fr) == pytest.approx([4.0, 2.5, 5.0, 1.5, 1.5])


def test_constant_policies() -> None:
    cfg = StiffnessConfig(min_pct=68.0, max_pct=100.0, constant_pct=80.0)
    z = np.zeros(3)
    assert make_stiffness_policy(StiffnessConfig(policy="max"), PT).total_pressure(z, z) == pytest.approx([5.0] * 3)
    assert make_stiffness_policy(StiffnessConfig(policy="min", min_pct=68.0), PT).total_pressure(
        z, z) == pytest.approx([3.4] * 3)
    assert make_stiffness_policy(StiffnessConfig(policy="constant", constant_pct=80.0), PT).total_pressure(
        z, z) == pytest.approx([4.0] * 3)
    assert ConstantStiffness(PT).total_pressure(z, z) == pytest.approx([5.0] * 3)
    assert cfg.min_pct == 68.0


@pytest.mark.parametrize("policy", ["max", "min", "constant", "v_vst", "cf_vst", "combined"])
@pytest.mark.parametrize(("lo", "hi"), [(68.0, 100.0), (30.0, 100.0), (30.0, 80.0)])
def test_every_policy_stays_in_range_for_any_input(policy: str, lo: float, hi: float) -> None:
    cfg = StiffnessConfig(policy=policy, min_pct=lo, max_pct=hi, constant_pct=max(lo, 50.0), k1=2.0, k2=1.0,
                          gamma=0.7)
    p = make_stiffness_policy(cfg, PT)
    assert p.name == policy
    rng = np.random.default_rng(0)
    for qd, fr in [(rng.normal(0, 3, 200), rng.normal(0, 3, 200)), (np.zeros(3), np.zeros(3)),
                   (np.full(3, 1e-300), np.full(3, 1e300)), (np.full(3, np.inf), np.zeros(3))]:
        pct = stiffness_pct(p.total_pressure(qd, fr), PT)
        if policy == "constant":
            assert np.all(pct == pytest.approx(max(lo, 50.0)))
        assert np.all(pct >= lo - 1e-9) and np.all(pct <= hi + 1e-9)


def test_rise_limit_delays_stiffening_only() -> None:
    p = RiseLimited(CForceVST(k2=1.0, lo_bar=1.5, hi_bar=5.0), rate_bar_per_s=10.0, period_s=0.01)
    assert p.total_pressure(arr(0), arr(1.0)) == pytest.approx([1.5])  # close obstacle: soft at once
    assert p.total_pressure(arr(0), arr(0.0)) == pytest.approx([1.6])  # obstacle gone: +0.1 bar per cycle
    assert p.total_pressure(arr(0), arr(0.0)) == pytest.approx([1.7])
    assert p.total_pressure(arr(0), arr(1.0)) == pytest.approx([1.5])  # softening never waits
    assert p.name == "cf_vst"
    lim = make_stiffness_policy(StiffnessConfig(policy="cf_vst", min_pct=30, rise_limit_pct_per_s=200.0), PT,
                                period_s=0.002)
    assert isinstance(lim, RiseLimited) and lim.rate_bar_per_s == pytest.approx(10.0)
    assert not isinstance(make_stiffness_policy(StiffnessConfig(policy="cf_vst", rise_limit_pct_per_s=200.0), PT),
                          RiseLimited)


def test_nan_inputs_give_minimum_stiffness() -> None:
    for p in (VelocityVST(1.0, 1.5, 5.0), CForceVST(1.0, 1.5, 5.0), CombinedVST(4.0, 1.0, 1.5, 5.0)):
        assert p.total_pressure(arr(np.nan, np.nan), arr(np.nan, np.nan)) == pytest.approx([1.5, 1.5])
