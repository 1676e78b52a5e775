"""Frozen, validated parameter sets: the spacecraft, the CMG cluster, the maneuver.

Defaults are the paper's ASTREX test article ("Model of the Spacecraft") and its
150 deg yaw slew. Every field is checked on construction; a bad value raises
``ValueError`` naming the field, so a wrong model never reaches the integrator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

ASTREX_INERTIA = ((18941.0, -25.0, -243.0), (-25.0, 11804.0, 25.0), (-243.0, 25.0, 14188.0))
"""ASTREX moment of inertia about the pivot, kg m^2 (paper, "Model of the Spacecraft")."""

_UNIT_TOL = 1e-6


def real_number(value: object, name: str) -> float:
    """``value`` as a finite float, or ``ValueError`` naming ``name``: ints and floats
    (numpy's included) only; bools, strings and complex numbers are refused."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise ValueError(f"{name}: must be a real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return out


def real_array(value: object, name: str) -> np.ndarray:
    """``value`` as a float64 array of real numbers, or ``ValueError`` naming ``name``
    (strings, bools, complex numbers and other objects are refused, not converted)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise ValueError(f"{name}: expected an array of real numbers, got {value!r}") from exc
    if arr.dtype.kind == "O":
        try:
            arr = np.array([real_number(v, name) for v in arr.reshape(-1)]).reshape(arr.shape)
        except ValueError:
            raise ValueError(f"{name}: expected real numbers, got {value!r}") from None
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected real numbers, got {value!r}")
    return arr.astype(np.float64)


def _frozen_array(value: object, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = real_array(value, name).copy()
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def unit_quaternion(value: object, name: str) -> np.ndarray:
    """Validate a scalar-first unit quaternion; return it as a read-only array."""
    q = _frozen_array(value, (4,), name)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > _UNIT_TOL:
        raise ValueError(f"{name}: quaternion must have unit norm, got |q| = {norm:.9g}")
    return q


@dataclass(frozen=True, eq=False)
class Spacecraft:
    """Rigid spacecraft, CMGs included. ``inertia`` in kg m^2 about the body axes."""

    inertia: np.ndarray = field(default_factory=lambda: np.array(ASTREX_INERTIA))

    def __post_init__(self) -> None:
        inertia = _frozen_array(self.inertia, (3, 3), "inertia")
        if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-9 * np.abs(inertia).max()):
            raise ValueError("inertia: must be symmetric")
        eig = np.linalg.eigvalsh(inertia)
        if eig.min() <= 0.0:
            raise ValueError(f"inertia: must be positive definite, eigenvalues {eig.tolist()}")
        # A rigid body's principal moments obey the triangle inequality (I1 + I2 >= I3).
        if eig[0] + eig[1] < eig[2] * (1.0 - 1e-12):
            raise ValueError(
                f"inertia: principal moments {eig.tolist()} kg m^2 break the triangle "
                "inequality I1 + I2 >= I3 of a rigid body"
            )
        object.__setattr__(self, "inertia", inertia)
        inv = np.linalg.inv(inertia)
        inv.setflags(write=False)
        object.__setattr__(self, "inertia_inv", inv)


@dataclass(frozen=True)
class CMGCluster:
    """Four single-gimbal CMGs in the pyramid of Eq. (3).

    ``wheel_momentum`` h (N m s) is the same for every CMG, ``pyramid_angle`` delta
    in radians, ``max_gimbal_rate`` in rad/s.
    """

    wheel_momentum: float = 542.32
    pyramid_angle: float = math.radians(15.0)
    max_gimbal_rate: float = 2.0

    def __post_init__(self) -> None:
        for name in ("wheel_momentum", "pyramid_angle", "max_gimbal_rate"):
            object.__setattr__(self, name, real_number(getattr(self, name), name))
        if self.wheel_momentum <= 0.0:
            raise ValueError(f"wheel_momentum: must be > 0, got {self.wheel_momentum}")
        if not 0.0 < self.pyramid_angle < math.pi / 2:
            raise ValueError(
                f"pyramid_angle: must lie in (0, 90) deg, got {math.degrees(self.pyramid_angle)} deg"
            )
        if self.max_gimbal_rate <= 0.0:
            raise ValueError(f"max_gimbal_rate: must be > 0, got {self.max_gimbal_rate}")

    @property
    def max_singularity_measure(self) -> float:
        """Upper bound of det(Cn Cn^T): trace(Cn Cn^T) = 4, so det <= (4/3)^3 (AM-GM)."""
        return (4.0 / 3.0) ** 3

    @property
    def zero_angle_singularity_measure(self) -> float:
        """m(sigma = 0) = 16 cos^4(delta) sin^2(delta)."""
        c, s = math.cos(self.pyramid_angle), math.sin(self.pyramid_angle)
        return 16.0 * c**4 * s**2


@dataclass(frozen=True)
class Integrator:
    """Fixed-step RK4: one control interval ``dt`` (s) split into ``substeps``."""

    dt: float = 0.5
    substeps: int = 2

    MAX_SUBSTEPS = 1000
    """More substeps than this per interval would make a step slower than it is useful."""

    def __post_init__(self) -> None:
        dt = real_number(self.dt, "dt")
        if dt <= 0:
            raise ValueError(f"dt: must be > 0 s, got {self.dt!r}")
        n = self.substeps
        if (
            isinstance(n, (bool, np.bool_))
            or not isinstance(n, (int, np.integer))
            or not 1 <= n <= self.MAX_SUBSTEPS
        ):
            raise ValueError(
                f"substeps: must be an integer in [1, {self.MAX_SUBSTEPS}], got {self.substeps!r}"
            )
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "substeps", int(n))


@dataclass(frozen=True, eq=False)
class Maneuver:
    """A rest-to-rest slew: attitudes as scalar-first unit quaternions, ``duration`` in s."""

    initial_attitude: np.ndarray
    target_attitude: np.ndarray
    duration: float = 150.0
    initial_gimbal_angles: np.ndarray = field(default_factory=lambda: np.zeros(4))
    initial_omega: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "initial_attitude", unit_quaternion(self.initial_attitude, "initial_attitude")
        )
        object.__setattr__(
            self, "target_attitude", unit_quaternion(self.target_attitude, "target_attitude")
        )
        object.__setattr__(
            self,
            "initial_gimbal_angles",
            _frozen_array(self.initial_gimbal_angles, (4,), "initial_gimbal_angles"),
        )
        object.__setattr__(
            self, "initial_omega", _frozen_array(self.initial_omega, (3,), "initial_omega")
        )
        d = real_number(self.duration, "duration")
        if d <= 0:
            raise ValueError(f"duration: must be > 0 s, got {self.duration!r}")
        object.__setattr__(self, "duration", d)

    @classmethod
    def paper(cls, yaw_offset: float = 0.0) -> Maneuver:
        """The paper's slew: 3-2-1 Euler (0, -30, 0) deg -> (150, -30, 0) deg in 150 s.

        ``yaw_offset`` (rad) is added to the initial yaw only, as in the paper's
        closed-loop runs; the target stays the paper's.
        """
        from cmg_gym.physics import euler321_to_quaternion

        pitch = math.radians(-30.0)
        q0 = euler321_to_quaternion(np.array([yaw_offset, pitch, 0.0]))
        qf = euler321_to_quaternion(np.array([math.radians(150.0), pitch, 0.0]))
        return cls(initial_attitude=q0, target_attitude=qf, duration=150.0)
