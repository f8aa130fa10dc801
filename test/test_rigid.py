"""Euler's rigid body against the Jacobi elliptic solution and against MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ellipj, ellipk

from quasirigid_sim import SimParameters, simulate


def zero_crossings(t, x):
    idx = np.nonzero(np.sign(x[1:]) != np.sign(x[:-1]))[0]
    return t[idx] - x[idx] * (t[idx + 1] - t[idx]) / (x[idx + 1] - x[idx])


def jacobi_solution(inertia_major, inertia_mid, inertia_minor, energy, s_sq):
    """Landau & Lifshitz §37 with I1 < I2 < I3 = (minor, intermediate, major).

    Returns (amplitudes of |s| along (minor, intermediate, major), λ, k²,
    names of the functions (cn, sn, dn) per axis).
    """
    i1, i2, i3 = inertia_minor, inertia_mid, inertia_major
    if s_sq > 2 * energy * i2:
        lam = np.sqrt((i3 - i2) * (s_sq - 2 * energy * i1) / (i1 * i2 * i3))
        m = (i2 - i1) * (2 * energy * i3 - s_sq) / ((i3 - i2) * (s_sq - 2 * energy * i1))
        amp = np.array([
            i1 * np.sqrt((2 * energy * i3 - s_sq) / (i1 * (i3 - i1))),
            i2 * np.sqrt((2 * energy * i3 - s_sq) / (i2 * (i3 - i2))),
            i3 * np.sqrt((s_sq - 2 * energy * i1) / (i3 * (i3 - i1))),
        ])
        funcs = ("cn", "sn", "dn")
    else:  # indices 1 and 3 swap roles
        lam = np.sqrt((i2 - i1) * (2 * energy * i3 - s_sq) / (i1 * i2 * i3))
        m = (i3 - i2) * (s_sq - 2 * energy * i1) / ((i2 - i1) * (2 * energy * i3 - s_sq))
        amp = np.array([
            i1 * np.sqrt((2 * energy * i3 - s_sq) / (i1 * (i3 - i1))),
            i2 * np.sqrt((s_sq - 2 * energy * i1) / (i2 * (i2 - i1))),
            i3 * np.sqrt((s_sq - 2 * energy * i1) / (i3 * (i3 - i1))),
        ])
        funcs = ("dn", "sn", "cn")
    return amp, lam, m, funcs


@pytest.mark.parametrize("tilt", [0.05, 0.3, -0.2])
def test_rigid_body_follows_the_jacobi_elliptic_solution(tilt):
    params = SimParameters(model="euler", initial_rotvec=[np.pi / 2, 0.0, tilt], rtol=1e-12, atol=1e-14)
    traj = simulate(params, 400.0, 0.002).trajectory
    inertia = params.rest_moments.sum() * 4 - 4 * params.rest_moments   # (5, 4.25, 1.25)
    s = traj.angular_momentum_body
    energy = traj.rotational_energy[0]
    s_sq = float(np.sum(params.angular_momentum**2))
    amp, lam, m, funcs = jacobi_solution(inertia[0], inertia[1], inertia[2], energy, s_sq)

    # e2·Ŝ changes sign every half period 2K(k)/λ
    half_period = 2 * ellipk(m) / lam
    crossings = zero_crossings(traj.t, s[:, 1])
    assert len(crossings) >= 4
    gaps = np.diff(crossings)
    assert np.max(np.abs(gaps - half_period)) < 1e-6 * half_period

    # body-frame components: |s_α(t)| = A_α |f_α(λ (t − t0))|, t0 = first zero of sn
    t0 = crossings[0]
    sn, cn, dn, _ = ellipj(lam * (traj.t - t0), m)
    values = {"sn": sn, "cn": cn, "dn": dn}
    # our axes: index 0 major, 1 intermediate, 2 minor (Landau's 3, 2, 1)
    landau_for_ours = {0: 2, 1: 1, 2: 0}
    for ours, landau in landau_for_ours.items():
        expected = amp[landau] * np.abs(values[funcs[landau]])
        # 2e-5 |S|: t0 comes from an interpolated zero crossing, its error grows the phase
        assert np.max(np.abs(np.abs(s[:, ours]) - expected)) < 2e-5 * np.sqrt(s_sq)


def test_rigid_body_matches_mujoco_free_body_rk4():
    mujoco = pytest.importorskip("mujoco", reason="MuJoCo is a test dependency (requirements/test.txt)")
    params = SimParameters(model="euler", rtol=1e-12, atol=1e-14)
    inertia = 4 * params.rest_moments.sum() - 4 * params.rest_moments
    xml = f"""
    <mujoco>
      <option gravity="0 0 0" integrator="RK4" timestep="0.001"/>
      <worldbody>
        <body name="box">
          <freejoint/>
          <inertial pos="0 0 0" mass="1" diaginertia="{inertia[0]} {inertia[1]} {inertia[2]}"/>
        </body>
      </worldbody>
    </mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    traj0 = simulate(params, 0.1, 0.1).trajectory
    data.qpos[3:7] = traj0.quaternion[0]
    data.qvel[3:6] = traj0.spin_velocity_body[0]      # free-joint ω is in the body frame
    t_end, dt_out = 60.0, 0.5
    traj = simulate(params, t_end, dt_out).trajectory
    every = int(round(dt_out / model.opt.timestep))
    peer = [data.qpos[3:7].copy()]
    for _ in range(len(traj) - 1):
        mujoco.mj_step(model, data, nstep=every)
        peer.append(data.qpos[3:7].copy())
    peer = np.array(peer)
    ours = traj.quaternion
    # same rotation ⇔ |⟨q, q'⟩| = 1; compare the principal axes directly
    from quasirigid_sim import quaternion_to_matrix
    diff = np.abs(quaternion_to_matrix(peer) - traj.rotation).max()
    assert np.all(np.abs(np.sum(peer * ours, axis=1)) > 1 - 1e-8)
    assert diff < 1e-5
    # and both flip: e2·Ŝ changes sign within the window
    assert np.any(traj.axis_alignment[:, 1] < -0.5)
