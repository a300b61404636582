"""Peer solvers on the same jrider functions: SciPy SLSQP, SciPy trust-constr and CasADi +
IPOPT, all with exact derivatives from JAX (jit-compiled once per problem structure; the
problem parameters are an argument, so new weights do not recompile).

    fns = jax_functions(nlp)                    # jit + compile, fns.compile_seconds
    r = slsqp(fns, params, x0)                  # PeerResult
    r = trust_constr(fns, params, x0)
    r = ipopt(fns, params, x0)                  # exact Hessian of the Lagrangian via JAX

The affine angle limits A a <= b(p) are passed as linear constraints (SLSQP: rows of an
'ineq' constraint with constant Jacobian; trust-constr: LinearConstraint; IPOPT: rows of g
with constant Jacobian). Violation is measured as jrider measures it:
max(|h|, g+, (A a - b)+) with the NLP's own constraint scaling.
"""
from __future__ import annotations

import time
import warnings
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import jrider  # noqa: F401  (float64)


class PeerResult(NamedTuple):
    """One peer solve: name, params (n,), objective J (unscaled), max_violation, iterations,
    status (the peer's own message/code), success (the peer's own flag), seconds (wall,
    warm: JAX compile excluded), evaluations (function calls, where known)."""

    name: str
    params: np.ndarray
    objective: float
    max_violation: float
    iterations: int
    status: str
    success: bool
    seconds: float
    evaluations: int


class JaxFunctions(NamedTuple):
    """Jitted functions of (x, p) -> numpy, for one NLP structure."""

    nlp: Any
    n: int
    ne: int
    ni: int
    A: np.ndarray          # (nl, n)
    fg: Callable           # (x, p) -> (f, grad)
    f: Callable
    cons: Callable         # (x, p) -> (h, g)  nonlinear parts
    cons_jac: Callable     # (x, p) -> (Jh, Jg)
    b: Callable            # p -> (nl,)
    hess_f: Callable       # (x, p) -> (n, n)
    hess_lag: Callable     # (x, p, sigma, lam_h, lam_g) -> (n, n)   sigma*f + lam.h + lam.g
    hess_cons: Callable    # (x, p, lam_h, lam_g) -> (n, n)
    compile_seconds: float  # first-order functions
    timing: dict           # {"hessian_compile_seconds": None until the Hessian is first used}


def _empty(x):
    return jnp.zeros((0,), x.dtype)


