"""Constitutive models.  Linear elasticity with the 6x6 Voigt stiffness, as in the seed.

Voigt order is ``xx, yy, zz, yz, zx, xy`` acting on *engineering* strain (``gamma = 2 eps``
for shear).  In 2D (plane strain, ``eps_zz = eps_yz = eps_zx = 0``) the state keeps the
in-plane components ``xx, yy, xy`` and the stiffness is the matching 3x3 sub-block of the
6x6 matrix, which is exactly the plane-strain stiffness.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .errors import ConfigError

#: Voigt components kept per dimension, as indices into the 6-vector.
VOIGT = {2: (0, 1, 5), 3: (0, 1, 2, 3, 4, 5)}


def lame(youngs_modulus, poissons_ratio):
    """Lamé parameters ``(lam, mu)`` [Pa] from Young's modulus [Pa] and Poisson's ratio."""
    E, nu = youngs_modulus, poissons_ratio
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    mu = E / (2.0 * (1.0 + nu))
    return lam, mu


def voigt_stiffness(youngs_modulus, poissons_ratio, dim: int = 3) -> Array:
    """Isotropic linear-elastic stiffness in Voigt form.

    ``C = [[lam + 2 mu, lam, lam, 0, 0, 0], ..., diag(mu, mu, mu)]`` (6x6), reduced to the
    plane-strain 3x3 block ``(xx, yy, xy)`` in 2D.  Batched over leading axes of the
    arguments.
    """
    lam, mu = lame(jnp.asarray(youngs_modulus), jnp.asarray(poissons_ratio))
    lam = lam[..., None, None]
    mu = mu[..., None, None]
    normal = jnp.asarray(np.diag([1.0, 1, 1, 0, 0, 0]), lam.dtype)
    block = jnp.asarray(np.pad(np.ones((3, 3)), ((0, 3), (0, 3))), lam.dtype)
    shape = lam.shape[:-2] + (6, 6)
    C = (lam * jnp.broadcast_to(block, shape)
         + mu * jnp.broadcast_to(normal + jnp.eye(6, dtype=lam.dtype), shape))
    idx = np.asarray(VOIGT[dim])
    return C[..., idx[:, None], idx[None, :]]


def voigt_dim(components: int) -> int:
    """Spatial dimension of a Voigt vector with this many components (3 -> 2D, 6 -> 3D)."""
    return {3: 2, 6: 3}[components]


def voigt_to_tensor(s: Float[Array, "... v"], dim: int) -> Float[Array, "... dim dim"]:
    """Symmetric tensor from its Voigt vector (stress convention: no factor 2)."""
    if dim == 2:
        xx, yy, xy = (s[..., i] for i in range(3))
        return jnp.stack([jnp.stack([xx, xy], -1), jnp.stack([xy, yy], -1)], -2)
    xx, yy, zz, yz, zx, xy = (s[..., i] for i in range(6))
    return jnp.stack(
        [jnp.stack([xx, xy, zx], -1), jnp.stack([xy, yy, yz], -1), jnp.stack([zx, yz, zz], -1)], -2
    )


def strain_to_voigt(e: Float[Array, "... dim dim"]) -> Float[Array, "... v"]:
    """Voigt vector of a symmetric strain tensor, with engineering shear ``2 e_ij``."""
    if e.shape[-1] == 2:
        return jnp.stack([e[..., 0, 0], e[..., 1, 1], 2 * e[..., 0, 1]], -1)
    return jnp.stack(
        [e[..., 0, 0], e[..., 1, 1], e[..., 2, 2], 2 * e[..., 1, 2], 2 * e[..., 2, 0],
         2 * e[..., 0, 1]], -1
    )


def _concrete(x):
    """NumPy value of ``x``, or None while tracing (checks then run elsewhere)."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


