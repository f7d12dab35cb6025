"""Fitting contact parameters to a target porosity (and σ⁺_zz) with optax.

The inverse of Fig. 5: which μ_t, μ_n (or μ, F_coh, d_coh) give a measured porosity?

**Objective.** Each iteration is one batched simulation of ``fit.seeds`` deposits (the same
deposits every iteration: common random numbers, so the objective is a deterministic
function of the parameters) over a fixed horizon (:mod:`cdjax.derivatives`), with the
outcome's forward-mode derivative combined over the seeds (``fit.seed_average``: the
median by default — pathwise derivatives through a compaction are heavy-tailed, one
seed's can be 10⁵ times the slope of the seed-averaged curve, see
``experiments/gradient_quality.py``).  The runs use the laws of temperature
``fit.smoothing`` (default 0: the exact laws; smoothing the friction laws makes the
pathwise derivatives worse, not better); a fitted value is verified with the exact laws
to the blocked state on fresh seeds (:func:`verify`, ``experiments/fit_verify.py``).

**Targets** (:class:`Targets`): a mean porosity E* — or a compaction curve, one E*_k at
each of P load points on a load axis of grid parameters (``loads={"pressure": (…),
"dt": (…)}``, zipped like ``sweep.zip``) — optionally with σ⁺*_k, each with its tolerance.
The objective then runs the P load points × ``fit.seeds`` deposits in one batch (the same
deposits at every load point and every iteration).

**Free values and loss.** Free parameters are groups of law parameters that share one
value (``"mu_t"``, or ``"mu_t,mu_n"`` for μ_t = μ_n = μ̃), kept in [0, ``fit.upper``] by
projection after each step.  The loss is Σ_k ((Ē_k − E*_k)/tol_k)² [+ Σ_k ((σ̄⁺_k −
σ⁺*_k)/tol_σ)²].

**Step.** optax's ``adam`` (default) or a Gauss–Newton step (``fit.optimizer =
"gauss-newton"``: the least-squares step within ± ``fit.max_step`` and the range
[0, ``fit.upper``], a bounded linear least-squares problem) from the Jacobian — the secant one through
the evaluated points once they span the free values (:func:`secant_jacobian`), before
that the first point's pathwise one corrected along each move since
(:func:`broyden_jacobian`) — so only the first evaluation carries tangents; for one free
value and one porosity target it is safeguarded: :func:`safeguarded_newton` (tangents at
every evaluation).  ``fit.optimizer = "secant"`` is the same Gauss–Newton
without tangents: each free value is probed by ``fit.min_step`` first, and every run is a
plain simulation.

**Stop.** A fit stops when every target is met within its tolerance ("converged"), when
a parameter sits on a bound and the step points outwards (confirmed by a secant for one
free value; "unreachable", with the porosity at the bound), when with several free values
(or several targets: Gauss–Newton) the bounded step is nil at a bound ("bound":
"unreachable" where every missed target lies beyond the box for outcomes monotone in each
value, else "not converged": the local model cannot see the rest of the box),
when the secant step is shorter than ``fit.min_step / 2`` and no point of the secant plane
within ``fit.max_step`` meets every target (several targets the law cannot meet together:
"unreachable" at their least-squares point; where such a point exists and the
least-squares one misses, the step goes there: "secant minimax"), or after
``fit.max_iterations`` ("not converged").  Several free values that meet their
targets but are not pinned down by them within the objective's sampling error
(``fit.determined``, :func:`determination`, with the secant Jacobian of the evaluated
points — where they do not span the free values yet, each value is first probed by
``fit.min_step``) end "undetermined": the fit names the ridge direction instead of
returning one point of it as the answer.  So do values met within the targets'
tolerances over more than ± ``fit.determined`` on the linear model at the fitted point
(:func:`acceptable_region`: the answers as acceptable as the fitted one).  Both are
local: before several values are called "converged", the linear region is checked by
simulation beyond its faces along the value it spans most (``fit.region_check``,
:func:`~cdjax.fit.residuals.region_ends`; a check point that meets every target widens the region, one wider
than ± ``fit.determined`` makes the fit "undetermined" — outcomes that saturate, as the
porosity in μ_n), but a ridge that curves away from the fitted point is seen only by a
grid: the surrogate's verdict (:func:`cdjax.fit.surface.region`) and, measured on four
hidden truths, ``experiments/calibration.py``.

**Modules.** :mod:`~cdjax.fit.settings` (the ``[fit]`` parameters and the targets),
:mod:`~cdjax.fit.objective` (the compiled simulation), :mod:`~cdjax.fit.residuals` (what
a step says about the targets), :mod:`~cdjax.fit.steps` (the step rules),
:mod:`~cdjax.fit.loop` (:func:`fit` and its verdict), :mod:`~cdjax.fit.results` (the
result and its file; :func:`read_steps` to resume), :mod:`~cdjax.fit.baselines`
(bisection, scipy's optimisers, verification), :mod:`~cdjax.fit.surrogate` (the
derivative-free baseline on a sweep's grid of one free value) and
:mod:`~cdjax.fit.surface` (its generalisation to several free values and targets; both
imported on their own: ``from cdjax.fit import surface``).
"""

from __future__ import annotations

from cdjax.fit.baselines import Bounds, bisection, minimize, verify
from cdjax.fit.loop import fit
from cdjax.fit.objective import Scenes, build_batch, evaluator, prepared
from cdjax.fit.residuals import (
    Determination,
    Region,
    Step,
    acceptable_region,
    broyden_jacobian,
    determination,
    has_pathwise,
    sampling_error,
    secant_jacobian,
    unmeasured_directions,
)
from cdjax.fit.results import FitResult, StoredFit, read, read_steps, save
from cdjax.fit.settings import FitConfig, FitSettings, Optimizer, SeedAverage, Targets, parse_free
from cdjax.fit.steps import gauss_newton, safeguarded_newton

__all__ = [
    "Bounds",
    "Determination",
    "FitConfig",
    "FitResult",
    "FitSettings",
    "Optimizer",
    "Region",
    "Scenes",
    "SeedAverage",
    "Step",
    "StoredFit",
    "Targets",
    "acceptable_region",
    "bisection",
    "broyden_jacobian",
    "build_batch",
    "determination",
    "evaluator",
    "fit",
    "gauss_newton",
    "has_pathwise",
    "minimize",
    "parse_free",
    "prepared",
    "read",
    "read_steps",
    "safeguarded_newton",
    "sampling_error",
    "save",
    "secant_jacobian",
    "unmeasured_directions",
    "verify",
]
