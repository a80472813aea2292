"""C2-smooth platform trajectories with exact body rate and specific force.

Heading, speed, attitude and height are closed-form functions of time (quintic smooth
steps, polynomial bumps, sinusoids, a Fourier series for the gait impacts), so their first
and second derivatives are exact. Only the horizontal position is an integral: it is
computed on a 1 ms grid with the Euler-Maclaurin corrected trapezoid rule (uses the exact
acceleration; error O(dt^4)) and read back with cubic Hermite interpolation on (p, v).

Conventions: world z up, gravity (0, 0, -9.81); body = IMU frame, x forward, y left;
R = Rz(yaw) Ry(pitch) Rx(roll); specific force f = R^T (a - g).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ive
from scipy.spatial.transform import Rotation

from kiss_imu.config.sim import MotionOverrides, PlatformParams
from kiss_imu.sim.terrain import Terrain

GRAVITY = np.array([0.0, 0.0, -9.81])
_GRID_DT = 1e-3
_BOUNCE_KAPPA = 4.0  # sharpness of the touchdown impulses (von Mises shape)
_BOUNCE_HARMONICS = 10


def smoothstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic 0->1 step on [0, 1] (C2) with its first and second derivatives in x."""
    x = np.clip(x, 0.0, 1.0)
    return (x**3 * (10 - 15 * x + 6 * x**2), 30 * x**2 * (1 - x) ** 2, 60 * x * (1 - x) * (1 - 2 * x))


def bump(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1 - x^2)^3 on [-1, 1], zero outside (C2), and its derivative."""
    inside = np.abs(x) < 1
    u = np.where(inside, 1 - x**2, 0.0)
    return u**3, -6 * x * u**2


def zyx_quat(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of Rz(yaw) Ry(pitch) Rx(roll), closed form (faster than from_euler)."""
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], 1)


@dataclass(frozen=True)
class Motion:
    """The resolved motion knobs of one sequence (platform defaults + sequence overrides)."""

    kind: str
    speed: float
    body_height: float
    ramp_s: float
    turns_per_min: float
    turn_angle_deg: tuple[float, float]
    turn_duration_s: tuple[float, float]
    turn_slowdown: float
    meander_deg: float
    gait_hz: float
    bounce_peak: float
    sway_deg: float

    @staticmethod
    def resolve(p: PlatformParams, o: MotionOverrides) -> "Motion":
        gait = o.gait_scale if p.kind == "quadruped" else 1.0
        return Motion(
            kind=p.kind, speed=o.speed_mps or p.speed_mps, body_height=p.body_height_m, ramp_s=p.ramp_s,
            turns_per_min=p.turns_per_min if o.turns_per_min is None else o.turns_per_min,
            turn_angle_deg=tuple(o.turn_angle_deg or p.turn_angle_deg),
            turn_duration_s=tuple(o.turn_duration_s or p.turn_duration_s),
            turn_slowdown=p.turn_slowdown, meander_deg=p.meander_deg,
            gait_hz=p.gait_hz if p.kind == "quadruped" else 0.0,
            bounce_peak=p.bounce_peak_mps2 * gait if p.kind == "quadruped" else 0.0,
            sway_deg=p.sway_deg * gait if p.kind == "quadruped" else 0.0)


@dataclass(frozen=True)
class State:
    """Vectorised true states at times t (seconds from the recording start)."""

    t: np.ndarray
    p: np.ndarray  # (N, 3) IMU position in world
    v: np.ndarray  # (N, 3)
    a: np.ndarray  # (N, 3)
    rot: Rotation  # world <- body
    omega: np.ndarray  # (N, 3) body rate
    f: np.ndarray  # (N, 3) specific force, body
    envelope: np.ndarray  # (N,) 0 at rest, 1 cruising: gait/vibration activity
    turning: np.ndarray  # (N,) bool: inside a sharp turn