def jax_functions(nlp, params=None, *, hessians: bool = False) -> JaxFunctions:
    """Jit the NLP's objective, gradient, constraints and Jacobians and compile them (one
    call at x = 0; ``compile_seconds``). The exact Hessian of the Lagrangian (one
    function, ``jax.hessian``, for trust-constr and IPOPT) compiles on first use, or now
    with ``hessians=True``; its time goes to ``timing["hessian_compile_seconds"]``."""
    p0 = nlp.params if params is None else params
    n = nlp.n_params
    eq = nlp.equality if nlp.equality is not None else (lambda x, p: _empty(x))
    iq = nlp.inequality if nlp.inequality is not None else (lambda x, p: _empty(x))
    A = np.zeros((0, n)) if nlp.linear_A is None else np.asarray(nlp.linear_A, dtype=np.float64)
    lb = nlp.linear_b if nlp.linear_b is not None else (lambda p: jnp.zeros((0,)))

    f = lambda x, p: nlp.objective(x, p)
    fg = jax.jit(jax.value_and_grad(f))
    fj = jax.jit(f)
    cons = jax.jit(lambda x, p: (eq(x, p), iq(x, p)))
    cons_jac = jax.jit(lambda x, p: (jax.jacfwd(eq)(x, p), jax.jacfwd(iq)(x, p)))
    bj = jax.jit(lb)

    def lag(x, p, s, lh, lg):
        return s * f(x, p) + jnp.dot(lh, eq(x, p)) + jnp.dot(lg, iq(x, p))

    hl = jax.jit(jax.hessian(lag))
    ne = int(jax.eval_shape(eq, jnp.zeros(n), p0).shape[0])
    ni = int(jax.eval_shape(iq, jnp.zeros(n), p0).shape[0])

    x = jnp.zeros(n)
    t = time.perf_counter()
    jax.block_until_ready((fg(x, p0), fj(x, p0), cons(x, p0), cons_jac(x, p0), bj(p0)))
    dt = time.perf_counter() - t
    to_np = lambda fn: (lambda *a: jax.tree_util.tree_map(np.asarray, fn(*a)))
    timing = {"hessian_compile_seconds": None}

    def hess_lag(x, p, s, lh, lg):
        """Exact Hessian of s f + lh.h + lg.g (compiled on first use: minutes on the trot)."""
        if timing["hessian_compile_seconds"] is None:
            t0 = time.perf_counter()
            jax.block_until_ready(hl(jnp.zeros(n), p0, 1.0, jnp.zeros(ne), jnp.zeros(ni)))
            timing["hessian_compile_seconds"] = time.perf_counter() - t0
        return np.asarray(hl(x, p, s, lh, lg))

    if hessians:
        hess_lag(x, p0, 1.0, np.zeros(ne), np.zeros(ni))
    return JaxFunctions(nlp=nlp, n=n, ne=ne, ni=ni, A=A, fg=to_np(fg), f=to_np(fj), cons=to_np(cons),
                        cons_jac=to_np(cons_jac), b=to_np(bj),
                        hess_f=lambda x, p: hess_lag(x, p, 1.0, np.zeros(ne), np.zeros(ni)),
                        hess_lag=hess_lag,
                        hess_cons=lambda x, p, lh, lg: hess_lag(x, p, 0.0, lh, lg),
                        compile_seconds=dt, timing=timing)


def violation(fns: JaxFunctions, p, x) -> float:
    """max(|h|, g+, (A x - b)+), as jrider's Solution.max_violation."""
    h, g = fns.cons(x, p)
    parts = [np.abs(h), np.maximum(g, 0.0), np.maximum(fns.A @ x - fns.b(p), 0.0), [0.0]]
    return float(max(np.max(v) if np.size(v) else 0.0 for v in parts))


def _result(name, fns, p, x, iterations, status, success, seconds, evals=-1) -> PeerResult:
    x = np.asarray(x, dtype=np.float64)
    return PeerResult(name=name, params=x, objective=float(fns.f(x, p)),
                      max_violation=violation(fns, p, x), iterations=int(iterations),
                      status=str(status), success=bool(success), seconds=float(seconds),
                      evaluations=int(evals))


def _scale(fns, p, x0):
    J0 = float(fns.f(np.asarray(x0, float), p))
    return 1.0 / J0 if np.isfinite(J0) and J0 > 0 else 1.0


def slsqp(fns: JaxFunctions, p, x0, *, maxiter: int = 2000, ftol: float = 1e-12) -> PeerResult:
    """SciPy SLSQP (the analogue of fmincon's SQP), objective divided by J(x0)."""
    from scipy.optimize import minimize
    x0 = np.asarray(x0, dtype=np.float64)
    s = _scale(fns, p, x0)
    b = fns.b(p)
    A = fns.A
    cons = []
    if fns.ne:
        cons.append({"type": "eq", "fun": lambda x: fns.cons(x, p)[0], "jac": lambda x: fns.cons_jac(x, p)[0]})
    if fns.ni:
        cons.append({"type": "ineq", "fun": lambda x: -fns.cons(x, p)[1], "jac": lambda x: -fns.cons_jac(x, p)[1]})
    if A.shape[0]:
        cons.append({"type": "ineq", "fun": lambda x: b - A @ x, "jac": lambda x: -A})

    def fun(x):
        v, g = fns.fg(x, p)
        return float(v) * s, np.asarray(g) * s

    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = minimize(fun, x0, jac=True, method="SLSQP", constraints=cons,
                     options={"maxiter": maxiter, "ftol": ftol})
    dt = time.perf_counter() - t
    return _result("slsqp", fns, p, r.x, r.nit, f"{r.status}: {r.message}", r.success, dt, r.nfev)


