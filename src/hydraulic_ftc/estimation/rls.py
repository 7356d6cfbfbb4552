"""Recursive least squares with the thesis's safeguards, (7.84)-(7.91), compiled.

One function, :func:`rls_step`, serves all three estimators of ch. 7.2 (n = 4 for
θ = [θ1..θ4], n = 2 for [θ5, θ6] and [θ5, θ7]; any n from 1 to 7 works). Per 1 kHz sample,
Euler-discretised at ``dt``:

* prediction error ε = φᵀθ̂ − y                                   (7.84)-(7.86)
* normalisation n = 1 + ν φᵀΓφ                                     (7.87)
* raw rate τ = −Γφε / n                                            (7.87)
* projection: a component at a bound pushing outward is set to 0   (Proj of (7.91))
* rate limit: each component clipped to ±θ̇_M                      (7.91)
* θ̂ ← clip(θ̂ + dt·θ̂̇, θ_min, θ_max)
* Γ ← Γ + dt·(½(AΓ + ΓA) − ΓφφᵀΓ/n), A = diag(α_i), only if λ_max(Γ) ≤ ρ_M and no rate
  component was clipped; otherwise Γ is held                       (7.88), (7.91)
  (with all α_i = α this is (7.88)'s αΓ; different α_i are vector forgetting: in
  information form d(Γ⁻¹)/dt = −½(Γ⁻¹A + AΓ⁻¹) + φφᵀ/n, the information on θ_i fades at α_i,
  the continuous-time form of the multiple forgetting of Vahidi, Stefanopoulou & Peng 2005,
  "Recursive least squares with forgetting for online estimation of vehicle mass and road
  grade", Vehicle System Dynamics 43(1))
* covariance resetting: if λ_min(Γ) ≤ ρ_l, Γ ← diag(γ0)            (7.90)

(7.90) writes the reset value as ρ·I; here it is Γ(0) = diag(γ0), which is ρ·I when all
γ0 are equal and keeps the very different scales of the θ entries (θ5 ~ 1e-9 next to
θ6 ~ 1e-5) apart. The eigenvalue tests are exact comparisons done by Cholesky
factorisation: λ_max(Γ) < ρ_M ⇔ ρ_M·I − Γ is positive definite, λ_min(Γ) > ρ_l ⇔
Γ − ρ_l·I is positive definite. That needs no eigen-solver, no allocation and about n³/6
flops, and it also catches a Γ that lost definiteness (λ_min ≤ 0 ⇒ reset). A Gershgorin
bound is tried first and skips the factorisation when it already decides the comparison.

``update=False`` (excitation gating, ch. 11.3.1: no update while velocity and/or
acceleration are zero) holds θ̂ and Γ; ε is still returned.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# positions in the ``info`` output array
INFO_RESETS = 0  # cumulative number of covariance resets (7.90)
INFO_FLAGS = 1  # bit flags of the last call, below
INFO_SIZE = 2

FLAG_GATED = 1  # update was False: nothing changed
FLAG_RESET = 2  # Γ was reset to diag(γ0) this call (7.90)
FLAG_GAMMA_HELD = 4  # Γ̇ = 0 this call: λ_max(Γ) > ρ_M or a rate was clipped (7.91)
FLAG_RATE_LIMITED = 8  # at least one rate component clipped to ±θ̇_M (7.91)
FLAG_PROJECTED = 16  # at least one component held or clipped at a θ bound
FLAG_NONFINITE = 32  # ε or φᵀΓφ not finite: treated as gated, nothing changed


def rls_work_size(n: int) -> int:
    """Length of the scratch array :func:`rls_step` needs for ``n`` parameters."""
    return n * n + n


def make_rls_state(theta0, gamma0_diag):
    """Fresh state arrays for :func:`rls_step`.

    Parameters
    ----------
    theta0 : array_like
        Initial estimate θ̂(0) (SI), length n.
    gamma0_diag : array_like
        Diagonal of Γ(0) (7.89), length n, all > 0.

    Returns
    -------
    theta, gamma, work, theta_dot, info : numpy.ndarray
        ``(n,)`` θ̂, ``(n, n)`` Γ = diag(γ0), scratch, ``(n,)`` θ̂̇ output and the int64
        ``info`` array (``info[INFO_RESETS]``, ``info[INFO_FLAGS]``).
    """
    theta = np.array(theta0, dtype=np.float64).ravel()
    g0 = np.array(gamma0_diag, dtype=np.float64).ravel()
    n = theta.shape[0]
    if g0.shape[0] != n:
        raise ValueError(f"gamma0_diag has {g0.shape[0]} values, theta0 has {n}")
    if not np.all(g0 > 0):
        raise ValueError("gamma0_diag must be > 0 (7.89)")
    return (
        theta,
        np.diag(g0),
        np.zeros(rls_work_size(n)),
        np.zeros(n),
        np.zeros(INFO_SIZE, dtype=np.int64),
    )


@njit(cache=True, error_model="numpy")
def _shifted_pd(gamma, shift, sign, L):
    """True if sign·(Γ − shift·I) is positive definite; Cholesky into ``L[:n*n]``."""
    n = gamma.shape[0]
    for j in range(n):
        for i in range(j, n):
            s = sign * gamma[i, j]
            if i == j:
                s -= sign * shift
            for k in range(j):
                s -= L[i * n + k] * L[j * n + k]
            if i == j:
                if not s > 0.0:  # also false for NaN
                    return False
                L[j * n + j] = math.sqrt(s)
            else:
                L[i * n + j] = s / L[j * n + j]
    return True


@njit(cache=True, error_model="numpy")
def _gershgorin(gamma):
    """Lower and upper Gershgorin bounds on the eigenvalues of the symmetric Γ."""
    n = gamma.shape[0]
    lo = np.inf
    hi = -np.inf
    for i in range(n):
        r = 0.0
        for j in range(n):
            if j != i:
                r += abs(gamma[i, j])
        lo = min(lo, gamma[i, i] - r)
        hi = max(hi, gamma[i, i] + r)
    return lo, hi


@njit(cache=True, error_model="numpy")
def rls_step(
    theta,
    gamma,
    phi,
    y,
    dt,
    nu,
    alpha,
    rho_max,
    rho_min,
    gamma0_diag,
    theta_min,
    theta_max,
    theta_dot_max,
    update,
    work,
    theta_dot,
    info,
):
    """One RLS update, (7.84)-(7.91); θ̂ and Γ are updated in place.

    Parameters
    ----------
    theta : numpy.ndarray
        ``(n,)`` estimate θ̂ (SI), updated in place.
    gamma : numpy.ndarray
        ``(n, n)`` symmetric positive definite adaptation gain Γ (7.88), updated in place
        and kept exactly symmetric.
    phi : numpy.ndarray
        ``(n,)`` filtered regressor φ_f (7.77)-(7.79).
    y : float
        Filtered output y_f (7.74)-(7.76).
    dt : float
        Sample period [s].
    nu : float
        Normalisation factor ν ≥ 0 (7.87).
    alpha : numpy.ndarray
        ``(n,)`` forgetting factors α_i ≥ 0 [1/s] (7.88): all equal for the thesis's scalar
        α; entry (i, j) of Γ forgets at (α_i + α_j)/2 (vector forgetting, above).
    rho_max : float
        ρ_M, Γ is only integrated while λ_max(Γ) ≤ ρ_M (7.91); ``inf`` disables.
    rho_min : float
        ρ_l, Γ is reset to diag(γ0) when λ_min(Γ) ≤ ρ_l (7.90).
    gamma0_diag : numpy.ndarray
        ``(n,)`` diagonal of Γ(0), the reset value.
    theta_min, theta_max : numpy.ndarray
        ``(n,)`` projection bounds (``-inf``/``inf`` for none). θ̂ should start inside.
    theta_dot_max : numpy.ndarray
        ``(n,)`` rate limits θ̇_M > 0 (7.91) (``inf`` for none).
    update : bool
        Excitation gate; False holds θ̂ and Γ (ch. 11.3.1).
    work : numpy.ndarray
        float64 scratch of length ≥ ``rls_work_size(n)``; a shorter array (e.g.
        ``np.empty(0)``) makes the call allocate its own.
    theta_dot : numpy.ndarray
        ``(n,)`` output: the applied rate θ̂̇ = (θ̂⁺ − θ̂)/dt (zero when gated), which the
        control law needs in (7.35).
    info : numpy.ndarray
        int64 output, length ≥ 2: ``info[INFO_RESETS]`` counts covariance resets (7.90),
        ``info[INFO_FLAGS]`` gets the ``FLAG_*`` bits of this call.

    Returns
    -------
    float
        The prediction error ε = φᵀθ̂ − y with θ̂ before the update (7.84).
    """
    n = theta.shape[0]
    if work.shape[0] < n * n + n:
        work = np.empty(n * n + n)
    gi = n * n  # work[:n*n]: Cholesky scratch, work[n*n:n*n+n]: Γφ

    eps = -y  # (7.84)-(7.86)
    for i in range(n):
        eps += phi[i] * theta[i]

    flags = 0
    if not update:
        for i in range(n):
            theta_dot[i] = 0.0
        info[INFO_FLAGS] = FLAG_GATED
        return eps

    q = 0.0  # φᵀΓφ
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += gamma[i, j] * phi[j]
        work[gi + i] = s
        q += phi[i] * s
    if not (math.isfinite(eps) and math.isfinite(q)):
        for i in range(n):
            theta_dot[i] = 0.0
        info[INFO_FLAGS] = FLAG_GATED | FLAG_NONFINITE
        return eps
    inv_nrm = 1.0 / (1.0 + nu * q)  # 1/n, (7.87)
    inv_dt = 1.0 / dt

    saturated = False
    for i in range(n):
        r = -work[gi + i] * eps * inv_nrm  # (7.87)
        th = theta[i]
        if (th >= theta_max[i] and r > 0.0) or (th <= theta_min[i] and r < 0.0):
            r = 0.0  # projection
            flags |= FLAG_PROJECTED
        if r > theta_dot_max[i]:  # rate limit (7.91)
            r = theta_dot_max[i]
            saturated = True
        elif r < -theta_dot_max[i]:
            r = -theta_dot_max[i]
            saturated = True
        new = th + dt * r
        if new > theta_max[i]:
            new = theta_max[i]
            flags |= FLAG_PROJECTED
        elif new < theta_min[i]:
            new = theta_min[i]
            flags |= FLAG_PROJECTED
        theta_dot[i] = (new - th) * inv_dt
        theta[i] = new
    if saturated:
        flags |= FLAG_RATE_LIMITED

    # (7.88) with the switch of (7.91): λ_max(Γ) ≤ ρ_M  ⇔  ρ_M·I − Γ positive definite;
    # the Gershgorin bound settles the common case without the factorisation
    if not saturated and (
        _gershgorin(gamma)[1] < rho_max or _shifted_pd(gamma, rho_max, -1.0, work)
    ):
        for i in range(n):
            gin = work[gi + i] * inv_nrm
            for j in range(i, n):
                aij = 0.5 * (alpha[i] + alpha[j])
                gij = gamma[i, j] + dt * (aij * gamma[i, j] - gin * work[gi + j])
                gamma[i, j] = gij
                gamma[j, i] = gij
    else:
        flags |= FLAG_GAMMA_HELD

    # (7.90): reset when λ_min(Γ) ≤ ρ_l  ⇔  Γ − ρ_l·I not positive definite
    if not (_gershgorin(gamma)[0] > rho_min or _shifted_pd(gamma, rho_min, 1.0, work)):
        for i in range(n):
            for j in range(n):
                gamma[i, j] = 0.0
            gamma[i, i] = gamma0_diag[i]
        info[INFO_RESETS] += 1
        flags |= FLAG_RESET

    info[INFO_FLAGS] = flags
    return eps


@njit(cache=True, error_model="numpy")
def fuse_theta5(theta5_a, gamma_a11, theta5_b, gamma_b11):
    """Combine the two θ5 = 1/β estimates of estimators 2 and 3 by information weighting.

    θ5 = (θ5a/Γa + θ5b/Γb) / (1/Γa + 1/Γb) = (θ5a·Γb + θ5b·Γa) / (Γa + Γb), where Γa, Γb
    are the (1, 1) entries of Γ2, Γ3 (7.88), i.e. the marginal "variances" of θ5 in the
    two estimators. The control law (7.47) uses the fused value.

    Parameters
    ----------
    theta5_a, theta5_b : float
        θ̂5 of estimators 2 and 3 [1/Pa].
    gamma_a11, gamma_b11 : float
        Γ2[0, 0] and Γ3[0, 0] (> 0).

    Returns
    -------
    float
        The fused θ̂5; the plain mean if both gains are non-positive or not finite.
    """
    sa = gamma_a11 > 0.0 and math.isfinite(gamma_a11)
    sb = gamma_b11 > 0.0 and math.isfinite(gamma_b11)
    if sa and sb:
        return (theta5_a * gamma_b11 + theta5_b * gamma_a11) / (gamma_a11 + gamma_b11)
    if sa:
        return theta5_a
    if sb:
        return theta5_b
    return 0.5 * (theta5_a + theta5_b)
