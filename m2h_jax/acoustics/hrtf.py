"""Head-related transfer functions as direction tables of octave-band gains and ear delays
(bake half; the tables travel in the acoustic bank to the run-time synth).

Head frame: x forward, y left, z up; azimuth counter-clockwise from the front (+90 deg =
left), elevation up from the horizontal plane. Ear 0 is the left ear, ear 1 the right.
Table grid: azimuth k * az_step (k = 0..360/az_step - 1), elevation -90 + l * el_step.

* `brown_duda_table`: C. P. Brown & R. O. Duda, "A structural model for binaural sound
  synthesis", IEEE Trans. Speech Audio Proc. 6(5), 1998, §III-A: spherical head of radius a,
  ears at +-ear_azimuth (100 deg in the paper), head-shadow one-pole/one-zero filter
      H(w, theta) = (1 + j alpha(theta) w / (2 w0)) / (1 + j w / (2 w0)),  w0 = c / a,
      alpha(theta) = (1 + alpha_min/2) + (1 - alpha_min/2) cos(theta / theta_min * 180 deg),
  alpha_min = 0.1, theta_min = 150 deg, theta = angle between source direction and the ear;
  its magnitude is taken at the band centres (it is a smooth shelf, so one gain per octave
  band loses little); delay T(theta) = -(a/c) cos(theta) for theta < 90 deg, else
  (a/c)(theta - 90 deg) (Woodworth's formula as written by Brown & Duda, eq. 9). The filter's
  small extra low-frequency phase delay is not modelled.
* `sofa_table`: a measured HRIR set in the AES69 SOFA format (e.g. MIT KEMAR), reduced to the
  same table: per direction and ear the octave-band RMS gain (diffuse-field equalized: divided
  by the RMS over directions) and the onset delay (first sample at >= 20 % of the peak,
  relative to the median over directions). Spectral detail finer than an octave is lost.
* `omni_table`: unit gains, zero delays (validation against omnidirectional references).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from m2h_jax.acoustics.materials import BAND_CENTERS
from m2h_jax.acoustics.synth import band_weights


def grid(az_step: float, el_step: float) -> tuple[np.ndarray, np.ndarray]:
    az = np.deg2rad(np.arange(0.0, 360.0, az_step))
    el = np.deg2rad(np.arange(-90.0, 90.0 + 1e-9, el_step))
    return az, el


def unit_vectors(az: np.ndarray, el: np.ndarray) -> np.ndarray:
    """[A, E, 3] unit vectors of the grid directions."""
    a, e = np.meshgrid(az, el, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1)


def brown_duda_table(
    az_step: float,
    el_step: float,
    head_radius: float,
    ear_azimuth_deg: float,
    c: float,
    fs: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(gain [A, E, 2, B], delay [A, E, 2] samples) of the spherical-head model."""
    u = unit_vectors(*grid(az_step, el_step))
    ear_az = np.deg2rad(np.array([ear_azimuth_deg, -ear_azimuth_deg]))
    ears = np.stack([np.cos(ear_az), np.sin(ear_az), np.zeros(2)], -1)  # [2, 3]
    theta = np.arccos(np.clip(u @ ears.T, -1.0, 1.0))  # [A, E, 2]
    alpha_min, theta_min = 0.1, np.deg2rad(150.0)
    alpha = (1 + alpha_min / 2) + (1 - alpha_min / 2) * np.cos(theta / theta_min * np.pi)
    w = 2 * np.pi * BAND_CENTERS
    x = w / (2 * c / head_radius)
    gain = np.sqrt((1 + (alpha[..., None] * x) ** 2) / (1 + x**2))
    a_c = head_radius / c
    delay = np.where(theta < np.pi / 2, -a_c * np.cos(theta), a_c * (theta - np.pi / 2))
    return gain.astype(np.float32), (delay * fs).astype(np.float32)


def omni_table(az_step: float, el_step: float) -> tuple[np.ndarray, np.ndarray]:
    az, el = grid(az_step, el_step)
    return (
        np.ones((len(az), len(el), 2, len(BAND_CENTERS)), np.float32),
        np.zeros((len(az), len(el), 2), np.float32),
    )


