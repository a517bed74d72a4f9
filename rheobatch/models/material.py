"""The material of a body: per region, its parallel branches and its density, and the per-step
coefficient tables the kernels read.

Regions are named cell sets of the mesh (a uniform body has one region covering every
element); the run plan maps each element to its region.  Coefficient tables are per region,
not per element, so they stay tiny on large meshes:
  coef (n_step_sizes, n_region, n_branch, 2 modes, N_COEF)  rows as exact.COEF_NAMES
  slot (n_region, n_branch)  internal-variable slot of each branch, -1 for none
Branches missing in a region (regions with fewer branches) are null: zero coefficients.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..effects import Effects
from .branches import Branch
from .exact import ETA, KAP, N_COEF, lame, step_coefficients


@dataclass(frozen=True)
class RegionMaterial:
    """The material of one region: its parallel branches (Branch, moduli [Pa], viscosities
    [Pa*s]) and its density [kg/m^3]."""

    branches: tuple  # of Branch
    density: float  # [kg/m^3]

    @property
    def poisson(self) -> float | None:
        """The Poisson ratio all branches share, or None."""
        nus = {b.poisson for b in self.branches}
        return nus.pop() if len(nus) == 1 else None


@dataclass(frozen=True)
class Material:
    """The material of a body: one RegionMaterial per region (branches with moduli [Pa] and
    viscosities [Pa*s], density [kg/m^3]), in the order of the scene's regions."""

    regions: tuple  # of RegionMaterial, in the order of the plan's regions

    @classmethod
    def three_element(cls, E: float, c1: float, c2: float, poisson: float, density: float = 1000.0,
                      n_regions: int = 1) -> Material:
        """A body of one three-element branch: E [Pa], c1 [Pa*s], c2 [Pa*s], Poisson ratio,
        density [kg/m^3], the same in each of n_regions regions."""
        r = RegionMaterial((Branch.three_element(E, c1, c2, poisson),), float(density))
        return cls((r,) * n_regions)

    @property
    def uniform(self) -> bool:
        """Whether every region has the same material."""
        return all(r == self.regions[0] for r in self.regions)

    @property
    def n_branches(self) -> int:
        """The most branches any region has."""
        return max(len(r.branches) for r in self.regions)

    def poisson(self) -> float | None:
        """The Poisson ratio every branch of every region shares, or None."""
        nus = {b.poisson for r in self.regions for b in r.branches}
        return nus.pop() if len(nus) == 1 else None

    def is_three_element(self) -> bool:
        """Whether every region is one three-element branch (the closed-form estimator's model)."""
        return all(len(r.branches) == 1 and r.branches[0].kind == "three-element" for r in self.regions)

    def density(self) -> np.ndarray:
        """(n_region,) density of each region [kg/m^3]."""
        return np.array([r.density for r in self.regions])

    def slots(self, effects: Effects) -> tuple[np.ndarray, int]:
        """(slot (n_region, n_branch), n_slots): internal-variable slot of each branch."""
        nb = self.n_branches
        slot = np.full((len(self.regions), nb), -1, np.int64)
        n = 0
        for i, r in enumerate(self.regions):
            k = 0
            for j, b in enumerate(r.branches):
                if b.has_state(effects):
                    slot[i, j] = k
                    k += 1
            n = max(n, k)
        return slot, n

    def mode_moduli(self, effects: Effects) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(k, k1, k2), each (n_region, n_branch, 2 modes): the Lame pairs of every branch
        (null branches: 0, 0, inf)."""
        nr, nb = len(self.regions), self.n_branches
        out = [np.zeros((nr, nb, 2)), np.zeros((nr, nb, 2)), np.full((nr, nb, 2), np.inf)]
        for i, r in enumerate(self.regions):
            for j, b in enumerate(r.branches):
                for o, X in zip(out, b.moduli(effects)):
                    lx, mx = lame(X, b.poisson) if np.isfinite(X) else (np.inf, np.inf)
                    o[i, j] = (lx, mx)
        return out

    def coefficients(self, effects: Effects, dts, iv_update: str = "exact", balance: str = "mean") -> np.ndarray:
        """(n_dt, n_region, n_branch, 2, N_COEF) step coefficients for each step size dts [s]."""
        k, k1, k2 = self.mode_moduli(effects)
        dts = np.asarray(dts, float).reshape(-1, 1, 1, 1)
        c = step_coefficients(k[None], k1[None], k2[None], dts, iv_update, balance=balance)
        return np.ascontiguousarray(np.moveaxis(c, 0, -1))

    def retardation_times(self, effects: Effects) -> list[float]:
        """The Voigt retardation times [s] (c1 / E of a three-element branch) of every branch that has one."""
        return [t for r in self.regions for b in r.branches if (t := b.retardation_time(effects)) is not None]

    def balance_for(self, effects: Effects, inertia: bool, dt: float) -> str:
        """Impulse ("mean") balance, except for quasi-static bodies whose instantaneous
        response is stiff for the step: where kap dt / eta > 2 (summed over a region's
        branches) the mean balance has a negative amplification (it rings after a release),
        so equilibrium is taken at the step end."""
        if inertia:
            return "mean"
        c = self.coefficients(effects, [dt])[0]  # (nr, nb, 2, N_COEF)
        kap, eta = c[..., KAP].sum(axis=1), c[..., ETA].sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.where(kap > 0, kap * dt / eta, 0.0)
        return "end" if np.any(x > 2) else "mean"


__all__ = ["N_COEF", "Branch", "Material", "RegionMaterial"]