#: Valid values of :class:`LinearElastic`'s fields: (field, test, range).  The tests
#: are comparisons only (false for NaN), so they apply to NumPy and traced arrays alike.
RANGES = (
    ("youngs_modulus", lambda a: (a > 0) & (a < np.inf), "> 0 [Pa]"),
    ("poissons_ratio", lambda a: (a > -1) & (a < 0.5), "in (-1, 0.5)"),
    ("density", lambda a: (a > 0) & (a < np.inf), "> 0 [kg/m^3]"),
)


class LinearElastic(eqx.Module):
    """A table of isotropic linear-elastic materials, one row per material id.

    Attributes (each an array of shape ``(m,)``, differentiable leaves):
        youngs_modulus: E [Pa], > 0.
        poissons_ratio: nu, in (-1, 0.5).
        density: reference density rho_0 [kg/m^3], > 0.
        names: material names (static), for files and plots.
    """

    youngs_modulus: Float[Array, " m"]
    poissons_ratio: Float[Array, " m"]
    density: Float[Array, " m"]
    names: tuple[str, ...] = eqx.field(static=True)

    def __init__(self, youngs_modulus, poissons_ratio, density, names=None, dtype=None):
        E, nu, rho = (jnp.atleast_1d(jnp.asarray(a, dtype)) for a in
                      (youngs_modulus, poissons_ratio, density))
        if not (E.shape == nu.shape == rho.shape and E.ndim == 1):
            raise ConfigError(
                f"material arrays must share one shape (m,): got youngs_modulus {E.shape}, "
                f"poissons_ratio {nu.shape}, density {rho.shape}"
            )
        self.youngs_modulus, self.poissons_ratio, self.density = E, nu, rho
        self.names = tuple(names) if names is not None else tuple(f"material{i}" for i in
                                                                   range(E.shape[0]))

    def __check_init__(self):
        if len(self.names) != self.youngs_modulus.shape[0]:
            raise ConfigError(f"material names {self.names} do not match "
                              f"{self.youngs_modulus.shape[0]} materials")
        for name, ok, valid in RANGES:
            a = _concrete(getattr(self, name))
            if a is not None and not np.all(ok(a)):
                raise ConfigError(f"{name} = {float(a[~ok(a)][0])!r} is invalid: must be {valid}")

    @property
    def count(self) -> int:
        return self.youngs_modulus.shape[0]

    def stiffness(self, dim: int) -> Float[Array, "m v v"]:
        return voigt_stiffness(self.youngs_modulus, self.poissons_ratio, dim)

    def compliance(self, dim: int) -> Float[Array, "m v v"]:
        return jnp.linalg.inv(self.stiffness(dim))

    def p_wave_speed(self) -> Float[Array, " m"]:
        """Dilatational wave speed ``c_p = sqrt((lam + 2 mu) / rho)`` [m/s]."""
        lam, mu = lame(self.youngs_modulus, self.poissons_ratio)
        return jnp.sqrt((lam + 2 * mu) / self.density)

    def stress_increment(self, material, de: Float[Array, "n v"]) -> Float[Array, "n v"]:
        """``d sigma = C[material] @ d eps`` (Voigt, engineering strain).

        Written as multiply-and-sum so that XLA fuses the per-particle gather of ``C`` with
        the contraction instead of materialising ``(n, v, v)``.
        """
        C = self.stiffness(voigt_dim(de.shape[-1]))
        if self.count == 1:
            return de @ C[0].T
        return jnp.sum(C[material] * de[:, None, :], axis=-1)

    def strain_energy_density(self, material, sigma: Float[Array, "n v"]) -> Float[Array, " n"]:
        """``W = 1/2 sigma . S sigma`` [J/m^3] with the compliance ``S = C^-1``."""
        S = self.compliance(voigt_dim(sigma.shape[-1]))
        eps = sigma @ S[0].T if self.count == 1 else jnp.sum(S[material] * sigma[:, None], -1)
        return 0.5 * jnp.sum(sigma * eps, axis=-1)
