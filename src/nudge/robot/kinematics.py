"""Batched forward kinematics, point Jacobians and the analytic pull-back.

Everything here is plain tensor algebra with no Python branching on tensor values,
so it runs on CPU and CUDA, in float32 and float64, inside ``torch.inference_mode()``
and under ``torch.compile``.

Notation (shapes): batch dims ``...``, actuated joints ``n_q``, moving frames ``F``
(one per revolute/prismatic/mimic joint, see :mod:`nudge.robot.description`),
spheres ``S``. Poses are ``T_base_x [..., 4, 4]`` in the robot's base frame.

FK. The joint value of frame ``f`` is ``jv_f = (q @ M.T + b)_f``. Frames are stored
canonically, with the joint axis along local z, so ``T_f = T_parent(f) @ C_f @ Rz(jv_f)``
(revolute) or ``T_parent(f) @ C_f @ Tz(jv_f)`` (prismatic), with ``C_f`` the constant
joint origin (fixed and locked joints folded in).

Point Jacobian. For a point ``p`` rigidly attached below frame ``f`` and an
ancestor frame ``k`` with world axis ``z_k = R_k a_k`` and origin ``o_k``:
``dp/djv_k = z_k x (p - o_k)`` (revolute) or ``z_k`` (prismatic), where
``z_k = T_k[:3, 2]`` and ``o_k = T_k[:3, 3]`` in canonical frames; then
``dp/dq = dp/djv @ M``.

Pull-back (no autograd). Given ``g_s = dC/dp_s [..., S, 3]``::

    dC/djv_k = sum_{s below k} g_s . (z_k x (p_s - o_k))
             = z_k . ( sum_s p_s x g_s  -  o_k x sum_s g_s )      (revolute)
    dC/djv_k = z_k . sum_s g_s                                     (prismatic)

using ``a . (b x c) = b . (c x a)``; then ``dC/dq = dC/djv @ M``. This is ``J^T g``
without ever forming ``J`` (see :meth:`Kinematics.pullback` for how the sums are formed).
"""

from __future__ import annotations

import functools

from dataclasses import dataclass

import numpy as np
import torch

from nudge._consts import ConstCache
from .description import KinematicTree
from .spheres import CollisionSphere

_CPU = torch.device("cpu")

__all__ = ["Kinematics", "SphereCentersFunction"]


def _build_consts(arrays: dict, dtype: torch.dtype, device: torch.device) -> "_Consts":
    return _Consts(**{k: torch.as_tensor(v, dtype=dtype, device=device) for k, v in arrays.items()})


