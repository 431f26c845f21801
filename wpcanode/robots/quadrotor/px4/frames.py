"""The one place where frames change: the engine's world ENU (x east, y north, z up) and body FLU
(x forward, y left, z up) against PX4's world NED (x north, y east, z down) and body FRD (x
forward, y right, z down). Engine quaternions are [x, y, z, w] (body -> world); MAVLink's are
[w, x, y, z] (body FRD -> world NED).

Both changes are proper rotations: NED = T ENU with T swapping x and y and negating z, FRD = B FLU
with B = diag(1, -1, -1). The attitude R_ned_frd = T R_enu_flu B (T and B are their own inverses).
"""

from __future__ import annotations

import numpy as np

ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def world_vector_enu_to_ned(v) -> np.ndarray:
    """Positions, velocities, forces: (..., 3) ENU -> NED (the same map both ways)."""
    return np.asarray(v, np.float64) @ ENU_TO_NED.T


world_vector_ned_to_enu = world_vector_enu_to_ned


def body_vector_flu_to_frd(v) -> np.ndarray:
    """Body rates, body forces: (..., 3) FLU -> FRD (the same map both ways)."""
    return np.asarray(v, np.float64) @ FLU_TO_FRD.T


body_vector_frd_to_flu = body_vector_flu_to_frd


def quat_xyzw_to_matrix(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_wxyz_to_matrix(q) -> np.ndarray:
    """The rotation of a MAVLink (w-first) quaternion."""
    w, x, y, z = q
    return quat_xyzw_to_matrix([x, y, z, w])


def matrix_to_quat_xyzw(r) -> np.ndarray:
    """A unit quaternion [x, y, z, w] with w >= 0 for a rotation matrix (Shepperd's method)."""
    r = np.asarray(r, np.float64)
    t = np.trace(r)
    if t > 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i], q[j], q[k] = 0.25 * s, (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def attitude_enu_flu_to_ned_frd(q_xyzw) -> np.ndarray:
    """Engine attitude [x, y, z, w] (FLU -> ENU) -> MAVLink [w, x, y, z] (FRD -> NED)."""
    x, y, z, w = matrix_to_quat_xyzw(ENU_TO_NED @ quat_xyzw_to_matrix(q_xyzw) @ FLU_TO_FRD)
    return np.array([w, x, y, z])


def attitude_ned_frd_to_enu_flu(q_wxyz) -> np.ndarray:
    """MAVLink [w, x, y, z] (FRD -> NED) -> engine attitude [x, y, z, w] (FLU -> ENU)."""
    return matrix_to_quat_xyzw(ENU_TO_NED @ quat_wxyz_to_matrix(q_wxyz) @ FLU_TO_FRD)


EARTH_RADIUS = 6_371_000.0  # m, the mean radius: the local tangent plane's scale about the origin


def ned_to_geodetic(origin, ned) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a local NED point about ``origin`` = (lat deg, lon deg, alt m),
    on the tangent plane (an azimuthal equidistant map about the origin, as PX4's map_projection:
    sub-millimetre against the sphere within a kilometre)."""
    lat0, lon0, alt0 = (float(v) for v in origin)
    n, e, d = (float(v) for v in ned)
    phi0, lam0 = np.radians(lat0), np.radians(lon0)
    x, y = n / EARTH_RADIUS, e / EARTH_RADIUS
    c = np.hypot(x, y)
    if c == 0.0:
        return lat0, lon0, alt0 - d
    sin_c, cos_c = np.sin(c), np.cos(c)
    phi = np.arcsin(cos_c * np.sin(phi0) + x * sin_c * np.cos(phi0) / c)
    lam = lam0 + np.arctan2(y * sin_c, c * np.cos(phi0) * cos_c - x * np.sin(phi0) * sin_c)
    return float(np.degrees(phi)), float(np.degrees(lam)), alt0 - d


def geodetic_to_ned(origin, lat: float, lon: float, alt: float) -> np.ndarray:
    """The local NED point of (lat deg, lon deg, alt m AMSL) about ``origin``: ned_to_geodetic's inverse."""
    lat0, lon0, alt0 = (float(v) for v in origin)
    phi0, phi, dlam = np.radians(lat0), np.radians(lat), np.radians(lon - lon0)
    cos_c = np.sin(phi0) * np.sin(phi) + np.cos(phi0) * np.cos(phi) * np.cos(dlam)
    c = np.arccos(np.clip(cos_c, -1.0, 1.0))
    k = c / np.sin(c) if c > 1e-12 else 1.0
    north = k * (np.cos(phi0) * np.sin(phi) - np.sin(phi0) * np.cos(phi) * np.cos(dlam))
    east = k * np.cos(phi) * np.sin(dlam)
    return np.array([north * EARTH_RADIUS, east * EARTH_RADIUS, alt0 - alt])
