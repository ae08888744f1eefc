"""Forward kinematics, linear blend skinning (LBS) and dual-quaternion skinning (DQS).

Conventions
-----------
- Joint transforms are ``(..., k, 4, 4)`` affine matrices acting on column vectors.
- A *skin matrix* is ``G_j @ inverse_bind[j]``: it maps a bind-pose vertex (world space) to its
  posed position when the vertex follows joint ``j`` alone.
- Quaternions are ``(..., 4)`` **w first**.
- Influences are dense ``(v, n)`` slots: ``joint_idx`` int, ``weights`` float; weights are
  normalized here by their row sum (Blender does the same), and a row that sums to zero is a
  ``ValueError`` (the loader fixes those rows; skinning does not guess).

Backends
--------
``lbs``, ``dqs``, ``skin_matrices``, ``LinearBlendSkinner`` and ``DualQuaternionSkinner`` accept
numpy arrays or torch tensors (CPU or CUDA). The math is written once against a thin adapter
(``_NumpyOps`` / ``_TorchOps``, picked from the input type by ``_ops``): numpy uses scipy.sparse
for the sparse products, torch ``torch.sparse_csr`` on the input's device.
torch is imported only when a tensor is passed. Forward kinematics is numpy float64 (it is
``O(k)`` per pose and runs on the host).
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp

from ..constants import EPS_LENGTH, EPS_WEIGHT
from .transforms import matrix_to_trs, quat_mul, trs_to_matrix

# A joint whose polar factor P (skin matrix = [R|t] @ [P|0]) is within this of the identity
# (max abs entry) counts as rigid and skips DQS phase 1 (the scale/shear blend).
DQS_RIGID_TOL = 1e-12
_POLAR_MAX_ITER = 40  # Newton polar iterations (typically 3-8 to converge)
_POLAR_TOL = 1e-14    # stop when no entry of the iterate changes by more
_DQS_BLOCK = 1 << 15  # (vertex, pose) pairs per block of DQS per-vertex arithmetic


# ------------------------------------------------------------------------------------------
# backend adapter: the only place numpy and torch differ
# ------------------------------------------------------------------------------------------
class _NumpyOps:
    name = "numpy"

    def asarray(self, x, like=None, dtype=None):
        return np.asarray(x, dtype=dtype)

    def float_dtype(self, *xs):
        dt = np.result_type(*[np.asarray(x).dtype for x in xs])
        return dt if np.issubdtype(dt, np.floating) else np.dtype(np.float64)

    def to_numpy(self, x):
        return np.asarray(x)

    def stack(self, xs, axis):
        return np.stack(xs, axis=axis)

    def sum(self, x, axis, keepdims=False):
        return np.sum(x, axis=axis, keepdims=keepdims)

    def sqrt(self, x):
        return np.sqrt(x)

    def where(self, c, a, b):
        return np.where(c, a, b)

    def concat(self, xs, axis):
        return np.concatenate(xs, axis=axis)

    def is_gpu(self, x):
        return False

    def inv(self, a):
        return np.linalg.inv(a)

    def det(self, a):
        return np.linalg.det(a)

    def abs_max(self, x):
        return float(np.max(np.abs(x))) if x.size else 0.0

    def abs_pow(self, x, e):
        return np.abs(x) ** e

    def transpose(self, x):
        return np.swapaxes(x, -1, -2)

    def permute(self, x, axes):
        return np.transpose(x, axes)

    def contiguous(self, x):
        return np.ascontiguousarray(x)

    def csr(self, indptr, indices, data, shape, like):
        return sp.csr_matrix((data.astype(like.dtype), indices, indptr), shape=shape)

    def spmm(self, a, b):
        return a @ b


class _TorchOps:
    name = "torch"

    def __init__(self):
        import torch

        self.torch = torch

    def asarray(self, x, like=None, dtype=None):
        t = self.torch
        if isinstance(x, t.Tensor):
            out = x
        else:
            out = t.as_tensor(np.asarray(x))
        if like is not None:
            out = out.to(like.device)
        return out if dtype is None else out.to(dtype)

    def float_dtype(self, *xs):
        t = self.torch
        dts = [x.dtype for x in xs if isinstance(x, t.Tensor) and x.is_floating_point()]
        dts += [t.float64 for x in xs if isinstance(x, np.ndarray) and x.dtype == np.float64]
        if not dts:
            return t.float64
        out = dts[0]
        for d in dts[1:]:
            out = t.promote_types(out, d)
        return out

    def to_numpy(self, x):
        return x.detach().cpu().numpy() if isinstance(x, self.torch.Tensor) else np.asarray(x)

    def stack(self, xs, axis):
        return self.torch.stack(xs, dim=axis)

    def sum(self, x, axis, keepdims=False):
        return self.torch.sum(x, dim=axis, keepdim=keepdims)

    def sqrt(self, x):
        return self.torch.sqrt(x)

    def where(self, c, a, b):
        t = self.torch
        a = a if isinstance(a, t.Tensor) else t.as_tensor(a, dtype=b.dtype if isinstance(b, t.Tensor) else None, device=c.device)
        b = b if isinstance(b, t.Tensor) else t.as_tensor(b, dtype=a.dtype, device=c.device)
        return t.where(c, a, b)

    def concat(self, xs, axis):
        return self.torch.cat(xs, dim=axis)

    def is_gpu(self, x):
        return x.device.type != "cpu"

    def inv(self, a):
        return self.torch.linalg.inv(a)

    def det(self, a):
        return self.torch.linalg.det(a)

    def abs_max(self, x):
        return float(x.detach().abs().max()) if x.numel() else 0.0

    def abs_pow(self, x, e):
        return x.abs() ** e

    def transpose(self, x):
        return x.transpose(-1, -2)

    def permute(self, x, axes):
        return x.permute(*axes)

    def contiguous(self, x):
        return x.contiguous()

    def csr(self, indptr, indices, data, shape, like):
        t = self.torch
        with warnings.catch_warnings():  # "sparse CSR support is in beta state"
            warnings.simplefilter("ignore", UserWarning)
            return t.sparse_csr_tensor(t.as_tensor(indptr, device=like.device), t.as_tensor(indices, device=like.device),
                                       t.as_tensor(data, device=like.device, dtype=like.dtype), size=shape,
                                       check_invariants=False)

    def spmm(self, a, b):
        return a @ b


_NUMPY = _NumpyOps()
_TORCH = None


def _ops(*xs):
    """The adapter for the inputs: torch if any of them is a torch tensor, numpy otherwise."""
    global _TORCH
    for x in xs:
        if type(x).__module__.startswith("torch"):
            if _TORCH is None:
                _TORCH = _TorchOps()
            return _TORCH
    return _NUMPY


# ------------------------------------------------------------------------------------------
# forward kinematics
# ------------------------------------------------------------------------------------------
def bind_local_matrices(character) -> np.ndarray:
    """Bind-pose local transforms ``inv(bind_global[parent]) @ bind_global[j]``, roots
    ``inv(base[j]) @ bind_global[j]`` -> (k, 4, 4) float64."""
    parents = np.asarray(character.parents, dtype=np.int64)
    bind = np.asarray(character.bind_global, dtype=np.float64)
    base = np.asarray(character.base, dtype=np.float64)
    parent_g = np.where((parents >= 0)[:, None, None], bind[np.maximum(parents, 0)], base)  # (k, 4, 4)
    return np.linalg.solve(parent_g, bind)


def joint_depths(parents: np.ndarray) -> np.ndarray:
    """Depth of each joint (roots 0). parents : (k,) int, topologically ordered -> (k,) int64.

    Raises ``ValueError`` when a parent does not come before its child.
    """
    parents = np.asarray(parents, dtype=np.int64)
    k = len(parents)
    bad = np.nonzero((parents >= np.arange(k)) | (parents < -1))[0]
    if len(bad):
        j = int(bad[0])
        raise ValueError(f"parents must be topologically ordered (-1 <= parents[j] < j); "
                         f"parents[{j}] = {int(parents[j])}")
    depth = np.zeros(k, dtype=np.int64)
    for j in range(k):  # O(k) scalar pass, done once per skeleton
        if parents[j] >= 0:
            depth[j] = depth[parents[j]] + 1
    return depth


def forward_kinematics(parents: np.ndarray, translations: np.ndarray, rotations: np.ndarray,
                       scales: np.ndarray, base: np.ndarray) -> np.ndarray:
    """World joint transforms from local TRS: ``G_j = G_parent(j) @ T_j R_j S_j``.

    Parameters
    ----------
    parents : (k,) int
      Parent index, -1 for roots; topologically ordered (parent before child).
    translations : (p, k, 3) or (k, 3) float
      Local translations.
    rotations : (p, k, 4) or (k, 4) float
      Local rotations, unit quaternions w first.
    scales : (p, k, 3) or (k, 3) float
      Local scales.
    base : (k, 4, 4) or (p, k, 4, 4) float
      Transform a root's local TRS is composed onto (``G_root = base[root] @ T R S``); rows of
      non-roots are ignored.

    Returns
    -------
    (p, k, 4, 4) float64 world transforms; ``p`` is 1 when nothing is batched.

    The hierarchy is walked one depth level at a time (all joints of a level in one batched
    matmul), so the Python loop runs ``depth`` times, not ``k`` times.
    """
    parents = np.asarray(parents, dtype=np.int64)
    k = len(parents)
    t = np.asarray(translations, dtype=np.float64)
    q = np.asarray(rotations, dtype=np.float64)
    s = np.asarray(scales, dtype=np.float64)
    b = np.asarray(base, dtype=np.float64)
    for name, a, tail in (("translations", t, (k, 3)), ("rotations", q, (k, 4)), ("scales", s, (k, 3)),
                          ("base", b, (k, 4, 4))):
        if a.shape[-len(tail):] != tail or a.ndim not in (len(tail), len(tail) + 1):
            raise ValueError(f"{name} must have shape {tail} or (p, *{tail}) for k={k} joints, got {a.shape}")
    p = max(a.shape[0] if a.ndim == nd + 1 else 1 for a, nd in ((t, 2), (q, 2), (s, 2), (b, 3)))
    local = np.broadcast_to(trs_to_matrix(t, q, s), (p, k, 4, 4))  # (p, k, 4, 4)
    return _fk_locals(parents, local, np.broadcast_to(b, (p, k, 4, 4)))


def _root_shift(rt: np.ndarray, parents: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Per-pose base with the world offset ``rt`` (p, 3) applied to the roots -> (p, k, 4, 4)."""
    p = len(rt)
    out = np.broadcast_to(base, (p,) + base.shape).copy()  # (p, k, 4, 4)
    shift = out[:, :, :3, 3]  # (p, k, 3) view
    shift[:, parents < 0] += rt[:, None, :]
    return out