def trust_constr(fns: JaxFunctions, p, x0, *, maxiter: int = 500, gtol: float = 1e-8,
                 xtol: float = 1e-12) -> PeerResult:
    """SciPy trust-constr with exact Hessians (objective and constraints) from JAX."""
    from scipy.optimize import LinearConstraint, NonlinearConstraint, minimize
    x0 = np.asarray(x0, dtype=np.float64)
    s = _scale(fns, p, x0)
    cons = []
    if fns.ne:
        cons.append(NonlinearConstraint(lambda x: fns.cons(x, p)[0], 0.0, 0.0,
                                        jac=lambda x: fns.cons_jac(x, p)[0],
                                        hess=lambda x, v: fns.hess_cons(x, p, v, np.zeros(fns.ni))))
    if fns.ni:
        cons.append(NonlinearConstraint(lambda x: fns.cons(x, p)[1], -np.inf, 0.0,
                                        jac=lambda x: fns.cons_jac(x, p)[1],
                                        hess=lambda x, v: fns.hess_cons(x, p, np.zeros(fns.ne), v)))
    if fns.A.shape[0]:
        cons.append(LinearConstraint(fns.A, -np.inf, fns.b(p)))

    def fun(x):
        v, g = fns.fg(x, p)
        return float(v) * s, np.asarray(g) * s

    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = minimize(fun, x0, jac=True, hess=lambda x: fns.hess_f(x, p) * s, method="trust-constr",
                     constraints=cons, options={"maxiter": maxiter, "gtol": gtol, "xtol": xtol})
    dt = time.perf_counter() - t
    return _result("trust-constr", fns, p, r.x, r.nit, f"{r.status}: {r.message}", r.success, dt, r.nfev)


# --------------------------------------------------------------------- CasADi + IPOPT
def _casadi_callbacks(fns: JaxFunctions, p):
    """casadi Callbacks around the jitted JAX functions: f, g = [h; g; A x] and the
    exact derivatives IPOPT asks for (grad_f, jac_g, hess_lag)."""
    import casadi as ca

    n, ne, ni, A = fns.n, fns.ne, fns.ni, fns.A
    m = ne + ni + A.shape[0]
    D = ca.Sparsity.dense
    sx, sp = D(n, 1), D(0, 1)

    class _CB(ca.Callback):
        """A casadi function around a numpy function; ``jac`` (optional): a function of
        the same inputs returning d(output 0)/dx, which casadi gets through
        has_jacobian/get_jacobian (first derivatives; IPOPT's Hessian comes separately)."""

        def __init__(self, name, ins, outs, fn, jac=None, names=None):
            ca.Callback.__init__(self)
            self._ins, self._outs, self._fn, self._jac = ins, outs, fn, jac
            self._names = names
            self._keep = []
            self.construct(name, {})

        def has_jacobian(self):
            return self._jac is not None

        def get_jacobian(self, name, inames, onames, opts):
            m_out = self._outs[0].size1()
            ins = list(self._ins) + list(self._outs)
            outs = [D(m_out, n), D(m_out, 0)]
            jac = self._jac
            cb = _CB(name, ins, outs, lambda x, _p, _o: [jac(x), np.zeros((m_out, 0))],
                     names=(list(inames), list(onames)))
            self._keep.append(cb)
            return cb

        def get_n_in(self):
            return len(self._ins)

        def get_n_out(self):
            return len(self._outs)

        def get_sparsity_in(self, i):
            return self._ins[i]

        def get_sparsity_out(self, i):
            return self._outs[i]

        def get_name_in(self, i):
            return self._names[0][i] if self._names else ("x", "p", "lam_f", "lam_g")[i]

        def get_name_out(self, i):
            return self._names[1][i] if self._names else ("o0", "o1")[i]

        def eval(self, arg):
            return self._fn(*[np.asarray(a.full()).ravel() if a.numel() else np.zeros(0) for a in arg])


    def g_all(x):
        h, g = fns.cons(x, p)
        return np.concatenate([h, g, A @ x])

    def jac_all(x):
        Jh, Jg = fns.cons_jac(x, p)
        return np.vstack([Jh.reshape(ne, n), Jg.reshape(ni, n), A])

    counter = {"f": 0}

    def f_eval(x, _p):
        counter["f"] += 1
        return [float(fns.f(x, p))]

    def grad_eval(x, _p):
        v, g = fns.fg(x, p)
        return [float(v), g.reshape(1, n)]

    def jac_eval(x, _p):
        return [g_all(x), jac_all(x)]

    def hess_eval(x, _p, sig, lam):
        H = fns.hess_lag(x, p, float(sig[0]), lam[:ne], lam[ne:ne + ni])
        return [ca.DM(ca.triu(ca.DM(H)))]

    cbs = dict(
        f=_CB("jr_f", [sx, sp], [D(1, 1)], f_eval, jac=lambda x: fns.fg(x, p)[1].reshape(1, n)),
        g=_CB("jr_g", [sx, sp], [D(m, 1)], lambda x, _p: [g_all(x)], jac=jac_all),
        grad_f=_CB("jr_grad_f", [sx, sp], [D(1, 1), D(1, n)], grad_eval),
        jac_g=_CB("jr_jac_g", [sx, sp], [D(m, 1), D(m, n)], jac_eval),
        hess_lag=_CB("jr_hess_lag", [sx, sp, D(1, 1), D(m, 1)], [ca.Sparsity.upper(n)], hess_eval),
    )
    return cbs, counter, m


