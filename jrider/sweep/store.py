"""A sweep's members kept on disk as they finish, so that a sweep that is killed keeps
what it solved and a later call resumes it (``sweep(..., store=PATH, resume=True)``).

    PATH/manifest.json         format, the sweep's fingerprint, the member count
    PATH/shard-000000.npz ...  members (k,) and every leaf of their (Solution, terms,
                               raw_terms), (k, ...) each

A shard is written to a temporary name and renamed, so a shard on disk is whole: a kill
at any instant loses at most the members not yet in a shard. The fingerprint hashes
everything that decides a member's result (the problem's structure and parameters, the
varied fields, the starts, the solver options); a store written for another sweep is
refused, and nothing in it is touched.
"""
from __future__ import annotations

import dataclasses
import glob
import hashlib
import json
import os
from typing import NamedTuple, Optional

import jax
import numpy as np

from jrider.solver import Solution
from jrider.solver.result import KKT

FORMAT = "jrider-sweep-store/1"
MANIFEST = "manifest.json"


class StoreError(ValueError):
    """A store that cannot be used for this sweep (another sweep's, or unreadable)."""


class Stored(NamedTuple):
    """The members found in a store: members (k,) sorted, and their (Solution, terms,
    raw_terms) host trees with leading axis k (None when k = 0)."""

    members: np.ndarray
    outputs: Optional[tuple]


# ----------------------------------------------------------------- fingerprint
def _digest_leaves(h, tree) -> None:
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    h.update(str(treedef).encode())
    for v in leaves:
        a = np.ascontiguousarray(np.asarray(v))
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())


def fingerprint(problem, nlp, base, varied: dict, x0, options, warm_start: bool = False) -> str:
    """sha256 of what decides every member's result: the jrider version, the problem's
    structure (its summary, or the NLP's sizes for a bare NLP), the base ProblemParams, the varied
    fields {name: (B, ...)}, the starts (B, n) and the solver options (and warm_start, if set)."""
    from jrider._version import __version__
    h = hashlib.sha256()
    h.update(json.dumps(_identity(problem, nlp, __version__), sort_keys=True, default=str).encode())
    _digest_leaves(h, base)
    h.update(json.dumps(sorted(varied)).encode())
    _digest_leaves(h, varied)
    _digest_leaves(h, np.asarray(x0))
    h.update(repr(dataclasses.asdict(options) if dataclasses.is_dataclass(options) else options).encode())
    if warm_start:
        h.update(b"warm_start")
    return h.hexdigest()


def _identity(problem, nlp, version: str) -> dict:
    """The structure of a Problem (its parameters are hashed as leaves), or a bare NLP's
    sizes and functions' names."""
    if problem is None:
        fns = {k: _function_name(getattr(nlp, k, None)) for k in ("residual", "equality", "inequality")}
        return {"jrider": version, "nlp": int(nlp.n_params), **fns}
    return {"jrider": version, "name": problem.name, "spec": repr(problem.spec),
            "grid": np.asarray(problem.grid).tolist(), "limits": problem.limits,
            "path_slots": int(problem.path_slots), "conditions": repr(problem.conditions),
            "formulation": problem.formulation, "angle_bounds": repr(problem.angle_bounds),
            "torque_constraints": bool(problem.torque_constraints), "n_gauss": int(problem.n_gauss)}


def _function_name(f) -> str:
    """A function's module and qualified name (of a partial: of its function), stable
    across processes (a repr holds an address)."""
    f = getattr(f, "func", f)
    return f"{getattr(f, '__module__', '')}.{getattr(f, '__qualname__', type(f).__name__)}"


# ----------------------------------------------------------------- the tree of a member
def _structure(with_terms: bool):
    fields = {f: 0 for f in Solution._fields}
    sol = Solution(**dict(fields, kkt=KKT(*([0] * len(KKT._fields)))))
    return jax.tree_util.tree_structure((sol, 0, 0) if with_terms else (sol, None, None))


def _names(treedef) -> list:
    template = jax.tree_util.tree_unflatten(treedef, [0] * treedef.num_leaves)
    return [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(template)[0]]