def character_pose_globals(character, pose, rest: str = "bind") -> np.ndarray:
    """World joint transforms of ``character`` in ``pose`` -> (p, k, 4, 4) float64.

    Parameters
    ----------
    character : datagen.assets.character.Character
    pose : datagen.assets.motion.Pose
      ``rotations (p, k, 4)`` w first, ``root_translation (p, 3)``.
    rest : "bind" or "scene"
      ``"bind"``: the rotations are deltas on top of the **bind-pose** locals
      ``L_j = inv(bind_global[parent]) @ bind_global[j]`` (roots ``inv(base[j]) @ bind_global[j]``),
      composed as ``T R q S K`` (``K`` is the shear residual of ``L`` that a TRS cannot hold;
      identity for ordinary rigs), and ``root_translation`` is added to the roots' **world**
      translation. Identity deltas give ``bind_global`` back. ``pose.local`` (p, k, 4, 4), when
      set, replaces the bind-pose ``L`` (a character's own clip; identity deltas give the
      clip's joint transforms).
      ``"scene"``: the rotations are deltas on top of the scene-graph rest TRS
      (``node.rotation := node.rotation * q``, the pose-file convention of ../shared/oracle),
      and ``root_translation`` is added to each root joint's local translation (the root's
      parent space).
    """
    parents = np.asarray(character.parents, dtype=np.int64)
    k = len(parents)
    q = np.asarray(pose.rotations, dtype=np.float64)
    rt = np.asarray(pose.root_translation, dtype=np.float64)
    if q.ndim == 2:
        q = q[None]
    if rt.ndim == 1:
        rt = rt[None]
    if q.shape[1:] != (k, 4):
        raise ValueError(f"pose.rotations must be (p, {k}, 4) for {character.name!r}, got {q.shape}")
    if rt.shape != (q.shape[0], 3):
        raise ValueError(f"pose.root_translation must be ({q.shape[0]}, 3), got {rt.shape}")
    base = np.asarray(character.base, dtype=np.float64)
    own = getattr(pose, "local", None)
    if own is not None and (rest != "bind" or np.shape(own) != (q.shape[0], k, 4, 4)):
        raise ValueError(f"pose.local must be ({q.shape[0]}, {k}, 4, 4) with rest='bind', got "
                         f"{np.shape(own)} with rest={rest!r}")
    if rest == "bind":
        local = bind_local_matrices(character) if own is None else np.asarray(own, dtype=np.float64)  # ([p,] k, 4, 4)
        with np.errstate(divide="ignore", invalid="ignore"):  # matrix_to_quat's unused branches
            t, r, s = matrix_to_trs(local)
        trs = trs_to_matrix(t, r, s)
        shear = np.linalg.solve(trs, local)  # (k, 4, 4), identity unless L has shear
        r_pose = quat_mul(r, q)  # (p, k, 4)
        local_pose = trs_to_matrix(t, r_pose, s) @ shear  # (p, k, 4, 4)
        return _fk_locals(parents, local_pose, _root_shift(rt, parents, base))
    if rest == "scene":
        t = np.broadcast_to(np.asarray(character.rest_translation, dtype=np.float64), (len(q), k, 3)).copy()
        t[:, parents < 0] += rt[:, None, :]
        rest_r = np.asarray(character.rest_rotation, dtype=np.float64)
        scale = np.asarray(character.rest_scale, dtype=np.float64)
        r_pose = quat_mul(rest_r[None], q)  # (p, k, 4)
        local = trs_to_matrix(t, r_pose, scale)  # (p, k, 4, 4)
        # Non-joint nodes between a joint and its parent joint (bitmoji has some): their rest
        # transform C_j = inv(G_rest[parent]) @ base[j] sits between the two (identity otherwise).
        inner = parents >= 0
        if inner.any():
            rest_local = trs_to_matrix(np.asarray(character.rest_translation, dtype=np.float64), rest_r, scale)
            g_rest = _fk_locals(parents, rest_local[None], base[None])[0]  # (k, 4, 4) scene rest
            between = np.linalg.solve(g_rest[parents[inner]], base[inner])  # (m, 4, 4)
            if not np.allclose(between, np.eye(4), atol=1e-12):
                local[:, inner] = between[None] @ local[:, inner]
        return _fk_locals(parents, local, np.broadcast_to(base, local.shape))
    raise ValueError(f"rest must be 'bind' or 'scene', got {rest!r}")