class Trajectory:
    """A random trajectory for one platform, drawn from `rng`."""

    def __init__(self, motion: Motion, duration: float, rest_s: float, terrain: Terrain,
                 rng: np.random.Generator):
        self.m, self.duration, self.rest, self.terrain = motion, duration, rest_s, terrain
        self.yaw0 = rng.uniform(-np.pi, np.pi)
        self._draw_turns(rng)
        n_mea = 2
        self.mea_amp = np.deg2rad(motion.meander_deg) * rng.uniform(0.5, 1.0, n_mea)
        self.mea_w = 2 * np.pi / rng.uniform(8.0, 25.0, n_mea)
        self.mea_ph = rng.uniform(0, 2 * np.pi, n_mea)
        self.gait_ph = rng.uniform(0, 2 * np.pi, 3)
        k = np.arange(1, _BOUNCE_HARMONICS + 1)
        ratio = ive(k, _BOUNCE_KAPPA) / ive(0, _BOUNCE_KAPPA)
        peak = 1.0 / ive(0, _BOUNCE_KAPPA) - 1.0  # exp(kappa)/I0(kappa) - 1
        self.bounce_c = motion.bounce_peak * 2 * ratio / peak  # acceleration Fourier coefficients
        self.bounce_k = k
        self._integrate_xy()

    # -- schedule -------------------------------------------------------------------------
    def _draw_turns(self, rng: np.random.Generator) -> None:
        m = self.m
        start = self.rest + m.ramp_s + 1.0
        span = self.duration - start
        n = int(round(m.turns_per_min * max(span, 0.0) / 60.0))
        t0, dur, ang = [], [], []
        if n > 0:
            slot = span / n
            cum = 0.0
            for i in range(n):
                d = min(rng.uniform(*m.turn_duration_s), 0.8 * slot)
                t0.append(start + i * slot + rng.uniform(0, slot - d))
                a = np.deg2rad(rng.uniform(*m.turn_angle_deg))
                # Turn back when the heading has drifted far: keeps the path compact.
                sign = -np.sign(cum) if abs(cum) > np.pi / 2 else rng.choice([-1.0, 1.0])
                cum += sign * a
                dur.append(d)
                ang.append(sign * a)
        self.turn_t0, self.turn_dur, self.turn_ang = np.array(t0), np.array(dur), np.array(ang)

    # -- closed-form parts ---------------------------------------------------------------
    def _envelope(self, t):
        s, ds, dds = smoothstep((t - self.rest) / self.m.ramp_s)
        return s, ds / self.m.ramp_s, dds / self.m.ramp_s**2

    def _heading(self, t):
        """Travel heading psi and its rate (meander scaled by the envelope + sharp turns)."""
        e, de, _ = self._envelope(t)
        arg = np.outer(t, self.mea_w) + self.mea_ph
        mea = np.sin(arg) @ self.mea_amp
        dmea = np.cos(arg) @ (self.mea_amp * self.mea_w)
        psi = self.yaw0 + e * mea
        dpsi = de * mea + e * dmea
        for t0, d, a in zip(self.turn_t0, self.turn_dur, self.turn_ang):
            s, ds, _ = smoothstep((t - t0) / d)
            psi = psi + a * s
            dpsi = dpsi + a * ds / d
        return psi, dpsi

    def _speed(self, t):
        e, de, _ = self._envelope(t)
        slow, dslow = np.zeros_like(t), np.zeros_like(t)
        for t0, d in zip(self.turn_t0, self.turn_dur):
            b, db = bump((t - t0 - d / 2) / (d / 2))
            slow += self.m.turn_slowdown * b
            dslow += self.m.turn_slowdown * db / (d / 2)
        v = self.m.speed * e * (1 - slow)
        dv = self.m.speed * (de * (1 - slow) - e * dslow)
        return v, dv

    def _turning(self, t):
        out = np.zeros(t.shape, bool)
        for t0, d in zip(self.turn_t0, self.turn_dur):
            out |= (t >= t0) & (t <= t0 + d)
        return out

    def _xy_va(self, t):
        psi, dpsi = self._heading(t)
        v, dv = self._speed(t)
        u = np.stack([np.cos(psi), np.sin(psi)], 1)
        n = np.stack([-np.sin(psi), np.cos(psi)], 1)
        vel = v[:, None] * u
        acc = dv[:, None] * u + (v * dpsi)[:, None] * n
        return vel, acc, psi, dpsi, u, n

    def _integrate_xy(self) -> None:
        n = int(np.ceil(self.duration / _GRID_DT)) + 2
        self.grid_t = np.arange(n) * _GRID_DT
        vel, acc, *_ = self._xy_va(self.grid_t)
        inc = _GRID_DT / 2 * (vel[1:] + vel[:-1]) + _GRID_DT**2 / 12 * (acc[:-1] - acc[1:])
        self.grid_p = np.vstack([np.zeros((1, 2)), np.cumsum(inc, 0)])
        self.grid_v = vel

    def _xy(self, t):
        """Cubic Hermite interpolation of the integrated position (exact velocities at nodes)."""
        i = np.clip(np.floor(t / _GRID_DT).astype(np.int64), 0, len(self.grid_t) - 2)
        s = ((t - self.grid_t[i]) / _GRID_DT)[:, None]
        h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
        h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
        return (h00 * self.grid_p[i] + h10 * _GRID_DT * self.grid_v[i]
                + h01 * self.grid_p[i + 1] + h11 * _GRID_DT * self.grid_v[i + 1])

    def path_xy(self, t: np.ndarray) -> np.ndarray:
        return self._xy(np.asarray(t, float))

    # -- full state ----------------------------------------------------------------------
    def state(self, t: np.ndarray) -> State:
        t = np.asarray(t, dtype=np.float64)
        m = self.m
        vxy, axy, psi, dpsi, u, n = self._xy_va(t)
        pxy = self._xy(t)
        e, de, dde = self._envelope(t)
        tw = self.terrain.ride
        h, g, H = tw.height(pxy), tw.grad(pxy), tw.hess(pxy)
        # Height: ridden ground + body height + gait bounce (envelope-scaled Fourier series).
        wb = 2 * np.pi * 2 * m.gait_hz  # two touchdowns (diagonal leg pairs) per stride
        if m.bounce_peak > 0 and wb > 0:
            arg = np.outer(wb * t + self.gait_ph[0], self.bounce_k)  # phase shifts every harmonic alike
            cz = -self.bounce_c / (wb * self.bounce_k) ** 2
            b = np.cos(arg) @ cz
            db = -np.sin(arg) @ (cz * wb * self.bounce_k)
            ddb = np.cos(arg) @ self.bounce_c
        else:
            b = db = ddb = np.zeros_like(t)
        Hv = np.einsum("nij,nj->ni", H, vxy)
        z = h + m.body_height + e * b
        dz = np.einsum("ni,ni->n", g, vxy) + de * b + e * db
        ddz = np.einsum("ni,ni->n", vxy, Hv) + np.einsum("ni,ni->n", g, axy) + dde * b + 2 * de * db + e * ddb
        # Attitude: follow the ridden slope (pitch up hill, roll with the side slope) + gait sway.
        sf, sl = np.einsum("ni,ni->n", g, u), np.einsum("ni,ni->n", g, n)
        dsf = np.einsum("ni,ni->n", Hv, u) + np.einsum("ni,ni->n", g, n) * dpsi
        dsl = np.einsum("ni,ni->n", Hv, n) - np.einsum("ni,ni->n", g, u) * dpsi
        pitch, dpitch = -np.arctan(sf), -dsf / (1 + sf**2)
        roll, droll = np.arctan(sl), dsl / (1 + sl**2)
        yaw, dyaw = psi, dpsi
        if m.sway_deg > 0 and m.gait_hz > 0:
            amp = np.deg2rad(m.sway_deg) * np.sqrt(2)  # sinusoid of that std
            ws = 2 * np.pi * m.gait_hz
            for k, (ph, mult, w) in enumerate([(self.gait_ph[1], 1.0, ws), (self.gait_ph[2], 1.0, 2 * ws),
                                               (self.gait_ph[0], 0.5, ws)]):
                s, c = np.sin(w * t + ph), np.cos(w * t + ph)
                val, dval = amp * mult * e * s, amp * mult * (de * s + e * w * c)
                if k == 0:  # roll at the stride frequency
                    roll, droll = roll + val, droll + dval
                elif k == 1:  # pitch at the step frequency
                    pitch, dpitch = pitch + val, dpitch + dval
                else:  # small yaw wobble
                    yaw, dyaw = yaw + val, dyaw + dval
        rot = Rotation.from_quat(zyx_quat(yaw, pitch, roll))
        sp, cp, sr, cr = np.sin(pitch), np.cos(pitch), np.sin(roll), np.cos(roll)
        omega = np.stack([droll - dyaw * sp,
                          dpitch * cr + dyaw * cp * sr,
                          -dpitch * sr + dyaw * cp * cr], 1)
        p = np.column_stack([pxy, z])
        v = np.column_stack([vxy, dz])
        a = np.column_stack([axy, ddz])
        f = rot.inv().apply(a - GRAVITY)
        return State(t, p, v, a, rot, omega, f, e, self._turning(t))
