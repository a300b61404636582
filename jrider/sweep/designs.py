"""Designs of weightings for sweeps: (B, 12) arrays in the order of
:data:`jrider.problem.core.TERM_NAMES` (T_A .. T_CS1, M_horse, F_horse).

Every design multiplies a ``base`` weighting (default: unit weights, the thesis' formula
taken literally; pass :func:`jrider.problem.core.normalised_weights` to make the 12 terms
comparable first), so "factor 10" always means "ten times the base weight".
"""
from __future__ import annotations

import itertools
from typing import NamedTuple, Optional, Sequence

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


# ----------------------------------------------------------------- designs with named columns
#: the columns of a design table besides the weights' w_<term> (jrider.problem.core.TERM_NAMES):
#: rider scaling factors (jrider.physics.scaled_model), a posture (10 joints, deg), the
#: saddle's amplitude factor (its vertical, surge and pitch ranges) and frequency
RIDER_COLUMNS = ("body_mass_factor", "height_factor")
SADDLE_COLUMNS = ("saddle_amplitude_factor", "saddle_frequency_hz")


class DesignTable(NamedTuple):
    """A design read by :func:`load_design_table`: B members, each field (B, ...) or None
    where the table has no such columns. weights (B, 12); body_mass, height (B,) factors;
    postures (B, 10) rad; saddle_amplitude (B,) factor, saddle_frequency (B,) Hz;
    columns: the table's column names, in its order; values (B, columns) as read."""

    weights: Optional[np.ndarray]
    body_mass: Optional[np.ndarray]
    height: Optional[np.ndarray]
    postures: Optional[np.ndarray]
    saddle_amplitude: Optional[np.ndarray]
    saddle_frequency: Optional[np.ndarray]
    columns: tuple
    values: Optional[np.ndarray] = None

    @property
    def size(self) -> int:
        for v in self[:6]:
            if v is not None:
                return int(v.shape[0])
        return 0

    @property
    def varied(self) -> tuple:
        """What the design varies: weights, rider, posture, saddle."""
        out = [("weights", self.weights), ("rider", self.body_mass if self.body_mass is not None else self.height),
               ("posture", self.postures),
               ("saddle", self.saddle_amplitude if self.saddle_amplitude is not None else self.saddle_frequency)]
        return tuple(k for k, v in out if v is not None)


def _table_columns():
    from jrider.physics.model import JOINT_NAMES
    from jrider.problem.core import TERM_NAMES
    weights = tuple(f"w_{t}" for t in TERM_NAMES)
    postures = tuple(f"posture_{j}_deg" for j in JOINT_NAMES)
    return weights, postures


