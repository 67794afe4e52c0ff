"""The clear-growth search of the vision fallback runs on the loop thread when vision is lost: the same answer
as trying every candidate against every cell, on random maps, without the per-candidate pass over the cells."""

from __future__ import annotations

import numpy as np
import pytest

from controller.safety.vision_fallback import clear_growth, growth_cells


def _reference(offsets: np.ndarray, want: tuple[int, ...], levers: np.ndarray, cell: np.ndarray,
               delta_m: float) -> tuple[tuple[int, ...], float]:
    def clear(r: tuple[int, ...]) -> bool:
        return offsets.size == 0 or bool(np.min(np.max(offsets - np.asarray(r, dtype=float), axis=1)) >= 1.0)

    if clear(want):
        return want, delta_m
    cands = sorted({n * float(r) * float(c) for r, c, w in zip(levers, cell, want, strict=True)
                    for n in range(0, w + 1) if n * float(r) * float(c) < delta_m}, reverse=True)
    for d in cands:
        r = growth_cells(d, levers, cell)
        if clear(r):
            return r, d
    return tuple(0 for _ in want), 0.0


@pytest.mark.parametrize("seed", range(40))
def test_clear_growth_matches_the_exhaustive_search(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_axes = 3
    levers = np.array([0.72, 0.42, 0.17])
    cell = np.full(n_axes, 2.0 / rng.choice([16, 24, 32, 64]))
    if seed % 7 == 3:
        cell[1] = 0.0  # a degenerate axis: never grows
    m = int(rng.integers(0, 400))
    offsets = rng.uniform(0.0, 20.0, size=(m, n_axes))
    if seed % 3 == 0 and m:  # offsets exactly on integers (breakpoints)
        offsets = np.floor(offsets)
    if seed % 5 == 1 and m:  # a cell right next to q
        offsets[0] = rng.uniform(0.0, 1.5, size=n_axes)
    delta = float(rng.uniform(0.05, 0.5))
    want = growth_cells(delta, levers, cell)
    assert clear_growth(offsets, want, levers, cell, delta) == _reference(offsets, want, levers, cell, delta)


def test_a_dense_map_needs_one_pass_not_one_per_candidate() -> None:
    """A 40 %-occupied 32^3 map around q: the answer (and that it is the exhaustive search's) without ~90
    passes over ~13 000 cells (the figure is not timed here: the count of exact tests is)."""
    import controller.safety.vision_fallback as vf

    rng = np.random.default_rng(1)
    idx = np.argwhere(rng.random((32, 32, 32)) < 0.4)
    offsets = np.abs(idx - 16.0)
    levers, cell = np.array([0.72, 0.42, 0.17]), np.full(3, 2.0 / 31)
    want = growth_cells(0.5, levers, cell)
    calls = 0
    orig = np.asarray

    def counting(*a: object, **kw: object) -> np.ndarray:
        nonlocal calls
        calls += 1
        return orig(*a, **kw)  # type: ignore[call-overload, no-any-return]

    vf.np.asarray = counting  # type: ignore[assignment]
    try:
        got = clear_growth(offsets, want, levers, cell, 0.5)
    finally:
        vf.np.asarray = orig
    assert got == _reference(offsets, want, levers, cell, 0.5)
    assert calls <= 8  # the exact test builds one array per candidate it tries


def _dilate_reference(occ: np.ndarray, cells: tuple[int, ...]) -> np.ndarray:
    out = occ.copy()
    for axis, r in enumerate(cells):
        n = out.shape[axis]
        r = min(int(r), n - 1)
        src = out.copy()
        for k in range(1, r + 1):
            lo = [slice(None)] * out.ndim
            hi = [slice(None)] * out.ndim
            lo[axis], hi[axis] = slice(0, n - k), slice(k, n)
            out[tuple(lo)] |= src[tuple(hi)]
            out[tuple(hi)] |= src[tuple(lo)]
    return out


@pytest.mark.parametrize("seed", range(20))
def test_dilate_is_the_box_max_filter(seed: int) -> None:
    from controller.safety.vision_fallback import dilate

    rng = np.random.default_rng(100 + seed)
    shape = tuple(int(x) for x in rng.integers(1, 18, size=3))
    occ = rng.random(shape) < rng.choice([0.0, 0.01, 0.1, 0.5])
    cells = tuple(int(x) for x in rng.integers(0, 25, size=3))
    got = dilate(occ, cells)
    assert got.dtype == bool and got.shape == occ.shape
    assert np.array_equal(got, _dilate_reference(occ, cells))
    assert got is not occ  # never the caller's array (the remembered map must stay as it was)
