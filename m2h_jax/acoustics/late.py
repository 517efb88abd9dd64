"""Statistical late reverberation: Eyring RT60 per room, coupled-room energy exchange, and
decorrelated binaural noise tails (bake half).

Per room i and octave band b (H. Kuttruff, *Room Acoustics*, 5th ed., 2009, §5.1-5.3):
* Eyring equivalent absorption area of its closed surfaces (walls, windows, floor,
  ceiling, exposed furniture), with the air term added (not subtracted):
      A_i = -S_i ln(1 - mean alpha_i) + 4 m V_i;
* coupling areas C_ij = open doorway area (tau = 1) + shared wall area x 10^(-TL/10);
* RT60_i = (24 ln 10 / c) V_i / (A_i + sum_j C_ij)  (openings absorb like alpha = 1);
* steady-state diffuse energy for a source in room j (power balance of coupled rooms,
  Kuttruff §5.3; Cremer & Müller, *Principles and Applications of Room Acoustics*, vol. 1):
      K E = e_j,  K = diag(A + sum_j C) - C,
  scaled so that the direct sound at distance r has energy 1/r^2: the reverberant energy is
  16 pi (K^-1)_ij (the single-room classic 16 pi / A, i.e. p_rev^2 / p_dir^2 = 16 pi r^2/A).
The late tail starts at onset t_on = t_direct + max_order * (4 V / S) / c (the explicit image
sources cover the first orders) and carries the part of the diffuse energy after it:
E_late = 16 pi (K^-1)_ij exp(-13.8 t_on / RT60_i), decaying at the receiving room's RT60.

Tails: per room, two ear noises with the diffuse-field interaural coherence
sin(k D)/(k D), D = 2 x head radius (R. K. Cook et al., JASA 27, 1955), each shaped per band
by exp(-6.9 t / RT60_b) after a short raised-cosine fade-in, normalized to unit energy
per band and summed through the band crossover weights; stored as rfft spectra [2, F].
"""

from __future__ import annotations

import numpy as np

from m2h_jax.acoustics.geometry import Geometry, room_at
from m2h_jax.acoustics.image_sources import Tables
from m2h_jax.acoustics.materials import BAND_CENTERS
from m2h_jax.acoustics.synth import band_weights

LN1E6 = 6 * np.log(10.0)  # energy decay of 60 dB in nepers (13.8)


def _overlap(lo1, hi1, lo2, hi2):
    return max(0.0, min(hi1, hi2) - max(lo1, lo2))


def room_surfaces(geom: Geometry, tab: Tables):
    """Per room: volume V [R], closed area S [R], absorption sum S*alpha [R, B], coupling
    C [B, R, R] (m^2), and the mean free path 4V/S [R]."""
    rooms = geom.rooms
    nr = len(rooms)
    nb = tab.air.shape[0]
    h = geom.height
    vol = np.zeros(nr)
    area = np.zeros(nr)
    sa = np.zeros((nr, nb))
    coup = np.zeros((nb, nr, nr))
    box_room = room_at(geom, (geom.b_rect[:, :2] + geom.b_rect[:, 2:]) / 2)
    for i, (x0, y0, x1, y1) in enumerate(rooms):
        fa = (x1 - x0) * (y1 - y0)
        vol[i] = fa * h
        floor_a, ceil_a = fa, fa
        for k in np.flatnonzero(box_room == i):
            bx0, by0, bx1, by1 = geom.b_rect[k]
            bz0, bz1 = geom.b_z[k]
            foot = (bx1 - bx0) * (by1 - by0)
            vol[i] -= foot * (bz1 - bz0)
            floor_a -= foot
            sides = 2 * ((bx1 - bx0) + (by1 - by0)) * (bz1 - bz0)
            top = 0.0 if bz1 >= h - 1e-6 else foot
            ceil_a -= foot if bz1 >= h - 1e-6 else 0.0
            a_box = sides + top
            area[i] += a_box
            sa[i] += a_box * tab.absorption[geom.b_mat[k]]
        area[i] += floor_a + ceil_a
        sa[i] += floor_a * tab.absorption[geom.room_floor_mat[i]] + ceil_a * tab.ceiling
        # Wall pieces on the room's four sides (openings are gaps between pieces).
        for axis, c, lo, hi in ((0, x0, y0, y1), (0, x1, y0, y1), (1, y0, x0, x1), (1, y1, x0, x1)):
            on = np.flatnonzero((geom.w_axis == axis) & (np.abs(geom.w_c - c) < 1e-6))
            for k in on:
                a = _overlap(geom.w_lo[k], geom.w_hi[k], lo, hi) * (geom.w_z1[k] - geom.w_z0[k])
                area[i] += a
                sa[i] += a * tab.absorption[geom.w_mat[k]]
    # Coupling through shared wall pieces (transmission) and open doorways.
    for i in range(nr):
        for j in range(nr):
            if i == j:
                continue
            ri, rj = rooms[i], rooms[j]
            for axis in (0, 1):
                o = 1 - axis
                for c in (ri[axis], ri[axis + 2]):
                    if not (abs(c - rj[axis]) < 1e-6 or abs(c - rj[axis + 2]) < 1e-6):
                        continue
                    lo, hi = max(ri[o], rj[o]), min(ri[o + 2], rj[o + 2])
                    if hi <= lo:
                        continue
                    on = np.flatnonzero((geom.w_axis == axis) & (np.abs(geom.w_c - c) < 1e-6))
                    for k in on:
                        a = _overlap(geom.w_lo[k], geom.w_hi[k], lo, hi) * (
                            geom.w_z1[k] - geom.w_z0[k]
                        )
                        coup[:, i, j] += a * tab.transmission[geom.w_mat[k]] ** 2
                    for dx0, dy0, dx1, dy1, dh in geom.doors:
                        d_axis = 0 if abs(dx0 - dx1) < 1e-9 else 1
                        d_c = dx0 if d_axis == 0 else dy0
                        if d_axis != axis or abs(d_c - c) > 1e-6:
                            continue
                        dlo, dhi = (
                            (min(dy0, dy1), max(dy0, dy1))
                            if axis == 0
                            else (
                                min(dx0, dx1),
                                max(dx0, dx1),
                            )
                        )
                        coup[:, i, j] += _overlap(dlo, dhi, lo, hi) * dh
    return vol, area, sa, coup, 4 * vol / np.maximum(area, 1e-9)