def load_design_table(path: str, *, angle_limits_deg=None) -> DesignTable:
    """Read a design from a CSV file with a header of named columns:

    w_<term> (all 12, TERM_NAMES; >= 0; absent: the problem's weights), body_mass_factor and
    height_factor (> 0; the rider scaled by :func:`jrider.physics.scaled_model`),
    posture_<joint>_deg (all 10; within ``angle_limits_deg`` (10, 2) where given),
    saddle_amplitude_factor (> 0) and saddle_frequency_hz (> 0). Errors name the column
    and the line. A file without a header is a weights design (:func:`load_design`)."""
    import csv
    p = str(path)
    if not p.endswith((".csv", ".txt")):
        return weights_design(load_design(p))
    with open(p, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    if not rows or _numeric(rows[0]) or not any(c.strip() in _known() for c in rows[0]):
        return weights_design(load_design(p))
    header = [c.strip() for c in rows[0]]
    unknown = [c for c in header if c not in _known()]
    if unknown:
        raise ValueError(f"{p}: unknown column {unknown[0]!r}; a design's columns are w_<term> "
                         f"(12), {', '.join(RIDER_COLUMNS)}, posture_<joint>_deg (10), "
                         f"{', '.join(SADDLE_COLUMNS)}")
    if len(set(header)) != len(header):
        raise ValueError(f"{p}: a column appears twice in the header")
    data = _numbers(p, header, rows[1:])
    return _table(p, header, data, angle_limits_deg)


def _known() -> set:
    w, q = _table_columns()
    return {*w, *q, *RIDER_COLUMNS, *SADDLE_COLUMNS}


def _numeric(row) -> bool:
    try:
        [float(x) for x in row]
    except ValueError:
        return False
    return True


def _numbers(p, header, rows) -> np.ndarray:
    if not rows:
        raise ValueError(f"{p}: a design needs at least one member (a line under the header)")
    out = np.empty((len(rows), len(header)))
    for i, r in enumerate(rows):
        if len(r) != len(header):
            raise ValueError(f"{p}: line {i + 2} has {len(r)} values for {len(header)} columns")
        for k, x in enumerate(r):
            try:
                out[i, k] = float(x)
            except ValueError:
                raise ValueError(f"{p}: column {header[k]!r}, line {i + 2}: {x!r} is not a number") from None
            if not np.isfinite(out[i, k]):
                raise ValueError(f"{p}: column {header[k]!r}, line {i + 2}: {x!r} is not finite")
    return out


def _group(p, header, data, names, what):
    """The columns ``names`` as (B, len(names)), all or none of them."""
    have = [c for c in names if c in header]
    if not have:
        return None
    if len(have) != len(names):
        missing = [c for c in names if c not in header]
        raise ValueError(f"{p}: {what} needs all {len(names)} columns; missing {missing[0]!r}")
    return data[:, [header.index(c) for c in names]]


def _positive(p, header, data, name):
    if name not in header:
        return None
    v = data[:, header.index(name)]
    bad = np.flatnonzero(v <= 0)
    if bad.size:
        raise ValueError(f"{p}: column {name!r}, line {bad[0] + 2}: {v[bad[0]]} must be > 0")
    return v


def _table(p, header, data, angle_limits_deg) -> DesignTable:
    wcols, qcols = _table_columns()
    W = _group(p, header, data, wcols, "the weights")
    if W is not None:
        bad = np.argwhere(W < 0)
        if bad.size:
            i, k = bad[0]
            raise ValueError(f"{p}: column {wcols[k]!r}, line {i + 2}: {W[i, k]} < 0")
    Q = _group(p, header, data, qcols, "a posture")
    if Q is not None and angle_limits_deg is not None:
        lim = np.asarray(angle_limits_deg, dtype=np.float64)
        out = (Q < lim[:, 0]) | (Q > lim[:, 1])
        if out.any():
            i, j = np.argwhere(out)[0]
            raise ValueError(f"{p}: column {qcols[j]!r}, line {i + 2}: {Q[i, j]} deg is outside the "
                             f"joint's limits [{lim[j, 0]:g}, {lim[j, 1]:g}] deg")
    return DesignTable(
        weights=W, body_mass=_positive(p, header, data, "body_mass_factor"),
        height=_positive(p, header, data, "height_factor"),
        postures=None if Q is None else np.deg2rad(Q),
        saddle_amplitude=_positive(p, header, data, "saddle_amplitude_factor"),
        saddle_frequency=_positive(p, header, data, "saddle_frequency_hz"), columns=tuple(header),
        values=data)


def weights_design(W) -> DesignTable:
    """A weights-only design (B, 12) as a DesignTable."""
    from jrider.problem.core import TERM_NAMES
    return DesignTable(W, None, None, None, None, None, tuple(f"w_{t}" for t in TERM_NAMES), W)


def design_models(table: DesignTable, base_model):
    """The B riders of a design (a list of RiderModel), or None if it scales none."""
    if table.body_mass is None and table.height is None:
        return None
    from jrider.physics.model import scaled_model
    B = table.size
    m = np.ones(B) if table.body_mass is None else table.body_mass
    h = np.ones(B) if table.height is None else table.height
    return [scaled_model(base_model, body_mass=m[i], height=h[i]) for i in range(B)]


def design_saddles(table: DesignTable, make, defaults: dict):
    """The B saddle motions of a design, ``make(**defaults with the ranges times the
    amplitude factor and period = 1 / frequency)``, or None if it varies neither."""
    if table.saddle_amplitude is None and table.saddle_frequency is None:
        return None
    out = []
    for i in range(table.size):
        kw = {}
        if table.saddle_amplitude is not None:
            kw.update({k: defaults[k] * table.saddle_amplitude[i]
                       for k in ("vertical_range", "surge_range", "pitch_range")})
        if table.saddle_frequency is not None:
            kw["period"] = 1.0 / table.saddle_frequency[i]
        out.append(make(**kw))
    return out
