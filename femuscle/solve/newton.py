"""Quasi-static Newton solver with line search, adaptive load stepping and a tangent predictor.

Per increment t_n -> t_{n+1}:

1. **Predictor** (iteration 0): at the converged state u_n, with the loads of t_{n+1}, solve
   K_ff du_f = -(R_f + K_fp du_p), where du_p is the increment of the prescribed displacements.
   The free nodes thus move consistently with the boundary (a large rotation of an insertion
   does not shear the first element layer to inversion).
2. **Newton** with the consistent tangent; each update goes through a line search on
   s(eta) = du . R(u + eta du) (secant steps, and halving while any Gauss point has J <= 0).
3. **Convergence** when all three hold (defaults in :class:`SolverSettings`):
   ||R_f|| <= rtol * R_ref (R_ref = max of the first residual, the reaction/external force norm),
   |du . R| <= etol * |du_0 . R_0| (energy), ||du|| <= dtol * ||u - u_n|| (displacement); or
   ||R_f|| <= atol.
   When a force term updates its multipliers at convergence (augmented Lagrangian contact; one
   term or all that ask, setting ``al_update``), Newton continues from there with a fresh budget
   of ``max_iter`` iterations. When none asks, a term whose AL loop stalled in the increment may
   start a new round (its optional ``al_retry``; contact terms: ``al_rounds``).
4. **Failure** (a step along which every line-search trial inverts an element or, with
   ``ls_energy``, raises the energy, also after ``shift_retries`` retries with a growing diagonal
   shift of the tangent; a residual that grows by ``div_factor``; NaN; or ``max_iter`` iterations since the last multiplier update): the increment is halved and retried from u_n, up to
   ``max_cutbacks`` times in a row; then :class:`ConvergenceError` carries the last converged
   state. An increment that converged in at most ``opt_iter`` iterations lets the next grow by
   ``growth``.

Optional viscous stabilisation (``stabilisation`` > 0, :mod:`femuscle.solve.stabilisation`) adds
a damping force against the motion within an increment, to every increment or only to those
retried after ``stabilise_after`` cut-backs; a predictor that moves a free dof more than
``predictor_bound`` times the largest prescribed increment and more than 10 % of the model's size
(a near-singular tangent) is discarded.

Every converged increment is handed to the ``callbacks`` (writers) at once, so nothing that
converged is lost when a later increment fails.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numba
import numpy as np
import scipy.sparse as sp
from threadpoolctl import threadpool_limits

from femuscle.errors import ConvergenceError, ParameterError
from femuscle.fem.assembly import GrowingPattern, build_pattern, element_matvec, scatter_matrix, scatter_vector
from femuscle.solve.linear import LinearSolverError, make_solver
from femuscle.solve.problem import Problem, Step


@dataclass
class SolverSettings:
    """Newton and stepping settings (dimensionless unless stated)."""

    rtol: float = 1e-9
    etol: float = 1e-12
    dtol: float = 1e-8
    atol: float = 0.0  # N: absolute residual floor; the model's round-off level is always added
    max_iter: int = 25
    line_search: bool = True
    ls_tol: float = 0.9  # accept eta = 1 when |s(1)| <= ls_tol |s(0)|
    ls_max: int = 6
    #: line-search trials must also lower the energy (Armijo); see NewtonSolver._line_search
    ls_energy: bool = False
    #: factorise K + delta |diag K| where K has negative eigenvalues (PARDISO's inertia; no
    #: effect with the SciPy fallback, which reports none); see NewtonSolver._solve. delta
    #: starts at inertia_delta0 (or a decade below the last shift that worked) and grows x10.
    #: Off by default: it makes Newton look for a minimum of the discrete energy, and with the
    #: seed's law the Q1P0 element has spurious minima (intra-element volume modes) below states
    #: that plain Newton finds as saddles
    #: (tests/test_solver_inertia.py, docs/knee_notebook.md)
    inertia_correction: bool = False
    inertia_delta0: float = 1e-6
    #: after two iterations in a row whose tangent needed a shift, start from the shift one
    #: decade below the last without factorising the unshifted tangent first (one factorisation
    #: fewer per corrected iteration; the unshifted tangent is tried again once the shift is
    #: down to inertia_delta0); see NewtonSolver._solve
    inertia_skip_unshifted: bool = True
    #: when no line-search trial along a step is admissible, the step is computed again with the
    #: tangent shifted by 10x the last shift (at least 1e-3 |diag K|), growing x10, up to this
    #: many times before the increment is cut back (0: cut back at once); see
    #: NewtonSolver._increment
    shift_retries: int = 3
    max_cutbacks: int = 8
    opt_iter: int = 6
    growth: float = 1.5
    div_factor: float = 1e6
    predictor: bool = True
    #: the predictor is discarded when it moves a free dof more than this times the largest
    #: prescribed increment (and more than 10 % of the model's size)
    predictor_bound: float = 20.0
    #: viscous stabilisation zeta (dimensionless, 0 = off): femuscle.solve.stabilisation
    stabilisation: float = 0.0
    #: apply it only to increments retried after at least this many consecutive cut-backs
    #: (0: to every increment)
    stabilise_after: int = 0
    #: the damping acts on the motion away from "last" (the last converged state, as Abaqus'
    #: STABILIZE; default) or "predictor" (the increment's predicted state: no drag on driven
    #: motion, but a poor prediction on a large increment is then held; docs/knee_notebook.md)
    stabilise_about: str = "last"
    #: re-solve the last increment of every step without damping (a static end state), after up
    #: to ``relax_holds`` damped increments at the held load when that fails at once
    relax_at_step_end: bool = True
    relax_holds: int = 30
    linear_solver: str = "auto"
    #: PARDISO's threads; None: as many as numba's kernels have (the case's ``threads``,
    #: ``--threads``, or all cores). PARDISO runs in its reproducibility mode: the result does not
    #: depend on the count (femuscle.solve.linear)
    linear_threads: int | None = None
    progress: bool = True
    #: at a converged state, "first": the first force term (in order) whose AL multipliers need
    #: an update updates, one term per Newton solve; "all": every such term updates at once
    al_update: str = "first"

    def __post_init__(self) -> None:
        if self.atol < 0:
            raise ParameterError(f"solver setting atol must be >= 0, got {self.atol}")
        for name in ("rtol", "etol", "dtol", "growth", "predictor_bound", "inertia_delta0"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"solver setting {name} must be positive, got {getattr(self, name)}")
        if not (np.isfinite(self.stabilisation) and self.stabilisation >= 0):
            raise ParameterError(f"solver setting stabilisation must be >= 0, got {self.stabilisation}")
        if self.stabilise_about not in ("predictor", "last"):
            raise ParameterError(f"solver setting stabilise_about must be 'predictor' or 'last', got "
                                 f"{self.stabilise_about!r}")
        if self.al_update not in ("first", "all"):
            raise ParameterError(f"solver setting al_update must be 'first' or 'all', got {self.al_update!r}")
        if self.linear_threads is not None and self.linear_threads < 1:
            raise ParameterError(f"solver setting linear_threads must be >= 1, got {self.linear_threads}")
        if self.relax_holds < 0:
            raise ParameterError(f"solver setting relax_holds must be >= 0, got {self.relax_holds}")
        if self.stabilise_after < 0:
            raise ParameterError(f"solver setting stabilise_after must be >= 0, got {self.stabilise_after}")
        if self.shift_retries < 0:
            raise ParameterError(f"solver setting shift_retries must be >= 0, got {self.shift_retries}")
        if self.max_iter < 1 or self.max_cutbacks < 0:
            raise ParameterError("solver settings: max_iter >= 1 and max_cutbacks >= 0 required")


@dataclass
class StepResult:
    """One converged state. Arrays: u (N, 3) m; reactions {set: (3,) N}; gauss output
    (cauchy_stress (E, G, 3, 3) Pa, J (E, G), fibre_stretch (E, G), fibre_direction_current
    (E, G, 3), theta (E,)); residual_history: ||R_f|| per iteration (N)."""

    index: int
    time: float
    u: np.ndarray
    reactions: dict[str, np.ndarray]
    iterations: int
    residual_history: list[float]
    gauss: dict[str, np.ndarray] = field(default_factory=dict)
    activation: np.ndarray | None = None
    energy: float = 0.0
    point_data: dict[str, np.ndarray] = field(default_factory=dict)
    term_summary: dict[str, float] = field(default_factory=dict)
    inertia: tuple[int, int] | None = None
    #: per force term, the state it needs to resume (e.g. contact multipliers), or None
    term_state: list | None = None
    #: the increment (load units) the solver takes next from this state, after its growth rule;
    #: a resumed run starts from it, so that it takes the uninterrupted run's increments
    next_dt: float | None = None


class _Increment(Exception):
    """Internal: an increment failed (reason in args[0])."""


class _NoDescent(_Increment):
    """Internal: no line-search trial along the step was admissible (every one raised the
    energy or inverted an element)."""


class NewtonSolver:
    """Solves a :class:`Problem` over a list of :class:`Step` objects."""

    def __init__(self, problem: Problem, settings: SolverSettings | None = None,
                 callbacks: Sequence[Any] = (), log: Callable[[str], None] | None = None) -> None:
        self.problem = problem
        self.model = problem.model
        self.settings = settings or SolverSettings()
        self.callbacks = list(callbacks)
        self._log_fn = log
        threads = self.settings.linear_threads
        self.linear = make_solver(self.settings.linear_solver, numba.get_num_threads() if threads is None else threads)
        self.pattern = build_pattern(self.model.element_cells, self.model.n_nodes, problem.fixed_dofs,
                                     upper=self.linear.upper)
        self._grown = GrowingPattern(self.pattern)
        self.free = np.flatnonzero(self.pattern.free_index >= 0)
        self._data = np.zeros(self.pattern.nnz)
        self._fint = np.zeros(self.model.n_dofs)
        self._kv = np.zeros(self.model.n_dofs)
        #: the diagonal shift delta of the last corrected solve (None: the tangent was used as is)
        self.last_correction: float | None = None
        #: the shift that made the most recent corrected tangent positive definite: the next
        #: correction's search starts one decade below it (warm start, IPOPT's rule)
        self._delta_found: float | None = None
        self._corrected_run = 0  # how many solves in a row used a shifted tangent
        #: (positive, negative) eigenvalue counts of the last factorised tangent (PARDISO only)
        self.tangent_inertia: tuple[int, int] | None = None
        #: seconds and counts; n_iterations counts every Newton iteration, also those of increments
        #: that were cut back; n_factorize also the inertia correction's shifted factorisations;
        #: n_analysis the linear solver's symbolic analyses (PARDISO; one per sparsity pattern)
        self.timings = {"assembly": 0.0, "factorize": 0.0, "solve": 0.0, "n_assembly": 0, "n_factorize": 0,
                        "n_iterations": 0, "n_analysis": 0}
        self.results: list[StepResult] = []
        #: running means of an evaluation's wall time with and without the tangent (s), and of
        #: how often the line search does not keep its first (full-step) trial
        self._eval_cost: dict[str, float | None] = {"tangent": None, "residual": None}
        self._p_not_full = 0.5
        self._stab = None
        self._stab_on = False
        self._zeta_on = False  # the current step is damped
        self._dt_ref = 1.0
        self._cutbacks = 0
        self._size = float(np.ptp(self.model.mesh.nodes, axis=0).max()) if self.model.n_nodes else 1.0
        if self.settings.stabilisation > 0:
            self._stabiliser(self.settings.stabilisation)

    # -- small helpers -------------------------------------------------------------------
    def log(self, msg: str) -> None:
        if self._log_fn is not None:
            self._log_fn(msg)
        for cb in self.callbacks:
            fn = getattr(cb, "on_log", None)
            if fn is not None:
                fn(msg)

    def _evaluate(self, u: np.ndarray, t: float, act: np.ndarray, tangent: bool):
        """Global residual R = f_int + f_terms - f_ext (3N,), tangent data (or None), energy, min J."""
        t0 = _time.perf_counter()
        fe, ke, en, minj = self.model.element_arrays(u, act, tangent)
        scatter_vector(fe, self.pattern.edofs, self._fint)
        R = self._fint - self.problem.external_force(t)
        energy = float(en.sum()) - float(self.problem.external_force(t) @ u)
        Kterm = None
        if self.problem.terms:
            x = self.model.mesh.nodes + u.reshape(-1, 3)
            for term in self.problem.terms:
                # a term that can skip its tangent (contact: the sparse matrix) does so when
                # none is wanted
                resid = None if tangent else getattr(term, "residual", None)
                e_t, r_t, k_t = term.evaluate(x, t) if resid is None else (*resid(x, t), None)
                energy += e_t
                R = R + r_t
                if tangent and k_t is not None:
                    Kterm = k_t if Kterm is None else Kterm + k_t
        if self._stab_on:
            x = self.model.mesh.nodes + u.reshape(-1, 3)
            e_t, r_t, k_t = self._stab.evaluate(x)
            energy += e_t
            R = R + r_t
            if tangent:
                Kterm = k_t if Kterm is None else Kterm + k_t
        data = None
        if tangent:
            scatter_matrix(ke, self.pattern.position, self._data)
            data = self._data
        dt = _time.perf_counter() - t0
        self.timings["assembly"] += dt
        # running mean cost of each kind of evaluation (the line search's choice, below)
        kind = "tangent" if tangent else "residual"
        c = self._eval_cost[kind]
        self._eval_cost[kind] = dt if c is None else 0.9 * c + 0.1 * dt
        self.timings["n_assembly"] += 1
        return R, data, Kterm, energy, float(minj.min())

    def _matrix(self, data: np.ndarray, Kterm) -> sp.csr_matrix:
        """The free-dof tangent: element part plus the force terms' part, on a pattern that only
        grows (:class:`GrowingPattern`: the linear solver's analysis is reused while contact
        pairs come and go)."""
        if Kterm is None:
            return self._grown.matrix(data, None)
        f = self.free
        Kf = sp.csr_matrix(Kterm)[f][:, f]
        if self.pattern.upper:
            Kf = sp.triu(Kf, format="csr")
        Kf.sum_duplicates()  # canonical: sorted, each entry once
        return self._grown.matrix(data, Kf)

    def _solve(self, data, Kterm, rhs_f: np.ndarray, correct_inertia: bool = False,
               min_shift: float | None = None) -> np.ndarray:
        """Solve K du = rhs on the free dofs. ``correct_inertia`` (setting ``inertia_correction``,
        PARDISO only): when the factorised tangent has negative eigenvalues, K + delta |diag K|
        is factorised instead, delta growing x10 from :meth:`_first_shift` until the inertia is
        positive (IPOPT's inertia correction, Wachter & Biegler 2006): the step is then a descent
        direction of the energy, so Newton heads for a stable equilibrium instead of a saddle;
        where K is positive definite (near a stable solution) the step is Newton's own.
        ``min_shift``: K + delta |diag K| with delta >= min_shift whatever K's inertia (the
        retry of a step along which the line search found no descent), growing x10 while the
        inertia (when known) is not positive."""
        A = self._matrix(data, Kterm)
        t0 = _time.perf_counter()
        # skip the unshifted factorisation where the tangent has been indefinite for the last two
        # solves (one corrected iteration, e.g. at the predicted state of an increment, is
        # often followed by a positive definite tangent and Newton's own quadratic steps)
        forced = min_shift is not None
        skip = forced or (correct_inertia and self.settings.inertia_skip_unshifted and self._corrected_run >= 2
                          and self._delta_found is not None and self._delta_found > self.settings.inertia_delta0)
        try:
            if skip:
                inertia = None
                self.tangent_inertia = None  # not known (the converged state's is computed at the end)
            else:
                self.linear.factorize(A)
                self.timings["n_factorize"] += 1
                inertia = getattr(self.linear, "inertia", None)
                self.tangent_inertia = inertia  # of the tangent itself, before any shift
            corrected_before, self._corrected_run = self._corrected_run, 0
            if skip or (correct_inertia and inertia is not None and inertia[1] > 0):
                # the shift goes onto A's own diagonal entries (same pattern: PARDISO's
                # symbolic analysis is reused)
                rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
                pos = np.nonzero(A.indices == rows)[0]
                d = np.abs(A.data[pos])
                delta = max(min_shift, self._first_shift()) if forced else self._first_shift()
                while True:
                    Ash = A.copy()
                    Ash.data[pos] += delta * d
                    self.linear.factorize(Ash)
                    self.timings["n_factorize"] += 1
                    shifted = getattr(self.linear, "inertia", None)
                    if shifted is None or shifted[1] == 0 or delta >= 1e3:
                        break
                    delta *= 10.0
                self.last_correction = delta
                self._delta_found = delta
                self._corrected_run = corrected_before + 1
        except LinearSolverError as exc:
            raise _Increment(str(exc)) from exc
        t1 = _time.perf_counter()
        x = self.linear.solve(rhs_f)
        t2 = _time.perf_counter()
        self.timings["factorize"] += t1 - t0
        self.timings["solve"] += t2 - t1
        self.timings["n_analysis"] = int(getattr(self.linear, "n_analysis", 0))
        if not np.all(np.isfinite(x)):
            raise _Increment("linear solve returned non-finite values (singular tangent)")
        return x

    def _converged_inertia(self, data, Kterm) -> None:
        """The tangent's inertia at a converged state when the last solve did not factorise the
        unshifted tangent (``inertia_skip_unshifted``): the results report it (negative
        eigenvalues = a saddle of the energy)."""
        if self.tangent_inertia is not None or self._corrected_run == 0:
            return
        A = self._matrix(data, Kterm)
        t0 = _time.perf_counter()
        try:
            self.linear.factorize(A)
        except LinearSolverError:
            return  # a singular tangent at the solution: the inertia stays unknown
        self.timings["factorize"] += _time.perf_counter() - t0
        self.timings["n_factorize"] += 1
        self.tangent_inertia = getattr(self.linear, "inertia", None)

    def _first_shift(self) -> float:
        """The first shift the inertia correction tries: ``inertia_delta0``, or one decade below
        the shift that worked last (Wachter & Biegler 2006, inertia correction: the shift needed
        changes slowly between iterations, so a search from delta0 each time repeats the same
        failed factorisations -- on the default rf_vi run more than half of all of them). The
        shift found is still the smallest of its decade grid that gives a positive definite
        matrix, as long as the shift needed does not fall by more than a decade from one
        correction to the next."""
        d0 = self.settings.inertia_delta0
        if self._delta_found is None:
            return d0
        return max(d0, 0.1 * self._delta_found)

    # -- one increment -------------------------------------------------------------------
    def _apply_params(self, t: float) -> None:
        p = self.problem.params_at(t)
        if p is not None:
            self.model.params[...] = p

    def _increment(self, u_n: np.ndarray, t_n: float, t1: float, hold_dt: float | None = None):
        """One increment t_n -> t1 from the converged u_n; ``hold_dt``: a damped increment at a held
        load (t_n == t1) with that pseudo increment (relaxation towards static equilibrium)."""
        s = self.settings
        pb = self.problem
        self._apply_params(t1)
        free = self.free
        act = pb.activation_at(t1)
        up_new = pb.prescribed(t1)
        up_old = pb.prescribed(t_n)
        dup = np.zeros_like(u_n)
        fixed = pb.fixed_dofs
        dup[fixed] = up_new[fixed] - up_old[fixed]
        x_pos = self.model.mesh.nodes + u_n.reshape(-1, 3)
        for term in pb.terms:
            term.begin_step(x_pos, t1)
        if hold_dt is not None:
            damped, about_last, dt_eff = self._stab is not None, True, float(hold_dt)
        else:
            damped = self._zeta_on and t1 > t_n and self._cutbacks >= s.stabilise_after
            about_last, dt_eff = s.stabilise_about == "last", t1 - t_n
        self._stab_on = damped and about_last
        if self._stab_on:
            self._stab.begin(x_pos, dt_eff, self._dt_ref)
        history: list[float] = []
        atol = s.atol + self.model.force_roundoff
        if free.size == 0:
            u = u_n + dup
            return u, 0, history, act
        # iteration 0: predictor from the converged state
        if s.predictor and np.any(dup != 0.0):
            R, data, Kt, en, jmin = self._evaluate(u_n, t1, act, True)
            element_matvec(self.model._ke, self.pattern.edofs, dup, self._kv)
            rhs = -(R + self._kv)
            if Kt is not None:
                rhs -= Kt @ dup
            du_f = self._solve(data, Kt, rhs[free])
            big = float(np.abs(du_f).max())
            # floor: 10 % of the model's size, so that tiny increments (and the relaxation of a
            # damped state) never trip the bound
            bound = max(s.predictor_bound * float(np.abs(dup[fixed]).max()), 0.1 * self._size) \
                if fixed.size else np.inf
            if big > bound:
                # a near-singular tangent (close to a limit point) turns the linear extrapolation
                # into a wild guess: start Newton from the rigidly moved boundary instead
                self.log(f"  predictor discarded: free motion {big:.3e} m against a bound of {bound:.3e} m "
                         "(near-singular tangent)")
                u = u_n + dup
            else:
                step = dup.copy()
                step[free] = du_f
                u = self._line_search_inversion(u_n, step, t1, act)
        else:
            u = u_n + dup
        if damped and not about_last:
            # damping about the predicted state: on a smooth path the converged state differs from
            # it only at second order in the increment, so the damping force vanishes with dt
            # there instead of dragging on the motion the boundary drives
            self._stab_on = True
            self._stab.begin(self.model.mesh.nodes + u.reshape(-1, 3), dt_eff, self._dt_ref)
        R, data, Kt, en, jmin = self._evaluate(u, t1, act, True)
        if jmin <= 0.0:
            raise _Increment(f"element inverted by the boundary increment (min J {jmin:.3g})")
        r_norm = float(np.linalg.norm(R[free]))
        reaction = float(np.linalg.norm(R[fixed])) if fixed.size else 0.0
        r_ref = max(r_norm, reaction, float(np.linalg.norm(pb.external_force(t1))), atol)
        history.append(r_norm)
        e_ref = None
        last_du = None
        it = 0
        it_pass = 0  # iterations before the current multiplier update
        while True:
            if not np.isfinite(r_norm):
                raise _Increment("residual is not finite")
            if r_norm > s.div_factor * r_ref:
                raise _Increment(f"residual diverged ({r_norm:.3e} N vs reference {r_ref:.3e} N)")
            if last_du is not None:
                du_norm = float(np.linalg.norm(last_du))
                inc_norm = float(np.linalg.norm((u - u_n)[free]))
                e_now = abs(float(last_du @ R[free]))
                conv_r = r_norm <= s.rtol * r_ref
                conv_e = e_now <= s.etol * e_ref if e_ref else True
                conv_d = du_norm <= s.dtol * max(inc_norm, 1e-300)
                if (conv_r and conv_e and conv_d) or r_norm <= atol:
                    x = self.model.mesh.nodes + u.reshape(-1, 3)
                    # the terms that updated their multipliers at this converged state: the
                    # first that asks for it ("first"), or every one that does ("all"); only
                    # when every term has settled, a term whose AL loop stalled meanwhile
                    # (perhaps through the others' updates) gets a new round (its al_retry)
                    upd = []
                    for hook in ("augment", "al_retry"):
                        for term in pb.terms:
                            ask = getattr(term, hook, None)
                            if ask is not None and ask(x, t1):
                                upd.append(term)
                                if s.al_update == "first":
                                    break
                        if upd:
                            break
                    if upd:
                        R, data, Kt, en, jmin = self._evaluate(u, t1, act, True)
                        r_norm = float(np.linalg.norm(R[free]))
                        r_ref = max(r_ref, r_norm)
                        history.append(r_norm)
                        last_du = None
                        # each multiplier update starts a new equilibrium solve with its own
                        # iteration budget (the terms bound the number of updates per increment)
                        why = "; ".join(getattr(t_, "last_update", "") for t_ in upd)
                        self.log(f"    multipliers updated after {it - it_pass} iterations: |R| {r_norm:.3e} N"
                                 + (f" ({why})" if why else ""))
                        it_pass = it
                        continue
                    self._converged_inertia(data, Kt)
                    return u, it, history, act
            elif r_norm <= atol:
                self._converged_inertia(data, Kt)
                return u, it, history, act
            if it - it_pass >= s.max_iter:
                raise _Increment(f"no convergence in {s.max_iter} iterations (residual {r_norm:.3e} N)")
            it += 1
            self.timings["n_iterations"] += 1
            self.last_correction = None
            du_f = self._solve(data, Kt, -R[free], correct_inertia=s.inertia_correction)
            if e_ref is None:
                e_ref = abs(float(du_f @ R[free])) or 1.0
            full_norm = float(np.linalg.norm(du_f))
            inertia = self.tangent_inertia
            neg = f"  neg.eig {inertia[1]}" if inertia is not None and inertia[1] > 0 else ""
            if inertia is None and self.last_correction is not None:
                neg = "  neg.eig ?"  # the unshifted tangent was not factorised
            if self.last_correction is not None:
                neg += f" (corrected, delta {self.last_correction:.0e})"
            state, retried = self._descend(u, du_f, R, t1, act, en)
            if retried is not None:
                full_norm, neg = retried
            u, R, data, Kt, jmin, du_f, en = state
            last_du = du_f
            r_norm = float(np.linalg.norm(R[free]))
            history.append(r_norm)
            du_norm = float(np.linalg.norm(du_f))
            # eta: the line-search factor (the step taken over Newton's full step)
            self.log(f"    iter {it:2d}  |R| {r_norm:.3e} N  |du| {du_norm:.3e} m  "
                     f"eta {du_norm / full_norm if full_norm > 0.0 else 1.0:.3g}  minJ {jmin:.4f}{neg}")

    def _descend(self, u, du_f, R, t, act, en: float):
        """The line search along du_f; when no trial is admissible, the step is computed again
        with the tangent shifted by a growing delta (setting ``shift_retries``) before the
        increment fails. Returns the accepted state of :meth:`_line_search` and, for a retried
        step, (its full norm, a note for the iteration log), else None."""
        s = self.settings
        retry, base = 0, max(self.last_correction or 0.0, 1e-4)
        retried = None
        while True:
            try:
                return self._line_search(u, du_f, R, t, act, en), retried
            except _NoDescent as exc:
                if retry >= s.shift_retries:
                    raise
                # a step that goes nowhere downhill: typically a nearly singular (barely
                # shifted) tangent throws a few nodes far along a soft mode; a larger shift
                # gives a shorter step closer to the steepest descent, which a smooth energy
                # always lowers -- cheaper than a cut-back, which throws away the increment's
                # iterations (docs/knee_notebook.md "Fewer factorisations per corrected iteration")
                retry += 1
                shift = base * 10.0 ** retry
                self.log(f"    {exc}: the step again with the tangent shifted by {shift:.0e} |diag K|")
                # a full-step trial may have overwritten the tangent's arrays: evaluate them
                # again at u (rare: a few retries per run)
                R, data, Kt, en, _ = self._evaluate(u, t, act, True)
                self.last_correction = None
                du_f = self._solve(data, Kt, -R[self.free], correct_inertia=s.inertia_correction, min_shift=shift)
                retried = (float(np.linalg.norm(du_f)), f"  (retry {retry}, delta {self.last_correction:.0e})")

    def _stabiliser(self, zeta: float):
        """The damping term (built once: its weights follow the reference mesh) set to zeta."""
        if self._stab is None:
            from femuscle.solve.stabilisation import ViscousStabilisation, nodal_damping_weights

            w = np.repeat(nodal_damping_weights(self.model.mesh, self.model.params[self.model.mat_of_elem, 0]), 3)
            w[self.problem.fixed_dofs] = 0.0
            self._stab = ViscousStabilisation(w, zeta)
        else:
            self._stab.zeta = float(zeta)
        return self._stab

    def _relax(self, u, t, iters, hist, info, dt_last: float):
        """The damped state at the end of a step re-solved without damping (the load held at t),
        so that step ends (e.g. the activated reference state) are static equilibria. When the
        undamped solve fails from the damped state (still far from rest), damped increments at the
        held load (pseudo increment: the step's last one, doubled after each held increment up to
        the step's nominal one, halved when one fails) let it settle first, up to ``relax_holds`` of them, with an undamped attempt after every
        fifth; when all fail the damped state is kept and the log says so."""
        s = self.settings
        holds = 0
        hold_dt = float(dt_last)
        while True:
            try:
                u_rel, it2, h2, _ = self._increment(u, t, t)  # t_n == t1: no damping
            except (_Increment, LinearSolverError) as exc:
                reason = str(exc)
            else:
                self.log(f"  relaxed to static equilibrium at the end of the step ({holds} damped holds, "
                         f"{it2} iterations without damping)")
                return u_rel, iters + it2, hist + h2, dict(info, stabilisation_force=0.0)
            if holds >= s.relax_holds:
                self.log(f"  the damped end-of-step state could not be relaxed to static equilibrium: {reason}")
                return u, iters, hist, info
            for _ in range(5):
                for _cut in range(6):
                    try:
                        u_h, it2, h2, _ = self._increment(u, t, t, hold_dt=hold_dt)
                        break
                    except (_Increment, LinearSolverError) as exc:
                        reason = str(exc)
                        hold_dt *= 0.5
                else:
                    self.log(f"  the damped end-of-step state could not be relaxed (a held increment failed: {reason})")
                    return u, iters, hist, info
                holds += 1
                hold_dt = min(2.0 * hold_dt, self._dt_ref)  # weaker damping as the state settles
                u, iters, hist = u_h, iters + it2, hist + h2
                info = self._stab.accept(self.model.mesh.nodes + u.reshape(-1, 3))
                self.log(f"  held increment {holds}: damping force {info['stabilisation_force']:.3e} N")

    def _line_search_inversion(self, u0, step, t, act):
        """Predictor: the prescribed part of ``step`` is applied in full; its free part is scaled
        down until no Gauss point inverts."""
        free = self.free
        eta = 1.0
        for _ in range(self.settings.ls_max + 4):
            u = u0 + step
            u[free] = u0[free] + eta * step[free]
            _, _, _, minj = self.model.element_arrays(u, act, False)
            if minj.min() > 0.0:
                return u
            eta *= 0.5
        raise _Increment("the boundary increment inverts elements whatever the free nodes do")

    def _line_search(self, u, du_f, R, t, act, e0: float):
        """Line search along du on s(eta) = du . R(u + eta du); returns the accepted state.

        eta = 1 is kept when |s(1)| <= ls_tol |s(0)| (always the case near the solution, so the
        quadratic rate is untouched); otherwise secant steps towards the root of s, and halving
        while any Gauss point inverts. With ``ls_energy`` a trial must also lower the energy by
        the Armijo amount (E(eta) <= E(0) + 1e-4 eta s(0), up to the energy's round-off): a
        root of s on a non-convex path can lie past an energy barrier (a jump into another
        well), which the test on s alone accepts."""
        s = self.settings
        free = self.free
        s0 = float(du_f @ R[free])
        eta = 1.0
        best_eta = None
        best_k = -1
        # the full step is evaluated with its tangent when that is cheaper on average than a
        # residual first and the tangent of the trial kept after (p_not_full x tangent <
        # residual): on the default knee mesh a tangent costs several residuals and 44 % of the
        # steps are shortened, on small meshes contact and overheads even the costs out; which
        # is chosen changes no number, only the time
        ct, cr = self._eval_cost["tangent"], self._eval_cost["residual"]
        first_tangent = ct is None or cr is None or self._p_not_full * ct < cr
        # allowance for the energy's round-off (a sum over all elements and terms)
        e_tol = 1e-10 * abs(e0) + 1e-14
        armijo = s.ls_energy and s0 < 0.0
        uphill = False  # some trial was valid but raised the energy
        rises: list[tuple[float, float]] = []  # (eta, E(eta) - E(0)) of the trials that did
        # trials that fail the energy test keep halving, up to twice ls_max in all
        for k in range(2 * s.ls_max + 1 if armijo else s.ls_max + 1):
            u_try = u.copy()
            u_try[free] += eta * du_f
            # shorter trials get the residual and energy alone (the same numbers), and the
            # tangent of the one kept is evaluated below when it was not evaluated with it
            R1, data, Kt, en, jmin = self._evaluate(u_try, t, act, k == 0 and first_tangent)
            if jmin <= 0.0 or not np.all(np.isfinite(R1[free])):
                eta *= 0.5
                continue
            if armijo and en > e0 + 1e-4 * eta * s0 + e_tol:
                uphill = True
                rises.append((eta, en - e0))
                eta *= 0.5
                continue
            best_eta, best_k = eta, k
            state = (u_try, R1, data, Kt, jmin, eta * du_f, en)
            if not s.line_search or k >= s.ls_max:
                break
            s1 = float(du_f @ R1[free])
            if abs(s1) <= s.ls_tol * abs(s0):
                break
            if armijo and s1 < 0.0:
                # the energy fell by the Armijo amount and is still falling at eta: a root of s
                # lies further on, if anywhere (the secant below would halve a steepening descent)
                break
            denom = s0 - s1
            xi = eta * s0 / denom if denom != 0.0 else -1.0
            if xi <= 0.0:
                eta *= 0.5
            elif xi >= 0.999 * eta:
                break
            else:
                eta = max(xi, 0.1 * eta)
        if best_eta is None:
            if uphill:
                # accepting such a step throws the iterate uphill (the residual jumps); a
                # cut-back is the better way on
                # the energy changes of the trials say why: rises that shrink with eta like
                # eta^2 mean a step too long for the curvature, rises that do not shrink a
                # jump (a non-smooth energy) along the step
                tail = ", ".join(f"{e:.1e}: {d:+.2e}" for e, d in rises[-3:])
                raise _NoDescent(f"no line-search trial lowers the energy (down to eta = {2.0 * eta:.1e}; "
                                 f"du.R = {s0:.3e} J, E(eta) - E(0) at eta {tail} J)")
            raise _NoDescent("every line-search trial inverts an element (J <= 0)")
        self._p_not_full = 0.9 * self._p_not_full + 0.1 * float(best_k != 0)
        if best_k != 0 or not first_tangent:  # the tangent of the trial kept is not evaluated yet
            u_try = u.copy()
            u_try[free] += best_eta * du_f
            R1, data, Kt, en, jmin = self._evaluate(u_try, t, act, True)
            state = (u_try, R1, data, Kt, jmin, best_eta * du_f, en)
        return state

    # -- the driver ----------------------------------------------------------------------
    def _reactions(self, R: np.ndarray) -> dict[str, np.ndarray]:
        Rn = R.reshape(-1, 3)
        return {label: Rn[nodes].sum(axis=0) for label, nodes in self.problem.reaction_groups.items()}

    def solve(self, steps: Sequence[Step], start: StepResult | None = None) -> list[StepResult]:
        """Run all steps; returns the converged states (also passed to the callbacks).

        BLAS runs single-threaded meanwhile: the solver's dot products and norms of long vectors
        (the line search's du.R, the convergence tests) go through numpy's BLAS, whose threaded
        ddot (above 10 000 entries in OpenBLAS) sums in another order with another thread count;
        with PARDISO in its reproducibility mode (femuscle.solve.linear) and numba's kernels exact for
        any thread count, a run then takes the same path whatever the machine's cores
        (tests/test_thread_independence.py)."""
        with threadpool_limits(limits=1, user_api="blas"):
            return self._solve_steps(steps, start)

    def _solve_steps(self, steps: Sequence[Step], start: StepResult | None) -> list[StepResult]:
        if not steps:
            raise ParameterError("at least one step is needed")
        s = self.settings
        model = self.model
        self._apply_params(0.0 if start is None else float(start.time))
        if start is None:
            t = 0.0
            u = self.problem.prescribed(0.0)
            index = 0
            resume_dt = None
            act = self.problem.activation_at(0.0)
            R, *_ = self._evaluate(u, 0.0, act, False)
            iters, hist = 0, []
            if self.free.size and np.linalg.norm(R[self.free]) > s.atol + self.model.force_roundoff:
                # the start is not in equilibrium (typically activation > 0 at load 0, which
                # prestresses the meshed reference): find the equilibrium at load 0 first
                self.log("load 0 is not an equilibrium state: solving for it first")
                try:
                    u, iters, hist, act = self._increment(u, 0.0, 0.0)
                except (_Increment, LinearSolverError) as exc:
                    raise ConvergenceError(
                        f"the initial state (load 0) is not in equilibrium and Newton could not find one: {exc}. "
                        f"Activation at load 0 is {float(act.max()):g}: ramp it from 0 in a step of its own.",
                        last_converged=None, load=0.0,
                    ) from None
                R, *_ = self._evaluate(u, 0.0, act, False)
            first = self._make_result(0, 0.0, u, R, iters, hist, act)
            self._emit(first)
        else:
            t, u, index = start.time, start.u.reshape(-1).copy(), start.index
            resume_dt = start.next_dt
            if start.term_state is not None:
                for term, st in zip(self.problem.terms, start.term_state):
                    if st is not None and hasattr(term, "set_state"):
                        term.set_state(st)
            self.results.append(start)
        try:
            from tqdm import tqdm

            bar = tqdm(total=float(steps[-1].end_time), initial=t, disable=None if s.progress else True,
                       unit="load", bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} [{elapsed}<{remaining}]")
        except ImportError:  # pragma: no cover - tqdm is a dependency
            bar = None
        try:
            step_start = 0.0
            for step in steps:
                begin, step_start = step_start, step.end_time
                if step.end_time <= t + 1e-12:
                    continue
                # the whole step's span (also when resumed inside it: the same defaults as the
                # uninterrupted run)
                span = step.end_time - min(begin, t)
                dt = step.dt or span
                dt_min = step.dt_min or span * 1e-4
                dt_max = step.dt_max or span
                self._dt_ref = dt
                if resume_dt is not None and t > begin + 1e-12 * max(1.0, abs(begin)):
                    # resumed inside this step: go on with the increment the interrupted run had
                    # reached (not the step's first one, which would cut back again where the run
                    # had already cut back), within this case's bounds
                    dt = min(max(float(resume_dt), dt_min), dt_max)
                resume_dt = None
                zeta = s.stabilisation if step.stabilisation is None else float(step.stabilisation)
                if not (np.isfinite(zeta) and zeta >= 0):
                    raise ParameterError(f"step {step.name!r}: stabilisation must be >= 0, got {zeta}")
                self._zeta_on = zeta > 0
                if self._zeta_on:
                    self._stabiliser(zeta)
                cutbacks = 0
                t_end = step.end_time - 1e-12 * max(1.0, abs(step.end_time))  # reached from here on
                while t < t_end:
                    t1 = min(t + dt, step.end_time)
                    if step.end_time - t1 < 1e-9 * span:
                        t1 = step.end_time
                    self.log(f"step {index + 1}: load {t:.6g} -> {t1:.6g}")
                    self._cutbacks = cutbacks
                    try:
                        u_new, iters, hist, act = self._increment(u, t, t1)
                    except (_Increment, LinearSolverError) as exc:
                        cutbacks += 1
                        self.log(f"  increment failed: {exc}")
                        if cutbacks > s.max_cutbacks or dt * 0.5 < dt_min:
                            last = self.results[-1] if self.results else None
                            raise ConvergenceError(
                                f"no convergence at load {t1:.6g} (last converged {t:.6g}) after "
                                f"{cutbacks - 1} cut-backs: {exc}", last_converged=last, load=t1,
                            ) from None
                        dt *= 0.5
                        self.log(f"  cut back: increment {dt:.4g}")
                        continue
                    cutbacks = 0
                    info = None
                    if self._stab_on:
                        info = self._stab.accept(model.mesh.nodes + u_new.reshape(-1, 3))
                        if s.relax_at_step_end and t1 >= t_end:
                            u_new, iters, hist, info = self._relax(u_new, t1, iters, hist, info, t1 - t)
                    t, u = t1, u_new
                    index += 1
                    act_now = act
                    R, *_ = self._evaluate(u, t, act_now, False)
                    res = self._make_result(index, t, u, R, iters, hist, act_now)
                    if iters <= s.opt_iter:
                        dt = min(dt * s.growth, dt_max)
                    res.next_dt = float(dt)
                    if info is not None:
                        res.term_summary.update(info)
                        self.log(f"  stabilisation: damping force {info['stabilisation_force']:.3e} N, "
                                 f"work so far {info['stabilisation_work']:.3e} J")
                    for term in self.problem.terms:
                        term.commit(model.mesh.nodes + u.reshape(-1, 3), t)
                    self._emit(res)
                    self.log(f"  converged in {iters} iterations at load {t:.6g}")
                    if "max_penetration" in res.term_summary:
                        self.log(f"  contact: max penetration {res.term_summary['max_penetration']:.3e} m, "
                                 f"{int(res.term_summary.get('active_pairs', 0))} active pairs")
                    dev = res.term_summary.get("J_theta_deviation", 0.0)
                    if dev > 0.1:
                        self.log(f"  warning: pointwise J departs from its element's dilatation by up to {dev:.0%} "
                                 "(intra-element volume modes that the mean-dilatation element does not penalise)")
                    if bar is not None:
                        bar.n = t
                        bar.refresh()
        finally:
            if bar is not None:
                bar.close()
        return self.results

    def _make_result(self, index, t, u, R, iters, hist, act) -> StepResult:
        u3 = u.reshape(-1, 3).copy()
        gauss = self.model.gauss_output(u3, act)
        x = self.model.mesh.nodes + u3
        pdata: dict[str, np.ndarray] = {}
        tsum: dict[str, float] = {}
        for term in self.problem.terms:
            # several terms (e.g. muscle-muscle and muscle-bone contact) share output names:
            # the smallest gap, the summed pressure, the largest penetration win
            for k, v in term.point_data(x).items():
                v = np.asarray(v, dtype=np.float64)
                if k not in pdata:
                    pdata[k] = v.copy()
                elif k.endswith("gap"):
                    pdata[k] = np.fmin(pdata[k], v)
                else:
                    pdata[k] = pdata[k] + np.nan_to_num(v)
            for k, v in term.step_summary().items():
                if k not in tsum:
                    tsum[k] = float(v)
                elif k.startswith("max"):
                    tsum[k] = max(tsum[k], float(v))
                else:
                    tsum[k] = tsum[k] + float(v)
        if self.model.formulation == "q1p0":
            tsum["J_theta_deviation"] = float(np.abs(gauss["J"] / gauss["theta"][:, None] - 1.0).max())
        _, _, en, _ = self.model.element_arrays(u3, act, False)
        return StepResult(
            index=index, time=float(t), u=u3, reactions=self._reactions(R), iterations=iters,
            residual_history=list(hist), gauss=gauss, activation=act.copy(), energy=float(en.sum()),
            point_data=pdata, term_summary=tsum, inertia=self.tangent_inertia,
        )

    def _emit(self, res: StepResult) -> None:
        self.results.append(res)
        for cb in self.callbacks:
            fn = getattr(cb, "on_step", None)
            if fn is not None:
                fn(res, self)


def solve(problem: Problem, steps: Sequence[Step], settings: SolverSettings | None = None,
          callbacks: Sequence[Any] = (), start: StepResult | None = None) -> list[StepResult]:
    """Solve ``problem`` through ``steps``; see :class:`NewtonSolver`. Raises ConvergenceError."""
    return NewtonSolver(problem, settings, callbacks).solve(steps, start=start)