def eyring_area(area: np.ndarray, sa: np.ndarray, vol: np.ndarray, air: np.ndarray) -> np.ndarray:
    """[R, B] Eyring equivalent absorption area -S ln(1 - mean alpha) + 4 m V."""
    mean_a = np.clip(sa / np.maximum(area, 1e-9)[:, None], 0.0, 0.999)
    return -area[:, None] * np.log1p(-mean_a) + 4 * air[None, :] * vol[:, None]


def eyring_rt60(vol: float, area: float, mean_alpha, air, c: float = 343.0) -> np.ndarray:
    """Eyring's reverberation time (s), air term added: 24 ln10 V / (c (-S ln(1-a) + 4mV))."""
    a = -area * np.log1p(-np.asarray(mean_alpha)) + 4 * np.asarray(air) * vol
    return 24 * np.log(10.0) * vol / (c * a)


def coupled_model(geom: Geometry, tab: Tables):
    """Room RT60 [R, B], reverberant energy 16 pi K^-1 [B, R_recv, R_src] and mean free path
    [R] of a scene (see the module docstring)."""
    vol, area, sa, coup, mfp = room_surfaces(geom, tab)
    a_closed = eyring_area(area, sa, vol, tab.air)  # [R, B]
    out_loss = coup.sum(axis=2).T  # [R, B]
    rt60 = 24 * np.log(10.0) * vol[:, None] / (tab.c * (a_closed + out_loss))
    nb = a_closed.shape[1]
    energy = np.zeros((nb, len(vol), len(vol)))
    for b in range(nb):
        k = np.diag(a_closed[:, b] + out_loss[:, b]) - coup[b]
        energy[b] = 16 * np.pi * np.linalg.inv(k)
    return rt60, energy, mfp


def late_energy(
    energy: np.ndarray,
    rt60: np.ndarray,
    room_r: np.ndarray,
    room_s: np.ndarray,
    onset_s: np.ndarray,
) -> np.ndarray:
    """[M, B] late-tail energy for pairs (receiver room, source room, onset in seconds)."""
    e = energy[:, room_r, room_s].T  # [M, B]
    return e * np.exp(-LN1E6 * onset_s[:, None] / rt60[room_r])


def tail_spectra(
    rt60: np.ndarray, n: int, fs: int, head_radius: float, fade_ms: float, c: float, seed
) -> np.ndarray:
    """[R, 2, n//2+1] complex64 rfft of unit-energy-per-band binaural noise tails."""
    rng = np.random.default_rng(np.random.SeedSequence(list(seed)))
    f = np.fft.rfftfreq(n, 1 / fs)
    w = band_weights(f, BAND_CENTERS)  # [B, F]
    kd = 2 * np.pi * f * (2 * head_radius) / c
    rho = np.where(kd < 1e-9, 1.0, np.sin(kd) / np.maximum(kd, 1e-9))
    t = np.arange(n) / fs
    nf = max(int(round(fade_ms * 1e-3 * fs)), 1)
    fade = np.ones(n)
    fade[:nf] = 0.5 - 0.5 * np.cos(np.pi * np.arange(nf) / nf)
    out = np.zeros((len(rt60), 2, len(f)), np.complex64)
    for i, rt in enumerate(rt60):
        n1 = np.fft.rfft(rng.standard_normal(n))
        n2 = np.fft.rfft(rng.standard_normal(n))
        ears = [n1, rho * n1 + np.sqrt(np.maximum(1 - rho**2, 0)) * n2]
        for e, spec in enumerate(ears):
            x = np.fft.irfft(spec, n)
            acc = np.zeros(len(f), np.complex128)
            for b, tb in enumerate(rt):
                y = x * fade * np.exp(-0.5 * LN1E6 * t / tb)
                y /= np.sqrt(np.sum(y**2))
                acc += w[b] * np.fft.rfft(y)
            out[i, e] = acc
    return out


def schroeder_t30(h: np.ndarray, fs: int) -> float:
    """RT60 from a fit of the Schroeder backward-integrated decay between -5 and -35 dB
    (ISO 3382-1 T30); NaN when the decay does not reach -35 dB."""
    e = np.cumsum(h[::-1].astype(np.float64) ** 2)[::-1]
    edc = 10 * np.log10(np.maximum(e / e[0], 1e-30))
    i5 = np.argmax(edc <= -5.0)
    i35 = np.argmax(edc <= -35.0)
    if edc[-1] > -35.0 or i35 <= i5:
        return float("nan")
    t = np.arange(i5, i35) / fs
    slope = np.polyfit(t, edc[i5:i35], 1)[0]
    return float(-60.0 / slope)