def _build_index(values: np.ndarray, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(values, dtype=torch.long, device=device)


def _rot_z_to(a: np.ndarray) -> np.ndarray:
    """A rotation ``A`` with ``A @ e_z = a`` (unit ``a``)."""
    a = a / np.linalg.norm(a)
    ref = np.array([1.0, 0, 0]) if abs(a[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(ref, a)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(a, x), a], axis=1)


@dataclass(frozen=True)
class _Consts:
    """Tensors of one (dtype, device); frames are canonical (joint axis = local z)."""

    q_map_T: torch.Tensor  # [n_q, F]
    q_map: torch.Tensor  # [F, n_q]
    q_offset: torch.Tensor  # [F]
    C: torch.Tensor  # [F, 4, 4] joint origin in the parent frame
    C_KK: torch.Tensor  # [F, 4, 4] C + C @ [e_z]x^2 (so local = C_KK + sin CK - cos CKK)
    CK: torch.Tensor  # [F, 4, 4] C @ [e_z]x (revolute frames only)
    CKK: torch.Tensor  # [F, 4, 4] C @ [e_z]x^2 (revolute frames only)
    CP: torch.Tensor  # [F, 4, 4] C @ (e_z in the translation column) (prismatic only)
    rev: torch.Tensor  # [F] 1.0 for revolute frames
    W: torch.Tensor  # [F * 16, S * 3] sphere centres as one linear map of the frame poses
    p0: torch.Tensor  # [S * 3] centres of base-fixed spheres (0 for the others)
    W_grad: torch.Tensor  # [S * 3, F * 12] pull-back map g -> D^T per frame (see pullback)
    sphere_r: torch.Tensor  # [S]
    subtree: torch.Tensor  # [F, F] [f, f'] = 1.0 where frame f' lies in the subtree of f (incl. f)
    T_frame_link: torch.Tensor  # [L, 4, 4]
    eye4: torch.Tensor  # [4, 4]


class Kinematics:
    """Tensor engine for one kinematic tree and one sphere set.

    Internally every moving frame is re-oriented so that its joint axis is its local
    z axis (``A e_z = axis``; the rotation is folded into the constants), which makes
    joint axes and origins plain slices of the frame poses: ``z_f = T_f[:3, 2]``,
    ``o_f = T_f[:3, 3]``. Link poses are unaffected.

    Args:
        tree: the reduced URDF.
        spheres: collision spheres; each must ride on a link of ``tree``.

    Raises:
        ValueError: a sphere names a link the tree does not have.
    """

    def __init__(self, tree: KinematicTree, spheres: list[CollisionSphere]):
        self.tree = tree
        link_index = {n: i for i, n in enumerate(tree.link_names)}
        missing = sorted({s.link for s in spheres if s.link not in link_index})
        if missing:
            raise ValueError(
                f"spheres name link(s) {missing} that robot {tree.name!r} does not have; "
                f"its links are {tree.link_names}"
            )
        F, S = len(tree.frame_parent), len(spheres)
        self.n_frames = F
        self.frame_parent = [int(p) for p in tree.frame_parent]
        self.has_prismatic = bool(tree.frame_is_prismatic.any())
        # Canonical frames: frame f' = frame f @ A_f, with A_f e_z = axis_f.
        A = np.stack([_rot_z_to(a) for a in tree.frame_axis]) if F else np.zeros((0, 3, 3))
        A4 = np.broadcast_to(np.eye(4), (F + 1, 4, 4)).copy()  # index 0: the base
        A4[1:, :3, :3] = A
        C = np.stack([np.linalg.inv(A4[p + 1]) @ tree.T_parent_joint[f] @ A4[f + 1]
                      for f, p in enumerate(self.frame_parent)]) if F else np.zeros((0, 4, 4))
        self.T_frame_link = np.stack([np.linalg.inv(A4[f + 1]) @ T
                                      for f, T in zip(tree.link_frame, tree.T_frame_link)])
        Kz = np.zeros((4, 4))
        Kz[0, 1], Kz[1, 0] = -1.0, 1.0
        Pz = np.zeros((4, 4))
        Pz[2, 3] = 1.0
        rev = (~tree.frame_is_prismatic).astype(float)
        # Sphere centres: p_s = T_{f(s)}[:3, :] @ c~_s is linear in the stacked frame poses.
        s_frame = np.array([tree.link_frame[link_index[s.link]] for s in spheres], dtype=np.int64)
        W = np.zeros((F, 4, 4, S, 3))  # p[s, i] = sum_j T_f(s)[i, j] c~_s[j]
        W_grad = np.zeros((S, 3, F, 4, 3))  # D^T_f[j, i] = sum_{s on f} c~_s[j] g_s[i]
        p0 = np.zeros((S, 3))
        for si, s in enumerate(spheres):
            li = link_index[s.link]
            c = self.T_frame_link[li] @ np.array([*s.center, 1.0])
            f = s_frame[si]
            if f < 0:
                p0[si] = c[:3]
                continue
            for i in range(3):
                W[f, i, :, si, i] = c
                W_grad[si, i, f, :, i] = c
        self.sphere_frame = s_frame  # -1 = base-fixed
        self.n_spheres = len(s_frame)
        sub = self.ancestors(np.arange(F)).T  # [f, f']: f is an ancestor-or-self of f'

        self._np = dict(
            q_map_T=tree.q_map.T.copy(), q_map=tree.q_map, q_offset=tree.q_offset,
            C=C, C_KK=C + (C @ Kz @ Kz) * rev[:, None, None], CK=(C @ Kz) * rev[:, None, None], CKK=(C @ Kz @ Kz) * rev[:, None, None],
            CP=(C @ Pz) * (1 - rev)[:, None, None], rev=rev,
            W=W.reshape(F * 16, S * 3), p0=p0.reshape(S * 3), W_grad=W_grad.reshape(S * 3, F * 12),
            sphere_r=np.array([s.radius for s in spheres]),
            subtree=sub, T_frame_link=self.T_frame_link, eye4=np.eye(4),
        )
        self.consts = ConstCache(functools.partial(_build_consts, self._np))  # _Consts per (dtype, device)
        self._link_index = ConstCache(functools.partial(_build_index, self.tree.link_frame + 1), eager=False)
        self._link_index(torch.long, _CPU)  # built now, never inside a compiled trace

    # ------------------------------------------------------------------ constants
    def ancestors(self, frames) -> np.ndarray:
        """``[P, F]`` float mask: 1 where frame ``k`` is ``frames[p]`` or one of its ancestors
        (the joints that move anything riding on ``frames[p]``; -1, the base, has none)."""
        frames = np.atleast_1d(np.asarray(frames, dtype=np.int64))
        out = np.zeros((len(frames), self.n_frames))
        for i, f in enumerate(frames):
            while f >= 0:
                out[i, f] = 1.0
                f = self.frame_parent[f]
        return out

    # ------------------------------------------------------------------ FK
    def frame_poses(self, q: torch.Tensor) -> torch.Tensor:
        """``q [..., n_q]`` -> canonical ``T_base_frame [..., F, 4, 4]`` of the moving frames.

        ``local_f = C_f @ Rz(jv_f) = C_f + sin(jv) C_f Kz + (1 - cos(jv)) C_f Kz^2``
        (revolute) or ``C_f + jv C_f Pz`` (prismatic), then ``T_f = T_parent @ local_f``.
        The batch is flattened so every product is one plain ``bmm``.
        """
        c = self.consts(q.dtype, q.device)
        batch = q.shape[:-1]
        jv = torch.addmm(c.q_offset, q.reshape(-1, q.shape[-1]), c.q_map_T).T[..., None, None]  # [F, N, 1, 1]
        # C + sin C K + (1 - cos) C K^2, as two fused multiply-adds
        local = torch.addcmul(torch.addcmul(c.C_KK[:, None], torch.sin(jv), c.CK[:, None]),
                              torch.cos(jv), c.CKK[:, None], value=-1.0)
        if self.has_prismatic:
            local = local + jv * c.CP[:, None]
        frames: list[torch.Tensor] = []
        for f, T_f in enumerate(local.unbind(0)):  # [N, 4, 4] each, parents first
            p = self.frame_parent[f]
            frames.append(T_f if p < 0 else torch.bmm(frames[p], T_f))
        if not frames:
            return q.new_zeros(*batch, 0, 4, 4)
        return torch.stack(frames, dim=1).reshape(*batch, len(frames), 4, 4)

    def link_poses(self, q: torch.Tensor) -> torch.Tensor:
        """``q [..., n_q]`` -> ``T_base_link [..., L, 4, 4]`` in ``tree.link_names`` order."""
        c = self.consts(q.dtype, q.device)
        T = self.frame_poses(q)
        T = torch.cat([c.eye4.expand(*q.shape[:-1], 1, 4, 4), T], dim=-3)  # index 0: the base
        idx = self._link_index(torch.long, q.device)
        return T.index_select(-3, idx) @ c.T_frame_link

    # ------------------------------------------------------------------ spheres
    def sphere_centers_and_frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``q [..., n_q]`` -> ``(p_base [..., S, 3], T_base_frame [..., F, 4, 4])``.

        ``p = p0 + vec(T) @ W``: each centre is a fixed linear function of its frame's pose.
        """
        c = self.consts(q.dtype, q.device)
        T = self.frame_poses(q)
        batch = q.shape[:-1]
        p = torch.addmm(c.p0, T.reshape(-1, self.n_frames * 16), c.W)
        return p.reshape(*batch, self.n_spheres, 3), T  # explicit S: batch may be empty

    def pullback(self, T: torch.Tensor, p: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """``J^T g``: sphere-centre gradients ``g [..., S, 3]`` -> joint gradients ``[..., n_q]``.

        ``T`` comes from :meth:`sphere_centers_and_frames` at the same ``q`` (``p`` is
        accepted for symmetry and not needed). Per frame ``f``, one GEMM gives
        ``D_f = sum_{s on f} g_s c~_s^T`` (stored transposed, columns ``j``): the direct
        force is ``sum_s g_s = d_3`` and, since ``p_s = sum_j t_j c~_sj`` with ``t_j`` the
        columns of ``T_f[:3]``, the direct moment is ``sum_s p_s x g_s = sum_j t_j x d_j``.
        Subtree sums (``G_k``, ``M_k``) come from one matmul with the constant subtree
        mask, and ``dC/djv_k = z_k . (M_k - o_k x G_k)`` (revolute) or ``z_k . G_k``
        (prismatic).
        """
        c = self.consts(g.dtype, g.device)
        batch = g.shape[:-2]
        F = self.n_frames
        Tf = T.reshape(-1, F, 4, 4)
        Dt = torch.mm(g.reshape(-1, g.shape[-2] * 3), c.W_grad).view(-1, F, 4, 3)  # [N, F, j, i]
        Tt = Tf[:, :, :3, :].transpose(-1, -2)  # [N, F, j, i] columns of T_f
        mom = torch.linalg.cross(Tt, Dt).sum(-2)  # [N, F, 3]
        direct = torch.cat([Dt[:, :, 3, :], mom], dim=-1).transpose(0, 1)  # [F, N, 6]: force, moment
        n = direct.shape[1]
        tot = torch.mm(c.subtree, direct.reshape(F, n * 6)).view(F, n, 6)  # subtree sums
        G, M = tot[..., :3], tot[..., 3:]
        Tt_f = Tf.transpose(0, 1)  # [F, N, 4, 4]
        z, o = Tt_f[..., :3, 2], Tt_f[..., :3, 3]
        v = M - torch.linalg.cross(o, G)
        if self.has_prismatic:
            r = c.rev[:, None, None]
            v = v * r + G * (1.0 - r)
        djv = (z * v).sum(-1)  # [F, N]
        return torch.mm(djv.T, c.q_map).reshape(*batch, c.q_map.shape[1])  # explicit n_q: batch may be empty

    def point_jacobian(self, T: torch.Tensor, p: torch.Tensor, frame: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Jacobians ``dp/dq [..., P, 3, n_q]`` of points ``p [..., P, 3]`` riding on ``frame [P]``.

        ``frame`` holds moving-frame indices (-1 for base-fixed points); ``T [..., F, 4, 4]`` is from
        :meth:`frame_poses` at the same ``q``. Column ``k``: ``z_k x (p - o_k)`` for a
        revolute ancestor, ``z_k`` for a prismatic one, 0 otherwise.
        """
        c = self.consts(p.dtype, p.device)
        anc_t = torch.as_tensor(self.ancestors(frame), dtype=p.dtype, device=p.device)[..., None]  # [P, F, 1]
        Tf = T[..., :3, :]
        z = Tf[..., :, 2].unsqueeze(-3)  # [..., 1, F, 3]
        o = Tf[..., :, 3].unsqueeze(-3)
        col = torch.linalg.cross(z.expand(*p.shape[:-1], -1, 3), p.unsqueeze(-2) - o)
        if self.has_prismatic:
            r = c.rev[:, None]
            col = col * r + z * (1.0 - r)
        J_jv = (col * anc_t).transpose(-1, -2)  # [..., P, 3, F]
        return J_jv @ c.q_map

    def sphere_jacobians(self, q: torch.Tensor) -> torch.Tensor:
        """``q [..., n_q]`` -> sphere-centre Jacobians ``[..., S, 3, n_q]``."""
        p, T = self.sphere_centers_and_frames(q)
        return self.point_jacobian(T, p, self.sphere_frame)


class SphereCentersFunction(torch.autograd.Function):
    """Autograd path for sphere centres whose backward is the analytic pull-back.

    ``SphereCentersFunction.apply(q, kin) -> p [..., S, 3]``; ``backward`` returns
    ``kin.pullback(...)``, so autograd and the analytic path give the same numbers.
    First-order only.
    """

    @staticmethod
    def forward(ctx, q: torch.Tensor, kin: Kinematics) -> torch.Tensor:  # type: ignore[override]
        p, T = kin.sphere_centers_and_frames(q)
        ctx.save_for_backward(p, T)
        ctx.kin = kin
        return p

    @staticmethod
    def backward(ctx, grad_p: torch.Tensor):  # type: ignore[override]
        p, T = ctx.saved_tensors
        return ctx.kin.pullback(T, p, grad_p), None
