"""Designs of weightings for sweeps: (B, 12) arrays in the order of
:data:`jrider.problem.core.TERM_NAMES` (T_A .. T_CS1, M_horse, F_horse).

Every design multiplies a ``base`` weighting (default: unit weights, the thesis' formula
taken literally; pass :func:`jrider.problem.core.normalised_weights` to make the 12 terms
comparable first), so "factor 10" always means "ten times the base weight".
"""
from __future__ import annotations

import itertools
from typing import Sequence

import numpy as np

N_TERMS = 12
#: default groups of :func:`grid_weights`: rider torques, horse moment, horse force
DEFAULT_GROUPS = (tuple(range(10)), (10,), (11,))


def _base(base) -> np.ndarray:
    b = np.ones(N_TERMS) if base is None else np.asarray(base, dtype=np.float64)
    if b.shape != (N_TERMS,) or not np.all(np.isfinite(b)) or np.any(b < 0):
        raise ValueError(f"base must be 12 finite weights >= 0, got {b!r}")
    return b


def log_uniform_weights(n: int, *, low: float = 1e-2, high: float = 1e2, seed: int = 0,
                        base=None) -> np.ndarray:
    """n weightings, each weight ``base_i * f_i`` with f_i log-uniform on [low, high]
    independently. Returns (n, 12)."""
    if not 0 < low <= high:
        raise ValueError(f"need 0 < low <= high, got low={low}, high={high}")
    n = _count(n)
    rng = np.random.default_rng(seed)
    f = np.exp(rng.uniform(np.log(low), np.log(high), size=(n, N_TERMS)))
    return f * _base(base)


def simplex_weights(n: int, *, seed: int = 0, alpha: float = 1.0, base=None) -> np.ndarray:
    """n weightings drawn uniformly (alpha = 1) from the simplex: factors f ~ Dirichlet
    (alpha, ..., alpha) scaled so that sum f = 12 (mean factor 1), times ``base``.
    Returns (n, 12). Smaller alpha concentrates weight on few terms."""
    if not alpha > 0:
        raise ValueError(f"alpha must be > 0, got {alpha}")
    n = _count(n)
    rng = np.random.default_rng(seed)
    f = rng.dirichlet(np.full(N_TERMS, float(alpha)), size=n) * N_TERMS
    return f * _base(base)


def grid_weights(levels: Sequence[float] | Sequence[Sequence[float]] = (0.1, 1.0, 10.0), *,
                 groups: Sequence[Sequence[int]] = DEFAULT_GROUPS, base=None) -> np.ndarray:
    """Full factorial grid: the weights of each group of terms are multiplied by one
    factor from ``levels`` (one list for all groups, or one list per group). Default: rider
    torques x horse moment x horse force at (0.1, 1, 10): 27 weightings. Terms in no group
    keep their base weight. Returns (prod(len(levels_g)), 12)."""
    groups = [tuple(int(i) for i in g) for g in groups]
    flat = [i for g in groups for i in g]
    if len(set(flat)) != len(flat) or any(not 0 <= i < N_TERMS for i in flat):
        raise ValueError(f"groups must be disjoint sets of term indices 0..11, got {groups}")
    lv = list(levels)
    if lv and np.ndim(lv[0]) == 0:
        lv = [lv] * len(groups)
    if len(lv) != len(groups):
        raise ValueError(f"{len(groups)} groups but {len(lv)} lists of levels")
    lv = [np.asarray(v, dtype=np.float64).ravel() for v in lv]
    for v in lv:
        if v.size == 0 or np.any(~np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"levels must be finite and >= 0, got {v}")
    b = _base(base)
    rows = []
    for combo in itertools.product(*lv):
        f = np.ones(N_TERMS)
        for g, c in zip(groups, combo):
            f[list(g)] = c
        rows.append(f * b)
    return np.asarray(rows)


def _count(n) -> int:
    n = int(n)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    return n


def load_design(path: str) -> np.ndarray:
    """Read a (B, 12) weight design from .npz (array ``weights`` or the only array), .npy,
    or .csv/.txt (comma or whitespace separated; a header line of names is skipped)."""
    p = str(path)
    if p.endswith(".npz"):
        with np.load(p) as z:
            key = "weights" if "weights" in z.files else (z.files[0] if len(z.files) == 1 else None)
            if key is None:
                raise ValueError(f"{p}: no array 'weights' among {z.files}")
            w = np.asarray(z[key], dtype=np.float64)
    elif p.endswith(".npy"):
        w = np.asarray(np.load(p), dtype=np.float64)
    else:
        with open(p) as fh:
            lines = [ln for ln in fh.read().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        rows = []
        for k, ln in enumerate(lines):
            parts = ln.replace(",", " ").split()
            try:
                rows.append([float(x) for x in parts])
            except ValueError:
                if k == 0:
                    continue            # header
                raise ValueError(f"{p}: line {k + 1} is not numeric: {ln!r}") from None
        w = np.asarray(rows, dtype=np.float64)
    w = np.atleast_2d(w)
    if w.ndim != 2 or w.shape[1] != N_TERMS:
        raise ValueError(f"{p}: a weight design must be B x 12, got shape {w.shape}")
    return w
