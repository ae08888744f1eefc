"""Rotations and rigid transforms on arrays. Quaternions are ``(..., 4)`` float64, **w first**.

All functions broadcast over leading axes and never normalize silently unless they say so.
"""

from __future__ import annotations

import numpy as np

_AXES = {"X": 0, "Y": 1, "Z": 2}


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """q : (..., 4) -> (..., 4) unit quaternions (w first)."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply b, then a). a, b : (..., 4) -> (..., 4)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion). q : (..., 4) -> (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) w first -> rotation matrices (..., 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    m = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return m.reshape(m.shape[:-1] + (3, 3))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4), w first, w >= 0.

    Shepperd's method: picks the largest of (trace, diagonal) per matrix for stability.
    """
    m = np.asarray(m, dtype=np.float64)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    with np.errstate(divide="ignore", invalid="ignore"):  # unpicked cases may divide by 0
        tr = np.trace(m, axis1=1, axis2=2)
        diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)  # (b, 4)
        pick = np.argmax(diag, axis=1)
        q = np.empty((len(m), 4))
        # case 0: trace largest
        s = np.sqrt(np.maximum(1.0 + tr, 0.0)) * 2  # 4w
        q0 = np.stack([0.25 * s, (m[:, 2, 1] - m[:, 1, 2]) / s, (m[:, 0, 2] - m[:, 2, 0]) / s,
                       (m[:, 1, 0] - m[:, 0, 1]) / s], axis=1)
        s = np.sqrt(np.maximum(1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], 0.0)) * 2  # 4x
        q1 = np.stack([(m[:, 2, 1] - m[:, 1, 2]) / s, 0.25 * s, (m[:, 0, 1] + m[:, 1, 0]) / s,
                       (m[:, 0, 2] + m[:, 2, 0]) / s], axis=1)
        s = np.sqrt(np.maximum(1.0 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2], 0.0)) * 2  # 4y
        q2 = np.stack([(m[:, 0, 2] - m[:, 2, 0]) / s, (m[:, 0, 1] + m[:, 1, 0]) / s, 0.25 * s,
                       (m[:, 1, 2] + m[:, 2, 1]) / s], axis=1)
        s = np.sqrt(np.maximum(1.0 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1], 0.0)) * 2  # 4z
        q3 = np.stack([(m[:, 1, 0] - m[:, 0, 1]) / s, (m[:, 0, 2] + m[:, 2, 0]) / s,
                       (m[:, 1, 2] + m[:, 2, 1]) / s, 0.25 * s], axis=1)
        for i, qi in enumerate((q0, q1, q2, q3)):
            q[pick == i] = qi[pick == i]
    q = quat_normalize(q)
    q[q[:, 0] < 0] *= -1
    return q.reshape(shape + (4,))


def axis_angle_to_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """axis : (..., 3) (normalized here), angle : (...) radians -> (..., 4) w first."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=np.float64)
    return np.concatenate([np.cos(half)[..., None], np.sin(half)[..., None] * axis], axis=-1)


def euler_to_quat(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles as BVH writes them -> quaternions.

    angles_deg : (..., len(order)) degrees, in channel order
    order : str such as "ZXY": the rotation is ``R = R_Z(a0) @ R_X(a1) @ R_Y(a2)`` (BVH channel
      order, each about the already-rotated axes).
    Returns (..., 4) w first.
    """
    a = np.radians(np.asarray(angles_deg, dtype=np.float64))
    q = np.zeros(a.shape[:-1] + (4,))
    q[..., 0] = 1.0
    for i, ax in enumerate(order.upper()):
        axis = np.zeros(3)
        axis[_AXES[ax]] = 1.0
        q = quat_mul(q, axis_angle_to_quat(np.broadcast_to(axis, a.shape[:-1] + (3,)), a[..., i]))
    return q


def trs_to_matrix(t: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Compose ``T @ R @ S``. t : (..., 3), q : (..., 4) w first, s : (..., 3) -> (..., 4, 4)."""
    t, s = np.asarray(t, dtype=np.float64), np.asarray(s, dtype=np.float64)
    r = quat_to_matrix(q)  # (..., 3, 3)
    shape = np.broadcast_shapes(t.shape[:-1], r.shape[:-2], s.shape[:-1])
    m = np.zeros(shape + (4, 4))
    m[..., :3, :3] = r * s[..., None, :]  # columns scaled: R @ diag(s)
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def matrix_to_trs(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decompose affine (..., 4, 4) = T @ R @ S (no shear assumed) -> t (..., 3), q (..., 4), s (..., 3).

    A negative determinant is put into the x scale (glTF and Blender do the same).
    """
    m = np.asarray(m, dtype=np.float64)
    t = m[..., :3, 3].copy()
    a = m[..., :3, :3]
    s = np.linalg.norm(a, axis=-2)  # column norms, (..., 3)
    neg = np.linalg.det(a) < 0
    s[..., 0] = np.where(neg, -s[..., 0], s[..., 0])
    r = a / np.where(s == 0, 1.0, s)[..., None, :]
    return t, matrix_to_quat(r), s


def apply(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply affine transforms (..., 4, 4) to points (..., 3) -> (..., 3)."""
    m = np.asarray(m)
    return np.einsum("...ij,...j->...i", m[..., :3, :3], points) + m[..., :3, 3]


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest-arc quaternion rotating direction ``a`` onto ``b``. a, b : (..., 3) -> (..., 4).

    Antiparallel inputs rotate by pi about an axis perpendicular to ``a``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    w = 1.0 + np.sum(a * b, axis=-1)
    xyz = np.cross(a, b)
    anti = w < 1e-12
    if np.any(anti):
        # any axis perpendicular to a
        alt = np.cross(a, np.array([1.0, 0.0, 0.0]))
        small = np.linalg.norm(alt, axis=-1) < 1e-6
        alt = np.where(small[..., None], np.cross(a, np.array([0.0, 1.0, 0.0])), alt)
        xyz = np.where(anti[..., None], alt, xyz)
        w = np.where(anti, 0.0, w)
    return quat_normalize(np.concatenate([w[..., None], xyz], axis=-1))


def kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rotations taking point sets a onto b in the (weighted) least-squares sense (no reflection).

    a : (..., n, 3), b : (..., n, 3) float64; w : (n,) float64 weights or None -> (..., 3, 3)
    """
    if w is None:
        h = np.einsum("...ni,...nj->...ij", a, b)  # (..., 3, 3) covariance
    else:
        h = np.einsum("n,...ni,...nj->...ij", w, a, b)  # (..., 3, 3) weighted covariance
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.ones(h.shape[:-2] + (3,))
    fix[..., 2] = np.where(d == 0, 1.0, d)
    return np.swapaxes(vt, -1, -2) @ (fix[..., :, None] * np.swapaxes(u, -1, -2))