# ----------------------------------------------------------------- the store
class Store:
    """The store at ``path`` for the sweep with ``fingerprint`` of ``size`` members.

    open(resume=False) creates it (refusing a folder that already holds a store or other
    files); open(resume=True) accepts an existing store of the same sweep (else
    StoreError) or creates one."""

    def __init__(self, path: str, fingerprint: str, size: int, with_terms: bool):
        self.path, self.fingerprint, self.size = str(path), fingerprint, int(size)
        self.treedef = _structure(with_terms)
        self.names = _names(self.treedef)
        self._next_shard = 0

    # -- opening
    def open(self, *, resume: bool) -> "Store":
        manifest = os.path.join(self.path, MANIFEST)
        if os.path.exists(manifest):
            if not resume:
                raise StoreError(f"{self.path} already holds a sweep's members; pass resume=True "
                                 f"(jrider sweep --resume) to continue it, or another folder")
            self._check(manifest)
        else:
            # a folder may already hold the stores of earlier stages (x0="coarse" keeps its
            # own in store/coarse), nothing else
            entries = os.listdir(self.path) if os.path.isdir(self.path) else []
            foreign = [e for e in entries if not os.path.exists(os.path.join(self.path, e, MANIFEST))]
            if foreign:
                raise StoreError(f"{self.path} is not empty and holds no sweep store "
                                 f"({MANIFEST} missing; it holds {sorted(foreign)[:3]}); nothing was written")
            os.makedirs(self.path, exist_ok=True)
            _write_atomic(manifest, json.dumps({"format": FORMAT, "fingerprint": self.fingerprint,
                                                "members": self.size, "leaves": self.names},
                                               indent=2).encode())
        shards = self._shards()
        self._next_shard = 1 + max((_shard_number(s) for s in shards), default=-1)
        return self

    def _check(self, manifest: str) -> None:
        try:
            with open(manifest) as fh:
                m = json.load(fh)
        except (OSError, ValueError) as e:
            raise StoreError(f"{manifest} is unreadable ({e}); nothing was touched") from None
        if m.get("format") != FORMAT:
            raise StoreError(f"{manifest}: format {m.get('format')!r}, this jrider writes {FORMAT!r}")
        if m.get("fingerprint") != self.fingerprint or int(m.get("members", -1)) != self.size:
            raise StoreError(f"{self.path} holds the members of another sweep ({m.get('members')} "
                             f"members, fingerprint {str(m.get('fingerprint'))[:12]}..., this one: "
                             f"{self.size} members, {self.fingerprint[:12]}...): another design, "
                             f"problem or solver options; refused, nothing was touched")
        if m.get("leaves") != self.names:
            raise StoreError(f"{manifest}: its members have other fields than this sweep's")

    def _shards(self) -> list:
        return sorted(glob.glob(os.path.join(self.path, "shard-*.npz")))

    # -- reading and writing
    def load(self) -> Stored:
        """Every member in the store (a member in two shards: the later one)."""
        got: dict = {}
        for f in self._shards():
            with np.load(f) as z:
                members = z["members"]
                leaves = [z[f"leaf{k}"] for k in range(len(self.names))]
            for j, i in enumerate(members):
                got[int(i)] = [v[j] for v in leaves]
        if not got:
            return Stored(np.zeros(0, int), None)
        members = np.array(sorted(got))
        if members[-1] >= self.size:
            raise StoreError(f"{self.path}: member {members[-1]} beyond this sweep's {self.size}")
        leaves = [np.stack([got[i][k] for i in members]) for k in range(len(self.names))]
        return Stored(members, jax.tree_util.tree_unflatten(self.treedef, leaves))

    def write(self, members, outputs) -> None:
        """A shard of members (k,) and their (Solution, terms, raw_terms), leading axis k."""
        leaves = jax.tree_util.tree_leaves(outputs)
        if len(leaves) != len(self.names):
            raise ValueError(f"a member has {len(leaves)} fields, the store {len(self.names)}")
        arrays = {"members": np.asarray(members, dtype=np.int64)}
        arrays.update({f"leaf{k}": np.asarray(v) for k, v in enumerate(leaves)})
        path = os.path.join(self.path, f"shard-{self._next_shard:06d}.npz")
        tmp = path + ".partial"
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        self._next_shard += 1


def _shard_number(path: str) -> int:
    return int(os.path.basename(path)[len("shard-"):-len(".npz")])


def _write_atomic(path: str, data: bytes) -> None:
    tmp = path + ".partial"
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
