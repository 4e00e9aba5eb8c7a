"""Reference trajectories, compiled: a sum of step or quintic transitions per axis.

Reference vector `ref` (7): x, y, z, psi, vx, vy, vz (NED, m, rad, m/s).
Each change i moves axis `axis[i]` (0..3 = x, y, z, psi) by `delta[i]` starting at `t0[i]`
over `duration` s with a quintic (zero velocity and acceleration at both ends), or as a
step when `duration` is 0.
"""

from __future__ import annotations

import numba as nb

N_REF = 7


@nb.njit(cache=True, nogil=True)
def transition(tau: float, duration: float) -> tuple[float, float]:
    """Quintic 0 -> 1 over `duration` s (a step when 0) at `tau` s after its start, and its
    time derivative (1/s)."""
    if tau < 0.0:
        return 0.0, 0.0
    if duration <= 0.0 or tau >= duration:
        return 1.0, 0.0
    u = tau / duration
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u), 30.0 * u * u * (1.0 - u) ** 2 / duration


@nb.njit(cache=True, nogil=True)
def transition_acceleration(tau: float, duration: float) -> float:
    """Second time derivative (1/s^2) of the quintic `transition` (0 for a step: its
    acceleration is an impulse, which feedforward cannot use)."""
    if tau < 0.0 or duration <= 0.0 or tau >= duration:
        return 0.0
    u = tau / duration
    return 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (duration * duration)


@nb.njit(cache=True, nogil=True)
def acceleration_at(t, axis, t0, delta, duration, acc):
    """Fill `acc` (3) with the reference's NED acceleration (m/s^2) at time t (s)."""
    for a in range(3):
        acc[a] = 0.0
    for i in range(axis.shape[0]):
        a = axis[i]
        if a < 3:
            acc[a] += delta[i] * transition_acceleration(t - t0[i], duration)


@nb.njit(cache=True, nogil=True)
def reference_at(t, axis, t0, delta, base, duration, ref):
    """Fill `ref` (7) at time t (s) from the change arrays and the initial values `base` (4)."""
    for a in range(4):
        ref[a] = base[a]
    for a in range(4, N_REF):
        ref[a] = 0.0
    for i in range(axis.shape[0]):
        s, ds = transition(t - t0[i], duration)
        a = axis[i]
        ref[a] += delta[i] * s
        if a < 3:
            ref[4 + a] += delta[i] * ds