def read_sofa(path: str | Path) -> tuple[np.ndarray, np.ndarray, float]:
    """(HRIRs [M, 2, N], source positions [M, 3] as az deg, el deg, r, sample rate) from a
    SOFA (AES69) file: netCDF-4/HDF5 through h5py when installed, else a netCDF-3 file
    through scipy (same variables and conventions)."""
    path = Path(path)
    try:
        import h5py  # type: ignore[import-not-found]
    except ImportError:
        h5py = None
    with open(path, "rb") as f:
        magic = f.read(8)
    if magic.startswith(b"\x89HDF"):
        if h5py is None:
            raise RuntimeError(f"{path}: a netCDF-4/HDF5 SOFA file needs h5py (pip install h5py)")
        with h5py.File(path, "r") as f:
            ir = np.asarray(f["Data.IR"], np.float64)
            pos = np.asarray(f["SourcePosition"], np.float64)
            fs = float(np.asarray(f["Data.SamplingRate"]).ravel()[0])
            ptype = f["SourcePosition"].attrs.get("Type", b"spherical")
    else:
        from scipy.io import netcdf_file

        with netcdf_file(path, "r", mmap=False) as f:
            ir = np.array(f.variables["Data.IR"].data, np.float64)
            pos = np.array(f.variables["SourcePosition"].data, np.float64)
            fs = float(np.ravel(f.variables["Data.SamplingRate"].data)[0])
            ptype = getattr(f.variables["SourcePosition"], "Type", b"spherical")
    if isinstance(ptype, bytes | np.bytes_):
        ptype = ptype.decode()
    if str(ptype).lower().startswith("cart"):
        x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
        r = np.sqrt(x**2 + y**2 + z**2)
        pos = np.stack(
            [np.rad2deg(np.arctan2(y, x)), np.rad2deg(np.arcsin(z / np.maximum(r, 1e-12))), r], 1
        )
    if ir.ndim != 3 or ir.shape[1] != 2:
        raise ValueError(f"{path}: Data.IR must be [M, 2, N], got {ir.shape}")
    return ir, pos, fs


def sofa_table(
    path: str | Path, az_step: float, el_step: float, fs: int
) -> tuple[np.ndarray, np.ndarray]:
    """(gain [A, E, 2, B], delay [A, E, 2] samples at fs) from a measured SOFA HRIR set."""
    ir, pos, fs_in = read_sofa(path)
    nfft = max(512, 1 << int(np.ceil(np.log2(ir.shape[-1]))))
    spec = np.abs(np.fft.rfft(ir, nfft, axis=-1)) ** 2  # [M, 2, F]
    w = band_weights(np.fft.rfftfreq(nfft, 1 / fs_in), BAND_CENTERS)  # [B, F]
    band = np.sqrt(np.einsum("mef,bf->meb", spec, w) / np.maximum(w.sum(1), 1e-12))
    band /= np.sqrt(np.mean(band**2, axis=0, keepdims=True))  # diffuse-field equalization
    mag = np.abs(ir)
    onset = np.argmax(mag >= 0.2 * mag.max(axis=-1, keepdims=True), axis=-1).astype(np.float64)
    onset = (onset - np.median(onset.mean(axis=1))) / fs_in * fs  # [M, 2] samples at fs
    a, e = np.deg2rad(pos[:, 0]), np.deg2rad(pos[:, 1])
    meas = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1)  # [M, 3]
    u = unit_vectors(*grid(az_step, el_step))
    nearest = np.argmax(u @ meas.T, axis=-1)  # [A, E]
    return band[nearest].astype(np.float32), onset[nearest].astype(np.float32)


def write_sofa_netcdf3(path: str | Path, ir: np.ndarray, pos_deg: np.ndarray, fs: float) -> Path:
    """Write a minimal SOFA (SimpleFreeFieldHRIR) file as netCDF-3 (for tests and tools)."""
    from scipy.io import netcdf_file

    path = Path(path)
    m, r, n = ir.shape
    with netcdf_file(path, "w") as f:
        f.Conventions = "SOFA"
        f.SOFAConventions = "SimpleFreeFieldHRIR"
        f.DataType = "FIR"
        f.createDimension("M", m)
        f.createDimension("R", r)
        f.createDimension("N", n)
        f.createDimension("C", 3)
        f.createDimension("I", 1)
        v = f.createVariable("Data.IR", "d", ("M", "R", "N"))
        v[:] = ir
        v = f.createVariable("Data.SamplingRate", "d", ("I",))
        v[:] = fs
        v.Units = "hertz"
        v = f.createVariable("SourcePosition", "d", ("M", "C"))
        v[:] = pos_deg
        v.Type = "spherical"
        v.Units = "degree, degree, metre"
    return path