def _fk_locals(parents: np.ndarray, local: np.ndarray, base: np.ndarray) -> np.ndarray:
    """FK from full local matrices. local, base : (p, k, 4, 4) -> (p, k, 4, 4)."""
    depth = joint_depths(parents)
    out = np.empty(local.shape)
    for d in range(int(depth.max(initial=-1)) + 1):
        idx = np.nonzero(depth == d)[0]
        parent_g = base[:, idx] if d == 0 else out[:, parents[idx]]  # (p, m, 4, 4)
        out[:, idx] = parent_g @ local[:, idx]
    return out


def skin_matrices(globals_, inverse_bind):
    """Skin matrices ``G_j @ inverse_bind[j]``.

    globals_ : (p, k, 4, 4) or (k, 4, 4) float (numpy or torch)
    inverse_bind : (k, 4, 4) float
    Returns the same leading shape as ``globals_``.
    """
    xp = _ops(globals_, inverse_bind)
    g = xp.asarray(globals_)
    ib = xp.asarray(inverse_bind, like=g, dtype=g.dtype)
    if tuple(ib.shape[-3:]) != tuple(g.shape[-3:]):
        raise ValueError(f"inverse_bind {tuple(ib.shape)} does not match globals {tuple(g.shape)}")
    return g @ ib


