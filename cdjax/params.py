"""Contact-law parameters and the static choice of which constraint rows exist.

Units (see ``shared/design/model.md``): radius R = 1, density ρ = 1, cohesion force
F_coh = 1, time τ = sqrt(ρ R⁴ / F_coh) = 1.  All lengths are in R, forces in F_coh.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np

from cdjax._pytree import pytree_dataclass
from cdjax.errors import InputError  # (also importable from here, as before)


@pytree_dataclass
class ContactLaw:
    """Parameters of the four contact laws of Bartels et al. (2005).

    Every field is an array leaf (scalar, or batched under ``vmap``), so the laws can be
    differentiated with respect to them.

    Attributes:
      mu: sliding friction coefficient μ of Eq. (2), |F_t| ≤ μ (F_n + F_coh).  Dimensionless.
      mu_t: rolling coefficient μ_t of Eq. (4), |T_t| ≤ μ_t (F_n + F_coh) r_eff.  Dimensionless.
      mu_n: torsion coefficient μ_n of Eq. (3), |T_n| ≤ μ_n (F_n + F_coh) r_eff.  Dimensionless.
      f_coh: constant cohesion force F_coh of Eq. (1), in units of F_coh (default 1).
      d_coh: cohesion range d_coh: a contact attracts with F_coh while its gap is below
        d_coh (the cohesion energy is F_coh·d_coh).  In units of R.  Not given in the paper.
    """

    mu: Any = 0.3
    mu_t: Any = 0.0
    mu_n: Any = 0.0
    f_coh: Any = 1.0
    d_coh: Any = 0.05


@dataclasses.dataclass(frozen=True)
class Rows:
    """Which optional constraint rows the model builds — decided statically.

    A scene whose parameters make a mode's coefficient zero everywhere does not need
    that mode's unknowns: leaving them out saves work in every Jacobi iteration.  The
    normal row always exists.  ``Rows`` is hashable and lives in the static part of
    :class:`cdjax.Model`, so changing it recompiles.
    """

    sliding: bool = True
    rolling: bool = True
    torsion: bool = True
    cohesion: bool = True

    @classmethod
    def needed_by(cls, law: ContactLaw) -> Rows:
        """Rows needed by ``law`` (a mode is kept if its coefficient is nonzero anywhere,
        e.g. in any scene of a batch).  ``law`` must hold concrete values."""

        def nonzero(a: Any) -> bool:
            return bool(np.any(np.asarray(a) != 0))

        return cls(
            sliding=nonzero(law.mu),
            rolling=nonzero(law.mu_t),
            torsion=nonzero(law.mu_n),
            cohesion=nonzero(law.f_coh),
        )


def validate_law(law: ContactLaw) -> None:
    """Raise :class:`InputError` naming the field if a law parameter is invalid."""
    for name in ("mu", "mu_t", "mu_n", "f_coh", "d_coh"):
        value = np.asarray(getattr(law, name), dtype=float)
        if not np.all(np.isfinite(value)):
            raise InputError(f"law.{name} must be finite, got {value}.")
        if np.any(value < 0):
            raise InputError(
                f"law.{name} must be >= 0, got {value}: friction coefficients, the "
                "cohesion force and its range are non-negative by definition."
            )


def law_as_arrays(law: ContactLaw, dtype: Any) -> ContactLaw:
    """Cast every field of ``law`` to a JAX array of ``dtype``."""
    return ContactLaw(
        **{k: jnp.asarray(getattr(law, k), dtype) for k in ("mu", "mu_t", "mu_n", "f_coh", "d_coh")}
    )
