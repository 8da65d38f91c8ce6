"""The sidecar's rig description, with no JAX dependency (the hardware runtime
reads and writes it too)."""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class RigConfig:
    """The sidecar's `rig` block (DESIGN.md section 4), SI units."""

    n_strands: int = 2
    neutral_strand: bool = False
    strand_radius_m: float = 0.00045
    string_length_m: float = 0.5
    load_mass_kg: float = 0.5
    spring_k_n_per_m: float = 0.0
    spring_free_x_m: float = 0.0
    gear_ratio: float = 19.0
    encoder_cpr: int = 64
    supply_v: float = 12.0
    g_m_per_s2: float = 9.81

    @classmethod
    def from_dict(cls, d: dict) -> RigConfig:
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kw = {}
        for k, v in d.items():
            if k in fields and v is not None:
                kw[k] = type(fields[k].default)(v)
        return cls(**kw)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def rig(self, dtype=None):
        """The `tsa_jax.Rig` (JAX arrays) of this configuration."""
        from ._params import Rig

        return Rig.make(
            n=float(self.n_strands),
            l0=self.string_length_m,
            m=self.load_mass_kg,
            k_ext=self.spring_k_n_per_m,
            x_ext=self.spring_free_x_m,
            g=self.g_m_per_s2,
            dtype=dtype,
        )

    @property
    def encoder_rad_per_count(self) -> float:
        """Output-shaft angle of one encoder count: 2 pi / (CPR x gear ratio)."""
        return 2.0 * math.pi / (self.encoder_cpr * self.gear_ratio)