# ------------------------------------------------------------------------------------------
# influences
# ------------------------------------------------------------------------------------------
def _check_influences(joint_idx: np.ndarray, weights: np.ndarray, n_joints: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate and normalize influences on the host.

    joint_idx : (v, n) int, weights : (v, n) float -> (joint_idx (v, n) int64, weights (v, n) float64).
    """
    j = np.asarray(joint_idx)
    w = np.asarray(weights, dtype=np.float64)
    if j.ndim == 1:
        j, w = j[:, None], w[:, None]
    if j.shape != w.shape or j.ndim != 2:
        raise ValueError(f"joint_idx {j.shape} and weights {w.shape} must both be (v, n)")
    if not np.issubdtype(j.dtype, np.integer):
        raise ValueError(f"joint_idx must be integers, got {j.dtype}")
    j = j.astype(np.int64)
    if j.size and (j.min() < 0 or j.max() >= n_joints):
        bad = int(np.nonzero((j < 0) | (j >= n_joints))[0][0])
        raise ValueError(f"joint_idx of vertex {bad} is {j[bad].tolist()}, expected values in [0, {n_joints})")
    if not np.all(np.isfinite(w)):
        bad = int(np.nonzero(~np.isfinite(w).all(axis=1))[0][0])
        raise ValueError(f"weights of vertex {bad} are not finite: {w[bad].tolist()}")
    total = w.sum(axis=1)  # (v,)
    zero = np.abs(total) <= EPS_WEIGHT
    if np.any(zero):
        idx = np.nonzero(zero)[0]
        raise ValueError(f"{len(idx)} vertices have weights summing to zero (first: {idx[:5].tolist()}); "
                         "the loader must fill or drop them before skinning")
    return j, w / total[:, None]


def _pivot_joint(joint_idx: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Largest-weight joint of each vertex, ties to the smallest joint index (order-independent).

    Slots naming the same joint count with their summed weight.
    joint_idx : (v, n) int64, weights : (v, n) float64 -> (v,) int64.
    """
    same = joint_idx[:, :, None] == joint_idx[:, None, :]  # (v, n, n)
    total = np.einsum("vab,vb->va", same, weights)  # (v, n) weight of each slot's joint
    wmax = total.max(axis=1, keepdims=True)  # (v, 1)
    masked = np.where(total == wmax, joint_idx, np.iinfo(np.int64).max)  # (v, n)
    return masked.min(axis=1)


# ------------------------------------------------------------------------------------------
# LBS
# ------------------------------------------------------------------------------------------
def _sparse_blend(xp, like, cols: np.ndarray, w: np.ndarray, values: np.ndarray, n_blocks: int):
    """Sparse ``(v, c n_blocks)`` matrix with ``w_ia values_i`` at columns ``c cols_ia + 0..c-1``.

    cols : (v, n) int64 block of each slot; w : (v, n) float64; values : (v, c) float64.
    Slots naming one block are merged (weights summed), zero weights dropped; rows come out
    with sorted, unique columns (canonical CSR, what torch's sparse kernels expect).
    """
    v, n = cols.shape
    c = values.shape[1]
    order = np.argsort(cols, axis=1, kind="stable")
    cs = np.take_along_axis(cols, order, 1)  # (v, n) sorted blocks
    ws = np.take_along_axis(w, order, 1)  # (v, n)
    dup = cs[:, 1:] == cs[:, :-1]  # (v, n - 1) slot equals the one before
    if dup.any():
        ws = ws.copy()
        for a in range(n - 1, 0, -1):  # fold each run of equal blocks into its first slot
            same = dup[:, a - 1]
            ws[same, a - 1] += ws[same, a]
            ws[same, a] = 0.0
    keep = ws != 0.0  # (v, n)
    rows = np.nonzero(keep)[0]  # (m,) row of each kept slot, rows ascending, blocks sorted within
    indices = (c * cs[keep][:, None] + np.arange(c)).reshape(-1)  # (m c,)
    data = (ws[keep][:, None] * values[rows]).reshape(-1)  # (m c,)
    indptr = np.zeros(v + 1, dtype=np.int64)
    np.cumsum(np.count_nonzero(keep, axis=1) * c, out=indptr[1:])
    return xp.csr(indptr, indices.astype(np.int64), data, (v, c * n_blocks), like)


class LinearBlendSkinner:
    """LBS as one sparse product, built once per mesh and reused for every pose batch.

    ``X[i, 4 j + c] = w_ij [x_i, 1]_c`` (v, 4k) times the packed skin matrices
    ``M[4 j + c, 3 b + r] = S[b, j, r, c]`` (4k, 3p) gives every posed vertex of every pose:
    ``x'_bi = sum_j w_ij S_bj [x_i, 1]``. Normals use the per-vertex blended linear part
    ``A_bi = sum_j w_ij S_bj[:3, :3]`` (a (v, k) sparse product) and its cofactor matrix
    ``det(A) A^-T``: the exact normal map of the blended affine map, for any scale or shear.

    Parameters
    ----------
    vertices : (v, 3) float, numpy or torch
      Bind-pose vertices; the operator lives on their backend, device and float dtype.
    joint_idx : (v, n) int
    weights : (v, n) float
      Normalized here by their row sum; a zero-sum row raises ``ValueError``.
    n_joints : int
      ``k``, the number of skin matrices each call takes.
    normals : (v, 3) float, optional
      Bind-pose normals; when given, calls return ``(vertices, normals)``.

    Calls return ``(p, v, 3)`` views of a ``(v, 3p)`` product (not C-contiguous).
    The operator is constant in ``vertices`` and ``weights`` (no autograd through them);
    torch gradients flow through the skin matrices.
    """

    def __init__(self, vertices, joint_idx, weights, n_joints: int, normals=None):
        xp = _ops(vertices)
        self._xp = xp
        x = xp.asarray(vertices)
        if x.ndim != 2 or tuple(x.shape[1:]) != (3,):
            raise ValueError(f"vertices must be (v, 3), got {tuple(x.shape)}")
        self.dtype = xp.float_dtype(x)
        x = xp.asarray(x, dtype=self.dtype)
        self._like = x
        self.n_vertices = int(x.shape[0])
        self.n_joints = int(n_joints)
        j, w = _check_influences(xp.to_numpy(joint_idx), xp.to_numpy(weights), self.n_joints)
        if len(j) != self.n_vertices:
            raise ValueError(f"{len(j)} influence rows for {self.n_vertices} vertices")
        self.joint_idx, self.weights = j, w
        xh = np.concatenate([xp.to_numpy(x).astype(np.float64), np.ones((self.n_vertices, 1))], axis=1)  # (v, 4)
        self._x = _sparse_blend(xp, x, j, w, xh, self.n_joints)  # (v, 4k)
        self._n = None
        if normals is not None:
            nrm = xp.to_numpy(normals).astype(np.float64)
            if nrm.shape != (self.n_vertices, 3):
                raise ValueError(f"normals must be ({self.n_vertices}, 3), got {nrm.shape}")
            self._n = xp.asarray(nrm, like=x, dtype=self.dtype)  # (v, 3)
            self._w = _sparse_blend(xp, x, j, w, np.ones((self.n_vertices, 1)), self.n_joints)  # (v, k)

    def __call__(self, skin_mats):
        """skin_mats : (p, k, 4, 4) or (k, 4, 4) -> (p, v, 3) [or (v, 3)]; plus normals if built with them."""
        xp = self._xp
        s, single = _batched_skin_mats(xp, skin_mats, self._like, self.dtype, self.n_joints)  # (p, k, 4, 4)
        p, k = int(s.shape[0]), int(s.shape[1])
        packed = xp.contiguous(xp.permute(s[:, :, :3, :], (1, 3, 0, 2))).reshape(4 * k, 3 * p)  # (4k, 3p)
        out = xp.spmm(self._x, packed).reshape(self.n_vertices, p, 3)  # (v, p, 3)
        out = xp.permute(out, (1, 0, 2))  # (p, v, 3)
        if self._n is None:
            return out[0] if single else out
        lin = xp.contiguous(xp.permute(s[:, :, :3, :3], (1, 2, 3, 0))).reshape(k, 9 * p)  # (k, 9p)
        a = xp.permute(xp.spmm(self._w, lin).reshape(self.n_vertices, 3, 3, p), (3, 0, 1, 2))  # (p, v, 3, 3)
        nrm = _normalize(xp, _cofactor_apply(xp, a, self._n))
        return (out[0], nrm[0]) if single else (out, nrm)


def _batched_skin_mats(xp, skin_mats, like, dtype, n_joints: int):
    """skin_mats : (p, k, 4, 4) or (k, 4, 4) -> ((p, k, 4, 4) array on ``like``'s backend, whether
    a single pose was given); k must be ``n_joints``."""
    s = xp.asarray(skin_mats, like=like, dtype=dtype)
    single = s.ndim == 3
    if single:
        s = s[None]
    if s.ndim != 4 or int(s.shape[1]) != n_joints or tuple(s.shape[2:]) != (4, 4):
        raise ValueError(f"skin_mats must be (p, {n_joints}, 4, 4), got {tuple(s.shape)}")
    return s, single


def _cross(xp, a, b):
    """Cross product over the last axis, written out (a, b : (..., 3), broadcasting)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return xp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _cofactor_apply(xp, a, n):
    """``cof(A) n`` with ``cof(A) = [a1 x a2, a2 x a0, a0 x a1]`` (columns a_c of A).

    a : (..., 3, 3), n : (v, 3) or (..., v, 3) -> (..., 3)."""
    c0, c1, c2 = a[..., :, 0], a[..., :, 1], a[..., :, 2]  # (..., 3) columns
    return (_cross(xp, c1, c2) * n[..., 0:1] + _cross(xp, c2, c0) * n[..., 1:2]
            + _cross(xp, c0, c1) * n[..., 2:3])


def _normalize(xp, v):
    """v : (..., 3) -> unit vectors (zero vectors stay zero)."""
    norm = xp.sqrt(xp.sum(v * v, axis=-1, keepdims=True))
    return v / xp.where(norm > EPS_LENGTH, norm, 1.0)


def lbs(vertices, joint_idx, weights, skin_mats, normals=None):
    """Linear blend skinning ``x' = sum_j w_j S_j [x, 1]``.

    vertices : (v, 3) float; joint_idx : (v, n) int; weights : (v, n) float (normalized here);
    skin_mats : (p, k, 4, 4) or (k, 4, 4) float; normals : (v, 3) float, optional.
    Returns posed vertices (p, v, 3) [(v, 3) for unbatched skin_mats], and posed unit normals
    of the same shape when ``normals`` is given. numpy or torch, following ``vertices``.
    For repeated calls on one mesh build a ``LinearBlendSkinner`` once instead.
    """
    k = int(skin_mats.shape[-3])
    return LinearBlendSkinner(vertices, joint_idx, weights, k, normals=normals)(skin_mats)


def lbs_einsum(vertices, joint_idx, weights, skin_mats):
    """Reference LBS, smplx style: blend each vertex's matrices, then apply (the benchmark peer).

    vertices : (v, 3), joint_idx : (v, n) int, weights : (v, n), skin_mats : (p, k, 4, 4) -> (p, v, 3).
    Weights are used as given (not normalized). numpy only.
    """
    blended = np.einsum("vn,pvnij->pvij", weights, skin_mats[:, joint_idx])  # (p, v, 4, 4)
    return np.einsum("pvij,vj->pvi", blended[..., :3, :3], vertices) + blended[..., :3, 3]


# ------------------------------------------------------------------------------------------
# DQS
# ------------------------------------------------------------------------------------------
def _quat_from_rotation(xp, r):
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) w first (Shepperd, branch-free)."""
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    tr = m00 + m11 + m22
    cand = [1.0 + tr, 1.0 + m00 - m11 - m22, 1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22]
    qs = []
    for i, c in enumerate(cand):  # 4 candidate formulas; each is exact where its c is largest
        s = xp.sqrt(xp.where(c > 0.1, c, 1.0)) * 2.0  # 4 * (the largest component)
        if i == 0:
            q = [0.25 * s, (r[..., 2, 1] - r[..., 1, 2]) / s, (r[..., 0, 2] - r[..., 2, 0]) / s, (r[..., 1, 0] - r[..., 0, 1]) / s]
        elif i == 1:
            q = [(r[..., 2, 1] - r[..., 1, 2]) / s, 0.25 * s, (r[..., 0, 1] + r[..., 1, 0]) / s, (r[..., 0, 2] + r[..., 2, 0]) / s]
        elif i == 2:
            q = [(r[..., 0, 2] - r[..., 2, 0]) / s, (r[..., 0, 1] + r[..., 1, 0]) / s, 0.25 * s, (r[..., 1, 2] + r[..., 2, 1]) / s]
        else:
            q = [(r[..., 1, 0] - r[..., 0, 1]) / s, (r[..., 0, 2] + r[..., 2, 0]) / s, (r[..., 1, 2] + r[..., 2, 1]) / s, 0.25 * s]
        qs.append(xp.stack(q, axis=-1))  # (..., 4)
    # pick the candidate with the largest c (>= 1 always exists, so the 0.1 guard never bites)
    best = qs[0]
    bestc = cand[0]
    for c, q in zip(cand[1:], qs[1:]):
        take = c > bestc
        best = xp.where(take[..., None], q, best)
        bestc = xp.where(take, c, bestc)
    return best


def _qmul(xp, a, b):
    """Hamilton product of (..., 4) w-first quaternions."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def split_rigid_scale(xp, s):
    """Polar split of skin matrices ``S = [R | t] @ [P | 0]`` (R rotation, P symmetric).

    s : (..., 4, 4) -> R (..., 3, 3), t (..., 3), P (..., 3, 3).
    ``A = U H`` (U orthogonal, H symmetric positive definite) by the scaled Newton iteration
    ``X <- (z X + X^-T / z) / 2``, ``z = |det X|^(-1/3)`` (converges quadratically; unlike an
    SVD it stays differentiable at the repeated singular values of rigid joints). A mirroring
    joint (``det A < 0``) gets ``R = -U``, ``P = -H``.
    """
    a = s[..., :3, :3]
    x = a
    for _ in range(_POLAR_MAX_ITER):
        z = xp.abs_pow(xp.det(x), -1.0 / 3.0)[..., None, None]  # (..., 1, 1)
        nxt = 0.5 * (z * x + xp.transpose(xp.inv(x)) / z)
        done = xp.abs_max(nxt - x) <= _POLAR_TOL
        x = nxt
        if done:
            break
    sign = xp.where(xp.det(x) < 0, -1.0, 1.0)[..., None, None]  # (..., 1, 1)
    r = sign * x
    p = xp.transpose(r) @ a  # R^T A = P
    p = 0.5 * (p + xp.transpose(p))  # symmetric up to rounding
    return r, s[..., :3, 3], p


class DualQuaternionSkinner:
    """Dual-quaternion skinning (Kavan et al. 2008, dual-quaternion linear blending), cached per mesh.

    Per joint, the skin matrix is split by polar decomposition into ``[R | t] @ [P | 0]``
    (``split_rigid_scale``): a rigid part as a unit dual quaternion ``q = q0 + eps q_e``
    (``q_e = 0.5 (0, t) q0``) and a symmetric scale/shear ``P``. Per vertex, two phases:

    1. scale/shear (only when some joint has ``|P - I| > DQS_RIGID_TOL``): blend ``P``
       linearly, ``x_s = (sum_j w_j P_j) x`` (Kavan 2008, sec. 4.1, non-rigid joints; an
       LBS of the ``[P | 0]`` maps);
    2. rigid: hemisphere alignment -- each ``q_j`` is negated when ``<q0_j, q0_pivot> < 0``,
       the pivot being the vertex's largest-weight joint (ties: smallest joint index; slots
       naming one joint count summed), so the result does not depend on slot order -- then
       ``b = sum_j w_j q_j``, normalized by the dual norm ``|b0|``, applied as
       ``x' = R(c0) x_s + 2 (w0 d_e - w_e d0 + d0 x d_e)`` (``c = b / |b0|``).

    Normals: ``n' = R(c0) cof(sum_j w_j P_j) n``, normalized.

    Speed: the sign of ``q_j`` depends only on the (pivot, joint) pair, so phase 2 is one
    sparse product ``X[i, u] = w_ij`` over the pairs ``u = (pivot_i, j)`` that occur, times
    the per-pose aligned dual quaternions ``(U, 8p)``, followed by per-vertex arithmetic.

    This is the textbook rule; Blender's "Preserve Volume" differs on 3+ bones spread over
    more than ~120 degrees (it aligns against the running sum in slot order) and on scaled
    bones (it folds scale into a per-vertex translation); see ../shared/oracle/README.md.

    Parameters are those of ``LinearBlendSkinner``; calls take skin_mats (p, k, 4, 4) or
    (k, 4, 4) and return (p, v, 3) [(v, 3)], plus normals when built with them.
    """

    def __init__(self, vertices, joint_idx, weights, n_joints: int, normals=None):
        self._lbs = LinearBlendSkinner(vertices, joint_idx, weights, n_joints, normals=normals)  # phase 1
        xp, j, w = self._lbs._xp, self._lbs.joint_idx, self._lbs.weights
        self._xp, self.n_joints, self.n_vertices = xp, int(n_joints), self._lbs.n_vertices
        piv = _pivot_joint(j, w)  # (v,)
        pairs, col = np.unique(piv[:, None] * self.n_joints + j, return_inverse=True)  # (U,), (v n,)
        col = col.reshape(j.shape)  # (v, n) pair index of each slot
        self._pair_joint = xp.asarray(pairs % self.n_joints, like=self._lbs._like)  # (U,)
        self._pair_pivot = xp.asarray(pairs // self.n_joints, like=self._lbs._like)  # (U,)
        self._blend = _sparse_blend(xp, self._lbs._like, col, w, np.ones((self.n_vertices, 1)), len(pairs))  # (v, U)
        self._x = self._lbs._like  # (v, 3)
        self._n = self._lbs._n

    def __call__(self, skin_mats):
        xp = self._xp
        s, single = _batched_skin_mats(xp, skin_mats, self._x, self._lbs.dtype, self.n_joints)  # (p, k, 4, 4)
        p, k = int(s.shape[0]), int(s.shape[1])
        r, t, pm = split_rigid_scale(xp, s)  # (p, k, 3, 3), (p, k, 3), (p, k, 3, 3)
        q0 = _quat_from_rotation(xp, r)  # (p, k, 4)
        qt = xp.stack([t[..., 0] * 0.0, t[..., 0], t[..., 1], t[..., 2]], axis=-1)  # (p, k, 4) pure quaternion t
        q8 = xp.stack([q0, 0.5 * _qmul(xp, qt, q0)], axis=2)  # (p, k, 2, 4): real, dual

        # phase 1: linear blend of the scale/shear parts (skipped for rigid rigs)
        eye = xp.asarray(np.eye(3), like=self._x, dtype=self._lbs.dtype)
        nrm = None
        if xp.abs_max(pm - eye) > DQS_RIGID_TOL:
            zero = xp.asarray(np.zeros((p, k, 3, 1)), like=self._x, dtype=self._lbs.dtype)
            last = xp.asarray(np.broadcast_to([0.0, 0.0, 0.0, 1.0], (p, k, 1, 4)).copy(), like=self._x, dtype=self._lbs.dtype)
            ps = xp.concat([xp.concat([pm, zero], axis=-1), last], axis=-2)  # (p, k, 4, 4) = [P | 0]
            res = self._lbs(ps)
            xs, nrm = res if self._n is not None else (res, None)  # (p, v, 3)
            xs = xp.permute(xs, (1, 0, 2))  # (v, p, 3)
            nrm = None if nrm is None else xp.permute(nrm, (1, 0, 2))  # (v, p, 3)
        else:
            xs = self._x[:, None, :]  # (v, 1, 3)
            nrm = None if self._n is None else self._n[:, None, :]

        # phase 2: aligned dual quaternions per (pivot, joint) pair, blended by one sparse product
        qj = q8[:, self._pair_joint]  # (p, U, 2, 4)
        dots = xp.sum(qj[:, :, 0] * q0[:, self._pair_pivot], axis=-1)  # (p, U)
        aligned = qj * xp.where(dots < 0, -1.0, 1.0)[:, :, None, None]  # (p, U, 2, 4)
        packed = xp.contiguous(xp.permute(aligned, (1, 2, 3, 0))).reshape(-1, 8 * p)  # (U, 8p)
        b = xp.spmm(self._blend, packed).reshape(self.n_vertices, 8, p)  # (v, 8, p)
        # vertex rows per block: keeps CPU temporaries in cache; one block on a GPU
        step = self.n_vertices if xp.is_gpu(self._x) else max(1, _DQS_BLOCK // p)
        outs, norms = [], []
        for lo in range(0, self.n_vertices, step):
            bb = b[lo:lo + step]  # (m, 8, p)
            inv = 1.0 / xp.sqrt(bb[:, 0] ** 2 + bb[:, 1] ** 2 + bb[:, 2] ** 2 + bb[:, 3] ** 2)  # (m, p) dual norm
            c0 = tuple(bb[:, c] * inv for c in range(4))  # (m, p) each: w0, x0, y0, z0
            ce = tuple(bb[:, c] * inv for c in range(4, 8))
            xb = xs[lo:lo + step]  # (m, p|1, 3)
            outs.append(_dq_apply(xp, c0, ce, (xb[..., 0], xb[..., 1], xb[..., 2])))  # (m, p, 3)
            if self._n is not None:
                nb = nrm[lo:lo + step]
                norms.append(_normalize(xp, _rot_apply(xp, c0, (nb[..., 0], nb[..., 1], nb[..., 2]))))
        out = xp.permute(xp.concat(outs, axis=0), (1, 0, 2))  # (p, v, 3)
        if self._n is None:
            return out[0] if single else out
        n_out = xp.permute(xp.concat(norms, axis=0), (1, 0, 2))  # (p, v, 3)
        return (out[0], n_out[0]) if single else (out, n_out)


def _rot_apply(xp, q, x):
    """Rotate points by unit quaternions, component form: x + w t + d x t, t = 2 d x x.

    q : 4-tuple of (...) arrays (w, x, y, z); x : 3-tuple of (...) arrays -> (..., 3)."""
    w, qx, qy, qz = q
    px, py, pz = x
    tx = 2.0 * (qy * pz - qz * py)
    ty = 2.0 * (qz * px - qx * pz)
    tz = 2.0 * (qx * py - qy * px)
    return xp.stack([px + w * tx + (qy * tz - qz * ty), py + w * ty + (qz * tx - qx * tz),
                     pz + w * tz + (qx * ty - qy * tx)], axis=-1)


def _dq_apply(xp, c0, ce, x):
    """Apply unit dual quaternions (c0 real, ce dual; 4-tuples of (...) arrays) to points -> (..., 3).

    ``x' = R(c0) x + 2 (w0 d_e - w_e d0 + d0 x d_e)``."""
    w0, x0, y0, z0 = c0
    we, xe, ye, ze = ce
    rot = _rot_apply(xp, c0, x)  # (..., 3)
    t = xp.stack([w0 * xe - we * x0 + (y0 * ze - z0 * ye), w0 * ye - we * y0 + (z0 * xe - x0 * ze),
                  w0 * ze - we * z0 + (x0 * ye - y0 * xe)], axis=-1)  # (..., 3) half translation
    return rot + 2.0 * t


