"""Branch kinds of the rheological model.  A body is a set of parallel branches (sharing the
strain, adding their stresses); each branch acts on both Lame modes (Eq. 1) with its own
Poisson ratio.  Every kind is the paper's element (a Voigt spring k and dashpot k1 in series
with a dashpot k2) with some parts absent, so one exact update (exact.py) serves them all:

  kind           parameters [unit]            (k, k1, k2)      internal variables
  three-element  E [Pa], c1 [Pa*s], c2 [Pa*s]  (E, c1, c2)      e_D per mode
  spring         E [Pa]                        (E, 0, inf)      none
  dashpot        c [Pa*s]                      (0, c, inf)      none
  voigt          E [Pa], c [Pa*s]              (E, c, inf)      none
  maxwell        E [Pa], c [Pa*s]              (E, 0, c)        e_D per mode
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..effects import Effects

KINDS: dict[str, tuple[str, ...]] = {
    "three-element": ("E", "c1", "c2"),
    "spring": ("E",),
    "dashpot": ("c",),
    "voigt": ("E", "c"),
    "maxwell": ("E", "c"),
}
UNITS = {"E": "Pa", "c1": "Pa*s", "c2": "Pa*s", "c": "Pa*s", "poisson": "-"}


@dataclass(frozen=True)
class Branch:
    """One parallel branch of a body: `kind` (three-element, spring, dashpot, voigt, maxwell),
    its `values` in the order of KINDS[kind] (moduli E [Pa], viscosities c1, c2, c [Pa*s]) and
    its Poisson ratio (dimensionless; it splits each parameter into the two Lame modes)."""

    kind: str
    values: tuple  # in the order of KINDS[kind]
    poisson: float

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown branch kind {self.kind!r}")
        if len(self.values) != len(KINDS[self.kind]):
            raise ValueError(f"{self.kind} takes {KINDS[self.kind]}")
        object.__setattr__(self, "values", tuple(float(v) for v in self.values))

    @classmethod
    def three_element(cls, E: float, c1: float, c2: float, poisson: float) -> Branch:
        """The paper's element: spring E [Pa] and dashpot c1 [Pa*s] in parallel, in series with
        dashpot c2 [Pa*s]."""
        return cls("three-element", (E, c1, c2), poisson)

    def get(self, name: str) -> float:
        """The value of one parameter by name (E [Pa]; c1, c2, c [Pa*s])."""
        return self.values[KINDS[self.kind].index(name)]

    def replace(self, **values) -> Branch:
        """A copy with some parameters (or the Poisson ratio) changed; KeyError for a name the
        kind does not have."""
        poisson = values.pop("poisson", self.poisson)
        v = dict(zip(KINDS[self.kind], self.values))
        for k, x in values.items():
            if k not in v:
                raise KeyError(f"{self.kind} has no parameter {k!r}")
            v[k] = x
        return Branch(self.kind, tuple(v[k] for k in KINDS[self.kind]), poisson)

    def moduli(self, effects: Effects | None = None) -> tuple[float, float, float]:
        """(k, k1, k2): Young-type spring modulus [Pa] and dashpot viscosities [Pa*s] of the
        generic element; k2 = inf when the branch has no series dashpot.  The effects switch
        off the Voigt dashpot or the series dashpot of three-element branches."""
        v = self.values
        if self.kind == "three-element":
            k, k1, k2 = v
            if effects is not None and not effects.voigt_viscosity:
                k1 = 0.0
            if effects is not None and not effects.plastic_flow:
                k2 = math.inf
            return k, k1, k2
        if self.kind == "spring":
            return v[0], 0.0, math.inf
        if self.kind == "dashpot":
            return 0.0, v[0], math.inf
        if self.kind == "voigt":
            return v[0], v[1], math.inf
        return v[0], 0.0, v[1]  # maxwell

    def has_state(self, effects: Effects | None = None) -> bool:
        """Whether the branch carries internal variables (it has a series dashpot under `effects`)."""
        return math.isfinite(self.moduli(effects)[2])

    def retardation_time(self, effects: Effects | None = None) -> float | None:
        """k1 / k [s] of the Voigt part, or None where the branch has no Voigt element."""
        k, k1, _ = self.moduli(effects)
        return k1 / k if (k > 0 and k1 > 0) else None
