"""Named layouts of the packed arrays: the state, the kernel output, the observation and
the kernel's parameter vectors.

The kernel works on packed float arrays (one row per env) because that is what
compiles to SIMD code; everything else reads them through these names, so a
column is numbered in one place only. Slices select several columns, integers one.

* **State** ``x`` ``(N, 11)``: ``[q (4), omega (3), sigma (4)]``, the quaternion
  scalar first (body relative to inertial), the body rate in body axes (rad/s), the
  gimbal angles (rad).
* **Kernel output** ``y`` ``(N, 32)``: the new state in columns 0:11, then the
  derived quantities (:data:`ERR_Q` ...), the applied gimbal rates and the v0 reward terms.
* **Observation** of CMGSlew-v0 ``(N, 18)`` float32 (:data:`OBS`): see
  :class:`cmg_gym.env.CMGSlewEnv`.
* **Parameters** ``p`` ``(PARAM_SIZE,)``: what is shared by every env of a batch
  (:data:`P_DT` ...), and the physical rows ``(M, PHYS_SIZE)`` (:data:`PHYS_J` ...)
  that may differ per env (``M = N``) or be shared (``M = 1``).
"""

from __future__ import annotations

from typing import NamedTuple

# -- state x ------------------------------------------------------------------
Q = slice(0, 4)
OMEGA = slice(4, 7)
SIGMA = slice(7, 11)
STATE_SIZE = 11

# -- kernel output y (the state first, in the same columns) ---------------------
ERR_Q = slice(11, 15)
"""Error quaternion ``conj(q) (x) q_target``, scalar part >= 0."""
ERR_ANGLE = 15
"""Attitude error angle (rad)."""
MEASURE = 16
"""Normalized singularity measure ``m = det(Cn Cn^T)``."""
CMG_H = slice(17, 20)
"""CMG momentum, body axes (N m s)."""
TOTAL_H = slice(20, 23)
"""Total angular momentum, inertial axes (N m s), Eq. (2)."""
RATES = slice(23, 27)
"""Gimbal rates applied over the step (rad/s)."""
REWARD_TERMS = slice(27, 31)
"""The v0 reward terms, in the order of :data:`REWARD_TERM_NAMES`."""
REWARD_TERM_NAMES = ("attitude", "singularity", "effort", "body_rate")
REWARD = 31
"""Their sum, the v0 reward."""
OUT_SIZE = 32


class ObservationLayout(NamedTuple):
    """Where each part of a CMGSlew-v0 observation sits (slices and indices)."""

    error_quaternion: slice
    omega: slice
    sin_sigma: slice
    cos_sigma: slice
    singularity_measure: int
    time: int
    time_left: int
    size: int


OBS = ObservationLayout(
    error_quaternion=slice(0, 4),
    omega=slice(4, 7),
    sin_sigma=slice(7, 11),
    cos_sigma=slice(11, 15),
    singularity_measure=15,
    time=16,
    time_left=17,
    size=18,
)
"""The CMGSlew-v0 observation (18 entries)."""
OBS_SIZE = OBS.size


class ObservationLayoutV1(NamedTuple):
    """CMGSlew-v1's observation: the v0 observation in its first 18 entries, then
    features that resolve small errors and what the v1 reward depends on."""

    error_quaternion: slice
    omega: slice
    sin_sigma: slice
    cos_sigma: slice
    singularity_measure: int
    time: int
    time_left: int
    error_log: slice
    rate_log: slice
    gimbal_offset: slice
    previous_action: slice
    size: int


OBS_V1 = ObservationLayoutV1(
    *OBS[:-1],
    error_log=slice(18, 21),
    rate_log=slice(21, 24),
    gimbal_offset=slice(24, 28),
    previous_action=slice(28, 32),
    size=32,
)
"""The CMGSlew-v1 observation (32 entries; the first 18 are :data:`OBS`)."""

# -- shared parameters p (built by cmg_gym.config.SlewConfig) ---------------------
P_DT, P_MAX_RATE, P_HORIZON, P_OMEGA_BOUND = 0, 1, 2, 3
P_W_ATT, P_W_SING, P_M_SAFE, P_W_EFFORT, P_W_RATE, P_RATE_SCALE = 4, 5, 6, 7, 8, 9
PARAM_SIZE = 10

# -- physical rows (per env or shared) --------------------------------------------
PHYS_J = slice(0, 9)
"""Inertia matrix (kg m^2), row-major."""
PHYS_JINV = slice(9, 18)
"""Its inverse, row-major."""
PHYS_H = 18
"""Wheel momentum of each CMG (N m s)."""
PHYS_COS_DELTA, PHYS_SIN_DELTA = 19, 20
"""cos and sin of the pyramid angle."""
PHYS_SIZE = 21

# -- CMG axes rows (per env or shared; with misalignment or gimbal dynamics only) ----------
AXES_KS = slice(0, 12)
"""``Ks`` (3, 4) row-major: column i is the coefficient of ``sin(sigma_i)`` in CMG i's unit
momentum (Eq. 3 with each CMG's frame tilted by its misalignment rotation)."""
AXES_KC = slice(12, 24)
"""``Kc`` (3, 4) row-major: the coefficient of ``cos(sigma_i)``."""
AXES_SIZE = 24

# -- gimbal dynamics rows (per env or shared; with gimbal inertia only) -------------------
GIM_INERTIA, GIM_BANDWIDTH, GIM_MAX_TORQUE = 0, 1, 2
"""Gimbal inertia about its axis ``J`` (kg m^2), rate-loop bandwidth (rad/s), motor torque
limit (N m; inf for none)."""
GIM_EFF_INV = slice(3, 12)
"""``(I - J G G^T)^-1`` row-major: the body's inverse inertia with the gimbals free to turn
about their axes (G: the gimbal axes)."""
GIM_AXES = slice(12, 24)
"""``G`` (3, 4) row-major: column i is gimbal i's axis in body axes."""
GIM_SPLIT = 24
"""RK4 steps of the gimbal dynamics per substep (an integer, the same in every row)."""
GIM_SIZE = 25

# -- CMGSlew-v1 parameters (built by cmg_gym.config.SlewConfigV1, read by cmg_gym.kernel_v1) --
V1_ATT_SCALE, V1_ATT_DEN = 0, 1
"""``attitude_scale`` (rad) and ``log1p(pi / attitude_scale)``."""
V1_RATE_SCALE, V1_OMEGA_BOUND, V1_RATE_DEN = 2, 3, 4
"""``body_rate_scale``, ``omega_bound`` (rad/s) and ``log1p(omega_bound / body_rate_scale)``."""
V1_RET_SCALE, V1_RET_DEN = 5, 6
"""``gimbal_return_scale`` (rad) and ``log1p(2 pi / gimbal_return_scale)``."""
V1_C_ATT, V1_C_RATE, V1_C_SING, V1_M_S = 7, 8, 9, 10
"""The terms' coefficients: ``-attitude_weight / 2``, ``-body_rate_weight``,
``-singularity_weight * m_s``, and ``m_s``."""
V1_C_RETURN, V1_C_EFFORT, V1_C_SMOOTH = 11, 12, 13
"""``-gimbal_return_weight / 2``, ``-effort_weight``, ``-smoothness_weight / 4``."""
V1_THRESHOLD, V1_PENALTY = 14, 15
"""``terminate_on_singularity`` (NaN for none) and ``-singularity_penalty``."""
V1_PARAM_SIZE = 16
