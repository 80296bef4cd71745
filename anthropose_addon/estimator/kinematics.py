"""Forward kinematics of the stick model and its analytic Jacobian.

The pose of the stick model (:mod:`.skeleton`) is a global rotation ``R0``
(body frame -> output frame), the 41 joint angles and the 22 segment
lengths.  Each segment frame is ``R_seg = R_parent @ R_joint`` and each
distal site is ``p_distal = p_proximal + L_seg * R_seg @ d_seg`` with
``d_seg`` the segment's rest direction (§3.2, the transformation tree).

Derivatives are those of a revolute chain: a DOF with world axis ``w`` and
pivot ``c`` moves every downstream site ``p`` by ``w x (p - c)`` per
radian; a log-length moves every site below the segment by the segment's
vector ``L R d``.  No finite differences are needed.
"""

from __future__ import annotations

import functools

import numpy as np

from . import skeleton as sk

__all__ = ["forward", "segment_frames", "Kinematics", "KINEMATICS", "rotation_matrix", "cross"]

N_SITES = len(sk.SITES)
N_SEG = len(sk.SEGMENTS)
N_DOF = len(sk.DOFS)


def rotation_matrix(axes, angles) -> np.ndarray:
    """Rodrigues rotations about unit ``axes`` (n, 3) by ``angles`` (n,), shape (n, 3, 3)."""
    a = np.asarray(axes, dtype=float)
    t = np.asarray(angles, dtype=float)
    K = np.zeros(a.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -a[..., 2], a[..., 1]
    K[..., 1, 0], K[..., 1, 2] = a[..., 2], -a[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -a[..., 1], a[..., 0]
    s = np.sin(t)[..., None, None]
    c = (1.0 - np.cos(t))[..., None, None]
    return np.eye(3) + s * K + c * (K @ K)


class Kinematics:
    """Precomputed structure of the stick model for fast FK and Jacobians."""

    def __init__(self):
        seg_idx = {s.id: i for i, s in enumerate(sk.SEGMENTS)}
        site_idx = {s: i for i, s in enumerate(sk.SITES)}
        self.parent = np.array([-1 if s.parent is None else seg_idx[s.parent] for s in sk.SEGMENTS])
        self.proximal = np.array([site_idx[s.proximal] for s in sk.SEGMENTS])
        self.distal = np.array([site_idx[s.distal] for s in sk.SEGMENTS])
        self.rest = np.array([sk.REST_DIRECTION[s.id] for s in sk.SEGMENTS])
        self.dof_axes = np.array([d.axis for d in sk.DOFS], dtype=float)
        # DOF index range of the joint that rotates each segment (empty when rigid).
        start = {}
        k = 0
        for j in sk.JOINTS:
            start[j.id] = (k, k + len(j.dofs))
            k += len(j.dofs)
        self.seg_dofs = [start[s.joint] if s.joint else (0, 0) for s in sk.SEGMENTS]
        self.dof_segment = np.zeros(N_DOF, dtype=int)  # the child segment a DOF rotates
        for i, s in enumerate(sk.SEGMENTS):
            a, b = self.seg_dofs[i]
            self.dof_segment[a:b] = i
        self.sp, self.lc, self.rc = site_idx["sp"], site_idx["lc"], site_idx["rc"]

        # moved[i, s]: site s moves with segment i's frame (its distal end and everything below).
        moved = np.zeros((N_SEG, N_SITES), dtype=bool)
        for i in reversed(range(N_SEG)):
            moved[i, self.distal[i]] = True
            for c in range(N_SEG):
                if self.parent[c] == i:
                    moved[i] |= moved[c]
        for i in range(N_SEG):
            if moved[i, self.sp]:
                moved[i, self.lc] = moved[i, self.rc] = True
        self.moved = moved
        # length_moved[i, s]: site s is displaced when segment i gets longer, i.e. segment i lies on
        # the chain of segment vectors that sums to s (the eyes hang from the head's proximal end).
        defining = {self.distal[i]: i for i in range(N_SEG)}
        defining[self.lc] = defining[self.rc] = defining[self.sp]
        lmoved = np.zeros((N_SEG, N_SITES), dtype=bool)
        for site in range(N_SITES):
            seg = defining.get(site)
            while seg is not None:
                lmoved[seg, site] = True
                seg = defining.get(self.proximal[seg])
        self.length_moved = lmoved
        self.dof_moved = moved[self.dof_segment]          # (41, 25)
        # Length types: which segments share a length parameter (left = right).
        self.type_of_segment = np.zeros(N_SEG, dtype=int)
        for t, (_, segs) in enumerate(sk.LENGTH_TYPES):
            for s in segs:
                self.type_of_segment[seg_idx[s]] = t
        self.n_types = len(sk.LENGTH_TYPES)
        self.type_matrix = np.zeros((self.n_types, N_SEG))
        self.type_matrix[self.type_of_segment, np.arange(N_SEG)] = 1.0
        self._vectorise()

    # ------------------------------------------------------------------
    def evaluate(self, lengths, angles, root=None, jacobian=False):
        """Sites of the posed model and, optionally, their derivatives.

        Parameters
        ----------
        lengths : ndarray, shape (22,)
            Segment lengths, :data:`skeleton.SEGMENTS` order.
        angles : ndarray, shape (41,)
            Joint angles in radians, :data:`skeleton.DOF_IDS` order.
        root : ndarray, shape (3, 3), optional
            Global rotation, body frame -> output frame (identity if omitted).
        jacobian : bool
            Also return the DOF world axes and pivots.

        Returns
        -------
        P : ndarray, shape (25, 3)
            Site positions, waist at the origin.
        R : ndarray, shape (22, 3, 3)
            Segment frame orientations.
        axes, pivots : ndarray, shape (41, 3)
            Only with ``jacobian=True``: each DOF's world axis and pivot.
        """
        L = np.asarray(lengths, dtype=float)
        R0 = np.eye(3) if root is None else np.asarray(root, dtype=float)
        Rd = rotation_matrix(self.dof_axes, angles)      # (41, 3, 3)
        P = np.zeros((N_SITES, 3))
        R = np.empty((N_SEG, 3, 3))
        axes = np.zeros((N_DOF, 3)) if jacobian else None
        for i in range(N_SEG):
            p = self.parent[i]
            Rp = R0 if p < 0 else R[p]
            a, b = self.seg_dofs[i]
            Rc = Rp
            for k in range(a, b):
                if jacobian:
                    axes[k] = Rc @ self.dof_axes[k]
                Rc = Rc @ Rd[k]
            R[i] = Rc
            P[self.distal[i]] = P[self.proximal[i]] + L[i] * (Rc @ self.rest[i])
            if i == 3:  # UT ends at sp: the clavicles start there
                P[self.lc] = P[self.rc] = P[self.sp]
        if not jacobian:
            return P, R
        pivots = P[self.proximal[self.dof_segment]]
        return P, R, axes, pivots

    def evaluate_batch(self, lengths, angles, root, jacobian=True):
        """Batched :meth:`evaluate` with Jacobian data.

        Vectorised over the tree rather than walking it: every DOF is a rotation about a signed
        coordinate axis (:func:`axis_rotations`), each joint's rotation is the product of at most three
        of them (two batched products over all joints), segment frames are composed one tree level at a
        time (six levels), and the sites are one product of the segment vectors with the 0/1 matrix of
        the chains that reach them.  About 20 array operations instead of ~150 small ones.

        Parameters
        ----------
        lengths : ndarray, shape (B, 22)
        angles : ndarray, shape (B, 41)
        root : ndarray, shape (B, 3, 3)

        Returns
        -------
        P : (B, 25, 3); R : (B, 22, 3, 3); axes, pivots : (B, 41, 3) (only with ``jacobian``)
        """
        L = np.asarray(lengths, dtype=float)
        B = L.shape[0]
        # (B, 42, 3, 3): slot 41 is the identity (a zero angle), for joints of fewer than three DOFs
        t = np.concatenate([self._dof_sign * np.asarray(angles, float), np.zeros((B, 1))], axis=1)
        Rd = axis_rotations(self._dof_axis_pad, t)
        T = self._joint_table                                                       # (J, 3) DOF per position
        pre1 = Rd[:, T[:, 0]]
        pre2 = pre1 @ Rd[:, T[:, 1]]
        Rj = np.concatenate([pre2 @ Rd[:, T[:, 2]], np.broadcast_to(np.eye(3), (B, 1, 3, 3))], axis=1)
        R = np.empty((B, N_SEG, 3, 3))
        for segs, parents in self._levels:
            Rp = root[:, None] if parents is None else R[:, parents]
            R[:, segs] = Rp @ Rj[:, self._seg_joint[segs]]
        V = self.segment_vectors(L, R)                                              # (B, 22, 3)
        P = np.matmul(self._site_chain, V)
        if not jacobian:
            return P, R
        # DOF k (position m of its joint) turns about  R_parent_frame @ pre_m @ axis_k
        # (the rotations before DOF k leave their own axes alone, so the joint's first DOF needs none)
        local = np.empty((B, N_DOF, 3))
        local[:, self._pos0] = self.dof_axes[self._pos0]
        local[:, self._pos1] = np.matmul(pre1[:, self._dof_joint[self._pos1]], self._axis_col[self._pos1])[..., 0]
        local[:, self._pos2] = np.matmul(pre2[:, self._dof_joint[self._pos2]], self._axis_col[self._pos2])[..., 0]
        Rpar = np.concatenate([root[:, None], R], axis=1)[:, self._dof_parent_frame]
        axes = np.matmul(Rpar, local[..., None])[..., 0]
        pivots = P[:, self.proximal[self.dof_segment]]
        return P, R, axes, pivots

    def _vectorise(self):
        """Index tables for :meth:`evaluate_batch`."""
        ax = np.abs(self.dof_axes)
        self._dof_axis = ax.argmax(axis=1)
        self._dof_sign = self.dof_axes[np.arange(N_DOF), self._dof_axis]
        self._dof_axis_pad = np.append(self._dof_axis, 0)
        joints = [(a, b) for a, b in dict.fromkeys(s for s in self.seg_dofs if s[1] > s[0])]
        self._joint_table = np.full((len(joints), 3), N_DOF)                      # N_DOF: the identity slot
        self._dof_joint = np.zeros(N_DOF, dtype=int)
        self._dof_pos = np.zeros(N_DOF, dtype=int)
        for j, (a, b) in enumerate(joints):
            self._joint_table[j, :b - a] = np.arange(a, b)
            self._dof_joint[a:b] = j
            self._dof_pos[a:b] = np.arange(b - a)
        jid = {ab: j for j, ab in enumerate(joints)}
        self._seg_joint = np.array([jid.get(ab, len(joints)) for ab in self.seg_dofs])   # len(joints): identity
        depth = np.zeros(N_SEG, dtype=int)
        for i in range(N_SEG):
            depth[i] = 0 if self.parent[i] < 0 else depth[self.parent[i]] + 1
        self._levels = []
        for d in range(depth.max() + 1):
            segs = np.flatnonzero(depth == d)
            self._levels.append((segs, None if d == 0 else self.parent[segs]))
        self._site_chain = self.length_moved.T.astype(float)                        # (25, 22)
        self._dof_parent_frame = self.parent[self.dof_segment] + 1        # 0: the root frame
        self._pos0, self._pos1, self._pos2 = (np.flatnonzero(self._dof_pos == m) for m in range(3))
        self._rest_col = self.rest[:, :, None]
        self._axis_col = self.dof_axes[:, :, None]
        self._type_site_seg = self.type_matrix[:, None, :] * self.length_moved.T[None, :, :]   # (13, 25, 22)

    def angle_jacobian(self, P, axes, pivots, dofs=None, sites=None):
        """dP/dθ: ``w_k x (p - c_k)`` for downstream sites, zero elsewhere.

        Parameters
        ----------
        P : ndarray, shape (B, 25, 3)
        axes, pivots : ndarray, shape (B, 41, 3)
        dofs, sites : ndarray of int, optional
            Only these DOFs (default all 41) and sites (default all 25).

        Returns
        -------
        ndarray, shape (B, len(dofs), len(sites), 3)
        """
        k = np.arange(N_DOF) if dofs is None else np.asarray(dofs)
        S = np.arange(N_SITES) if sites is None else np.asarray(sites)
        J = cross(axes[:, k, None, :], P[:, None, S] - pivots[:, k, None, :])
        J *= self.dof_moved[np.ix_(k, S)][None, :, :, None]
        return J

    def segment_vectors(self, lengths, R):
        """Each segment's vector ``L R d`` (B, 22, 3), from its frame ``R`` (B, 22, 3, 3)."""
        return np.asarray(lengths)[:, :, None] * np.matmul(R, self._rest_col)[..., 0]

    def length_table(self, types=None, sites=None):
        """The 0/1 table (22, len(sites) len(types)) of which segment vectors move a site when a length type
        grows (column ``s len(types) + t``): :meth:`log_length_columns` is one product with it."""
        t = np.arange(self.n_types) if types is None else np.asarray(types)
        S = np.arange(N_SITES) if sites is None else np.asarray(sites)
        tss = self._type_site_seg[np.ix_(t, S)]                                  # (types, sites, 22)
        return tss.transpose(2, 1, 0).reshape(tss.shape[2], -1)

    def log_length_columns(self, V, table, n_sites):
        """dP/d(log L_type) site-major, shape (B, n_sites, 3, types), from segment vectors ``V``
        (:meth:`segment_vectors`) and a :meth:`length_table` of ``n_sites`` sites."""
        G = np.matmul(np.swapaxes(V, 1, 2), table)                               # (B, 3, sites types)
        return G.reshape(V.shape[0], 3, n_sites, -1).transpose(0, 2, 1, 3)

    def log_length_jacobian(self, lengths, R, types=None, sites=None):
        """dP/d(log L_type), left and right sharing a type.

        Parameters
        ----------
        lengths : ndarray, shape (B, 22)
        R : ndarray, shape (B, 22, 3, 3)
        types, sites : ndarray of int, optional
            Only these length types (default all 13) and sites (default all 25).

        Returns
        -------
        ndarray, shape (B, len(types), len(sites), 3)
        """
        S = np.arange(N_SITES) if sites is None else np.asarray(sites)
        G = self.log_length_columns(self.segment_vectors(lengths, R), self.length_table(types, S), S.size)
        return G.transpose(0, 3, 1, 2)


def axis_rotations(axis, angles) -> np.ndarray:
    """Rotations about coordinate axes: ``axis`` (k,) of 0/1/2 (x/y/z), ``angles`` (..., k) -> (..., k, 3, 3).

    The closed form of :func:`rotation_matrix` for the axes every DOF of the skeleton uses:
    ``R = E + cos(t) C + sin(t) S`` with constant 0/1 tables per axis.
    """
    t = np.asarray(angles, dtype=float)
    E, C, S = _axis_tables(tuple(np.asarray(axis).tolist()))
    return (E + np.cos(t)[..., None] * C + np.sin(t)[..., None] * S).reshape(t.shape + (3, 3))


@functools.lru_cache(maxsize=16)
def _axis_tables(axis: tuple):
    """The (k, 9) tables of :func:`axis_rotations`: the fixed axis' 1, the cosines' and the signed sines' places."""
    ax = np.array(axis, dtype=int)
    i, j, l = ax, (ax + 1) % 3, (ax + 2) % 3
    n = np.arange(ax.size)
    E, C, S = (np.zeros((ax.size, 9)) for _ in range(3))
    E[n, 3 * i + i] = 1.0
    C[n, 3 * j + j] = C[n, 3 * l + l] = 1.0
    S[n, 3 * j + l], S[n, 3 * l + j] = -1.0, 1.0
    return E, C, S


def cross(a, b):
    """Cross product of broadcast 3-vectors (np.cross is generic and several times slower here)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


KINEMATICS = Kinematics()


def forward(lengths, angles, root=None) -> np.ndarray:
    """Site positions of the posed stick model, shape (25, 3), wt at the origin.

    Parameters
    ----------
    lengths : array_like, shape (22,)
        Segment lengths in :data:`skeleton.SEGMENTS` order (any unit).
    angles : array_like, shape (41,)
        Joint angles in radians, :data:`skeleton.DOF_IDS` order.
    root : array_like, shape (3, 3), optional
        Global rotation taking body-frame vectors to the output frame.
    """
    return KINEMATICS.evaluate(lengths, angles, root)[0]


def segment_frames(lengths, angles, root=None) -> np.ndarray:
    """Orientation of every segment frame, shape (22, 3, 3)."""
    return KINEMATICS.evaluate(lengths, angles, root)[1]