def ipopt(fns: JaxFunctions, p, x0, *, hessian: str = "exact", tol: float = 1e-8,
          max_iter: int = 3000, print_level: int = 0, options: dict | None = None) -> PeerResult:
    """CasADi + IPOPT on the JAX functions through casadi Callbacks with exact first
    derivatives and the exact Hessian of the Lagrangian (``hessian="exact"``), or
    IPOPT's limited-memory BFGS (``hessian="limited-memory"``); ``options``: more IPOPT
    options by name (e.g. ``{"mu_strategy": "adaptive"}``)."""
    import casadi as ca
    x0 = np.asarray(x0, dtype=np.float64)
    cbs, counter, m = _casadi_callbacks(fns, p)
    x = ca.MX.sym("x", fns.n)
    pp = ca.MX.sym("p", 0, 1)
    nlp = {"x": x, "p": pp, "f": cbs["f"](x, pp), "g": cbs["g"](x, pp)}
    opts = {"ipopt.print_level": print_level, "print_time": False, "ipopt.tol": tol,
            "ipopt.constr_viol_tol": tol, "ipopt.max_iter": max_iter,
            "grad_f": cbs["grad_f"], "jac_g": cbs["jac_g"]}
    if hessian == "exact":
        opts["hess_lag"] = cbs["hess_lag"]
    else:
        opts["ipopt.hessian_approximation"] = "limited-memory"
    opts.update({f"ipopt.{k}": v for k, v in (options or {}).items()})
    solver = ca.nlpsol("ipopt_jrider", "ipopt", nlp, opts)
    b = fns.b(p)
    lbg = np.concatenate([np.zeros(fns.ne), np.full(fns.ni, -np.inf), np.full(b.size, -np.inf)])
    ubg = np.concatenate([np.zeros(fns.ne), np.zeros(fns.ni), b])
    t = time.perf_counter()
    sol = solver(x0=x0, lbg=lbg, ubg=ubg)
    dt = time.perf_counter() - t
    st = solver.stats()
    solver._cbs = cbs                                    # keep the callbacks alive
    return _result(f"ipopt-{hessian}", fns, p, np.asarray(sol["x"]).ravel(), st.get("iter_count", -1),
                   st.get("return_status", "?"), st.get("success", False), dt, counter["f"])


PEERS = {"slsqp": slsqp, "trust-constr": trust_constr, "ipopt": ipopt}
