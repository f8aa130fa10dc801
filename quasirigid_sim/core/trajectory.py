"""Samples of a run and the physical quantities derived from them."""

from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np

from .equations import derived, pack_parameters
from .layout import (
    D_E_DISS,
    D_E_MECH,
    D_INERTIA,
    D_K_DIL,
    D_K_ROT,
    D_MOMENTS,
    D_OMEGA_BODY,
    D_OMEGA_LAB,
    D_PI,
    D_QUAT,
    D_RATE_DIFFUSION,
    D_RATE_FRICTION,
    D_ROTATION,
    D_S_BODY,
    D_SPIN_BODY,
    D_SPIN_LAB,
    D_V_EL,
    E_DIFFUSION,
    E_FRICTION,
)
from .parameters import SimParameters

#: CSV columns of ``quasirigid-sim run --csv``, in order (an adiabatic run adds ``E_thermal``, ℰ = C T).
CSV_COLUMNS = (
    "t", "qw", "qx", "qy", "qz", "M1", "M2", "M3", "Pi1", "Pi2", "Pi3",
    "I1", "I2", "I3", "K_rot", "K_dil", "V_el", "E_mech", "E_dissipated", "T",
)
#: the extra column of an adiabatic run
ADIABATIC_CSV_COLUMNS = (*CSV_COLUMNS, "E_thermal")


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """States ``y`` (n, N_STATE) at times ``t`` (n,) under parameters ``params``.

    Every derived quantity is an array over the samples; vectors are in the lab
    frame unless the name says body.
    """

    t: np.ndarray
    y: np.ndarray
    params: SimParameters
    #: params packed for the compiled kernels, if the caller has them (Integrator.current)
    packed: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)
    #: T at each sample (n,) where it varies (a stochastic run); None: params.temperature throughout
    sampled_temperature: np.ndarray | None = dataclasses.field(default=None, compare=False, repr=False)

    def __len__(self) -> int:
        return self.t.size

    @cached_property
    def _derived(self) -> np.ndarray:
        # every quantity below, computed in one compiled pass over the samples
        packed = self.packed if self.packed is not None else pack_parameters(self.params)
        return derived(np.ascontiguousarray(self.y, dtype=float), packed)

    @property
    def quaternion(self) -> np.ndarray:
        """Unit quaternions body → lab, (w, x, y, z), shape (n, 4)."""
        return self._derived[:, D_QUAT]

    @property
    def rotation(self) -> np.ndarray:
        """Q = Rᵀ, (n, 3, 3); column α is e_α in the lab frame."""
        return self._derived[:, D_ROTATION].reshape(-1, 3, 3)

    @property
    def principal_axes(self) -> np.ndarray:
        """e₁, e₂, e₃ in the lab frame, (n, 3 axes, 3 components)."""
        return np.swapaxes(self.rotation, 1, 2)

    @property
    def moments(self) -> np.ndarray:
        """Central moments M_α (eigenvalues of the gyration tensor), (n, 3)."""
        return self._derived[:, D_MOMENTS]

    @property
    def dilational_momentum(self) -> np.ndarray:
        """Π_α = dM_α/dt = 2 r_α v_α, (n, 3)."""
        return self._derived[:, D_PI]

    @property
    def inertia(self) -> np.ndarray:
        """Principal moments of inertia I_α = 4 (ΣM − M_α), (n, 3)."""
        return self._derived[:, D_INERTIA]

    @property
    def angular_momentum_body(self) -> np.ndarray:
        """s = Qᵀ S, the angular momentum in the principal frame, (n, 3)."""
        return self._derived[:, D_S_BODY]

    @property
    def spin_velocity_body(self) -> np.ndarray:
        """Ω_p = s / I, the spin velocity I⁻¹S in the principal frame."""
        return self._derived[:, D_SPIN_BODY]

    @property
    def spin_velocity(self) -> np.ndarray:
        """Ω = I⁻¹ S in the lab frame."""
        return self._derived[:, D_SPIN_LAB]

    @property
    def angular_velocity_body(self) -> np.ndarray:
        """ω = Ω_p − d ∘ (Ω_p × s): angular velocity of the body, body frame."""
        return self._derived[:, D_OMEGA_BODY]

    @property
    def angular_velocity(self) -> np.ndarray:
        """Angular velocity of the principal frame in the lab frame."""
        return self._derived[:, D_OMEGA_LAB]

    @property
    def temperature(self) -> np.ndarray:
        """T at each sample: the bath's, or the adiabatic body's ℰ/C (docs/physics.md, "Thermal fluctuations")."""
        if self.sampled_temperature is not None:
            return self.sampled_temperature
        return np.full(self.t.size, self.params.temperature)

    @property
    def thermal_energy(self) -> np.ndarray:
        """ℰ = C T of an adiabatic body (NaN in a bath, whose thermal energy is not part of the body)."""
        if not self.params.adiabatic:
            return np.full(self.t.size, np.nan)
        return self.params.heat_capacity * self.temperature

    @property
    def rotational_energy(self) -> np.ndarray:
        """K_rot = ½ Sᵀ I⁻¹ S."""
        return self._derived[:, D_K_ROT]

    @property
    def dilational_energy(self) -> np.ndarray:
        """K_dil = Σ Π_α² / (2 M_α) = 2 Σ v_α² (regular at M_α = 0)."""
        return self._derived[:, D_K_DIL]

    @property
    def elastic_energy(self) -> np.ndarray:
        """V_el = ½ Σ (M_α − M_α^rest)² / Σ_α."""
        return self._derived[:, D_V_EL]

    @property
    def mechanical_energy(self) -> np.ndarray:
        """E_mech = K_rot + K_dil + V_el."""
        return self._derived[:, D_E_MECH]

    @property
    def diffusion_dissipation_rate(self) -> np.ndarray:
        """(Ω×S)ᵀ D (Ω×S), the power lost to orientational diffusion."""
        return self._derived[:, D_RATE_DIFFUSION]

    @property
    def friction_dissipation_rate(self) -> np.ndarray:
        """Σ γ_α Π_α² / M_α = 4 Σ γ_α v_α², the power lost to dilational friction."""
        return self._derived[:, D_RATE_FRICTION]

    @cached_property
    def dissipated_energy_split(self) -> np.ndarray:
        """Energy dissipated since t = 0, integrated along the solution: (n, 2),
        columns diffusion and friction."""
        return self.y[:, [E_DIFFUSION, E_FRICTION]].copy()

    @property
    def dissipated_energy(self) -> np.ndarray:
        """Total energy dissipated since t = 0 (integrated, not inferred)."""
        return self._derived[:, D_E_DISS]

    @cached_property
    def axis_alignment(self) -> np.ndarray:
        """e_α · Ŝ, (n, 3): cosines between the principal axes and S."""
        s_norm = np.linalg.norm(self.params.angular_momentum)
        if s_norm == 0:   # S = 0 (T > 0): no axis of the spin
            return np.full((self.t.size, 3), np.nan)
        return self.angular_momentum_body / s_norm

    @cached_property
    def precession_angle(self) -> np.ndarray:
        """Angle between the major axis e₁ (±) and S, in radians."""
        return np.arccos(np.clip(np.abs(self.axis_alignment[:, 0]), 0.0, 1.0))

    @property
    def csv_columns(self) -> tuple[str, ...]:
        """The CSV header: :data:`CSV_COLUMNS`, and ``E_thermal`` for an adiabatic run."""
        return ADIABATIC_CSV_COLUMNS if self.params.adiabatic else CSV_COLUMNS

    def csv_table(self) -> np.ndarray:
        """The columns of :attr:`csv_columns` as one (n, 20 or 21) array."""
        columns = [
            self.t, self.quaternion, self.moments, self.dilational_momentum, self.inertia,
            self.rotational_energy, self.dilational_energy, self.elastic_energy,
            self.mechanical_energy, self.dissipated_energy, self.temperature,
        ]
        if self.params.adiabatic:
            columns.append(self.thermal_energy)
        return np.column_stack(columns)

    def write_csv(self, path: str, overwrite: bool = False) -> None:
        """Write :meth:`csv_table` with a header line (an existing file only if ``overwrite``)."""
        from .outputs import open_output

        with open_output("csv", path, overwrite) as fh:
            np.savetxt(fh, self.csv_table(), delimiter=",", header=",".join(self.csv_columns),
                       comments="", fmt="%.17g")

    def last(self) -> Trajectory:
        """The final sample as a one-sample trajectory."""
        temperature = None if self.sampled_temperature is None else self.sampled_temperature[-1:]
        return Trajectory(self.t[-1:], self.y[-1:], self.params, sampled_temperature=temperature)
