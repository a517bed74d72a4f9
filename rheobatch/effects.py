"""Which physics a scene asks for.  Switched-off effects are not simulated at all: no mass
matrix or velocity state without inertia, no internal variables without plastic flow, no
release steps without release."""
from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Effects:
    inertia: bool = True
    voigt_viscosity: bool = True  # c1 of three-element branches; off -> Maxwell branch
    plastic_flow: bool = True  # c2 of three-element branches; off -> Kelvin-Voigt branch
    release: bool = True
    constraints: str = "exact"  # "exact" prescribed DOFs or "lagrange" (paper Eq. 2)
    omega: float = 0.0  # [rad/s] Eq. 2 stabilisation, lagrange only
    large_strain: bool = False  # finite-strain kinematics and model (docs/models.md section 7)

    def as_dict(self) -> dict:
        """Every effect by name, in field order (a new effect is a new field, nothing else)."""
        return asdict(self)