def dqs(vertices, joint_idx, weights, skin_mats, normals=None):
    """Dual-quaternion skinning; see ``DualQuaternionSkinner`` for the exact rule.

    vertices : (v, 3) float; joint_idx : (v, n) int; weights : (v, n) float (normalized here);
    skin_mats : (p, k, 4, 4) or (k, 4, 4); normals : (v, 3), optional.
    Returns (p, v, 3) [(v, 3) unbatched], plus unit normals of the same shape when given.
    numpy or torch, following ``vertices``. For repeated calls build the skinner once.
    """
    k = int(skin_mats.shape[-3])
    return DualQuaternionSkinner(vertices, joint_idx, weights, k, normals=normals)(skin_mats)


def smoothed_weights(joint_idx: np.ndarray, weights: np.ndarray, faces: np.ndarray, n_joints: int,
                     iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Skin weights averaged over mesh neighbours, as coarse as a skeleton extractor's.

    joint_idx, weights : (v, m) int / float (a character's top-m influences); faces : (f, 3) int;
    ``iterations`` times each vertex's weights become the mean of its own and its edge
    neighbours'. Returns (joint_idx (v, m) of joint_idx's dtype, weights (v, m) float32): the top
    m smoothed influences (ties: the lower joint), rows renormalized to 1.
    """
    j = np.asarray(joint_idx)
    v, m = j.shape
    rows = np.repeat(np.arange(v), m)
    dense = sp.csr_matrix((np.asarray(weights, np.float64).ravel(), (rows, j.ravel().astype(np.int64))),
                          shape=(v, n_joints)).toarray()
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    a, b = np.concatenate([f[:, 0], f[:, 1], f[:, 2]]), np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    adj = sp.csr_matrix((np.ones(2 * len(a)), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(v, v))
    adj.data[:] = 1.0  # duplicate edges count once
    adj = adj + sp.identity(v, format="csr")
    adj = sp.diags(1.0 / np.asarray(adj.sum(axis=1)).ravel()) @ adj
    for _ in range(iterations):
        dense = adj @ dense
    top = np.argsort(-dense, axis=1, kind="stable")[:, :m]
    w = np.take_along_axis(dense, top, axis=1)
    w /= np.maximum(w.sum(axis=1, keepdims=True), EPS_WEIGHT)
    return top.astype(j.dtype), w.astype(np.float32)

