"""Batched 3x3 polar decomposition ``M = R S`` (R in SO(3)) and its differential, in component layout.

All functions work on tensors of shape (3,3,*batch): ``M[i, j]`` is a contiguous array over the batch, so every
operation is one vectorized elementwise kernel (no tiny batched matmuls).

Rotation: scaled Newton iteration ``Y <- (g Y + Y^-T / g) / 2``, ``g = |det Y|^(-1/3)`` (Higham 1986), with the
inverse transpose from cofactors; it converges quadratically to the orthogonal polar factor. Warm-started from
a previous rotation ``R0`` it iterates on ``R0^T M`` (close to symmetric positive definite) and needs 1-3 steps.
Matrices with ``det M <= 0`` (inverted elements) take the SVD route with the reflection moved onto the smallest
singular value, which gives the closest rotation, as shape targeting needs (method.md section 2).

Differential: with ``S = R^T M`` symmetric, ``dR = R [w]_x`` where ``w = (tr(S) I - S)^-1 vee(X - X^T)``,
``X = R^T dM`` and ``vee(Z) = (Z_21, Z_02, Z_10)``.
"""

from __future__ import annotations

import torch


def matmul(A: torch.Tensor, B: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """(3,3,*b) x (3,3,*b) -> (3,3,*b) matrix product per batch item.

    Written as 27 fused multiply-adds on contiguous component arrays: each operand row fits in cache, which
    is several times faster here than a broadcast product or a batched matmul of tiny matrices.
    """
    shape = A.shape if A.shape == B.shape else torch.broadcast_shapes(A.shape, B.shape)
    out = torch.empty(shape, dtype=A.dtype, device=A.device) if out is None else out
    for i in range(3):
        for j in range(3):
            o = out[i, j]
            torch.mul(A[i, 0], B[0, j], out=o)
            o.addcmul_(A[i, 1], B[1, j])
            o.addcmul_(A[i, 2], B[2, j])
    return out


def transpose(A: torch.Tensor) -> torch.Tensor:
    return A.transpose(0, 1)


def _cofactor_components(Y: torch.Tensor):
    a, b, c, d, e, f, g, h, i = (Y[r, k] for r in range(3) for k in range(3))
    return (e * i - f * h, f * g - d * i, d * h - e * g,
            c * h - b * i, a * i - c * g, b * g - a * h,
            b * f - c * e, c * d - a * f, a * e - b * d)  # fmt: skip


def cofactor(Y: torch.Tensor) -> torch.Tensor:
    """Cofactor matrix (so that ``Y^-T = cof(Y) / det(Y)``) of (3,3,*b)."""
    return torch.stack(_cofactor_components(Y)).reshape(Y.shape)


def det(Y: torch.Tensor) -> torch.Tensor:
    C = cofactor(Y)
    return (Y[0] * C[0]).sum(0)


def vee(Z: torch.Tensor) -> torch.Tensor:
    """Axial vector of the skew part, scaled by 2: vee(Z - Z^T) for the (3,3,*b) input Z. -> (3,*b)."""
    return torch.stack([Z[2, 1] - Z[1, 2], Z[0, 2] - Z[2, 0], Z[1, 0] - Z[0, 1]])


def hat(w: torch.Tensor) -> torch.Tensor:
    """(3,*b) -> skew matrices (3,3,*b) with hat(w) v = w x v."""
    z = torch.zeros_like(w[0])
    return torch.stack([z, -w[2], w[1], w[2], z, -w[0], -w[1], w[0], z]).reshape(3, 3, *w.shape[1:])


def sym_eigenvalues(C: torch.Tensor) -> torch.Tensor:
    """Eigenvalues (3,*b), ascending, of the symmetric (3,3,*b) C in closed form: the trigonometric solution of
    the characteristic cubic of ``C - tr(C)/3 I`` (Smith 1961). Their error is about eps times the spread of the
    eigenvalues where they are apart, and up to sqrt(eps) times it for two that nearly coincide (the cubic's roots
    are ill-conditioned there, the eigenvalues are not); their sum is exact and their products err to second order
    in that, so symmetric functions of all three, like right_stretch's invariants, stay accurate."""
    q = (C[0, 0] + C[1, 1] + C[2, 2]) / 3
    b0, b1, b2 = C[0, 0] - q, C[1, 1] - q, C[2, 2] - q
    c01, c02, c12 = C[0, 1], C[0, 2], C[1, 2]
    p = ((b0 * b0 + b1 * b1 + b2 * b2 + 2 * (c01 * c01 + c02 * c02 + c12 * c12)) / 6).sqrt()
    det_b = b0 * (b1 * b2 - c12 * c12) - c01 * (c01 * b2 - c12 * c02) + c02 * (c01 * c12 - b1 * c02)
    r = torch.where(p > 0, det_b / (2 * p.clamp_min(torch.finfo(C.dtype).tiny) ** 3), 0.0).clamp(-1.0, 1.0)
    phi = torch.acos(r) / 3
    hi = q + 2 * p * torch.cos(phi)
    lo = q + 2 * p * torch.cos(phi + 2 * torch.pi / 3)
    return torch.stack([lo, 3 * q - hi - lo, hi])


#: the independent entries (xx, yy, zz, yz, xz, xy) of a symmetric 3x3, in layer.sym_from6's order
SYM6 = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))
#: the 9 entries (row-major) of a symmetric 3x3 as indices into SYM6
SYM6_FULL = (0, 5, 4, 5, 1, 3, 4, 3, 2)


def sym6_product(X: list, Y: list) -> list:
    """``X Y`` as its 6 components (SYM6) for symmetric X, Y given as 6 components each, that commute (so that
    their product is symmetric): elementwise arithmetic on the components' arrays."""
    e = SYM6_FULL
    return [X[e[3 * a]] * Y[e[b]] + X[e[3 * a + 1]] * Y[e[3 + b]] + X[e[3 * a + 2]] * Y[e[6 + b]] for a, b in SYM6]


def sym6_matrix(X: list) -> torch.Tensor:
    """6 components (SYM6) of shape b -> the symmetric matrices (3,3,*b)."""
    return torch.stack([X[i] for i in SYM6_FULL]).reshape(3, 3, *X[0].shape)


def right_stretch(F: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``U = (F^T F)^(1/2)`` and the singular values s (3,*b), ascending, of (3,3,*b) F, in closed form: s from
    the eigenvalues of ``C = F^T F``, then ``U = (-C^2 + (i1^2 - i2) C + i1 i3 I) / (i1 i2 - i3)`` with the
    invariants i of U (Hoger and Carlson 1984), well conditioned while no two singular values are near 0. U is
    accurate to about eps; each s to about sqrt(eps) times their spread where two nearly coincide
    (sym_eigenvalues)."""
    c = [F[0, a] * F[0, b] + F[1, a] * F[1, b] + F[2, a] * F[2, b] for a, b in SYM6]  # C's 6 components
    s = sym_eigenvalues(sym6_matrix(c)).clamp_min(0).sqrt()
    i1 = s[0] + s[1] + s[2]
    i2 = s[0] * s[1] + s[0] * s[2] + s[1] * s[2]
    i3 = s[0] * s[1] * s[2]
    lin, diag, den = i1 * i1 - i2, i1 * i3, i1 * i2 - i3
    u = [(lin * ci - c2 + (diag if k < 3 else 0)) / den for k, (ci, c2) in enumerate(zip(c, sym6_product(c, c)))]
    return sym6_matrix(u), s


def _svd_rotation(M: torch.Tensor) -> torch.Tensor:
    """Closest rotation by SVD for (3,3,n) M (any determinant)."""
    Mb = M.permute(2, 0, 1)
    U, _, Vh = torch.linalg.svd(Mb)
    d = torch.linalg.det(U @ Vh)
    U = U.clone()
    U[:, :, 2] *= d[:, None]
    return (U @ Vh).permute(1, 2, 0)


#: Newton iterations of :func:`polar_rotation` at most (its default; the simulator's compiled local step takes the
#: same cap)
MAX_ITER = 30


def polar_rotation(
    M: torch.Tensor, R0: torch.Tensor | None = None, tol: float = 1e-13, max_iter: int = MAX_ITER
) -> tuple[torch.Tensor, int]:
    """Rotation factor R in SO(3) of ``M = R S`` for (3,3,*batch) M, optionally warm-started from R0.

    Cold: scaled Newton on M. Warm: Newton on the rotation itself, ``R <- R cay(w)`` with
    ``w = (tr(S) I - S)^-1 vee(Y - Y^T)``, ``Y = R^T M``, ``S = sym(Y)``: its convergence depends only on how far
    R0 is from the answer (not on the stretch), so late PD iterations need one or two steps. An item leaves the
    iteration once its step is below ``sqrt(tol)`` (its error after it is about the step squared), so the further
    steps cost only the items that need them. Items where the warm iteration is not safe (``tr(S) I - S`` not
    positive definite, or a large step) take the cold path.
    Returns (R, iterations used). ``tol`` bounds the error of R (max abs entry).
    """
    if R0 is None:
        return _newton_polar(M, None, tol, max_iter)
    shape = M.shape
    M = M.reshape(3, 3, -1)
    R = R0.reshape(3, 3, -1).clone()
    step_tol = tol**0.5
    unsafe = torch.zeros(M.shape[2], dtype=torch.bool, device=M.device)
    active = None  # the items still iterating (None: all): an item whose step was below step_tol is done
    it = 0
    for it in range(1, max_iter + 1):
        Ra, Ma = (R, M) if active is None else (R[:, :, active], M[:, :, active])
        w, definite = _rotation_step(matmul(transpose(Ra), Ma))
        wmax = w.abs().amax(0)
        bad = ~definite | ~(wmax < 0.5)
        Ra = matmul(Ra, cayley(torch.where(bad, 0.0, w)))
        if active is None:
            R, unsafe = Ra, bad
        else:
            R[:, :, active], unsafe[active] = Ra, bad
        more = (~bad & (wmax > step_tol)).nonzero().squeeze(1)
        if not len(more):
            break
        active = more if active is None else active[more]
    if bool(unsafe.any()):
        idx = unsafe.nonzero().squeeze(1)
        R[:, :, idx] = _newton_polar(M[:, :, idx], None, tol, max_iter)[0]
    return R.reshape(shape), it


def rotation_step_terms(y00, y01, y02, y10, y11, y12, y20, y21, y22):
    """The Newton step for the rotation of ``Y = R^T M`` from Y's 9 entries: ``(n0, n1, n2, dB, definite)`` with
    ``w = n / dB``, ``n = cof(B) vee(Y - Y^T)``, ``B = tr(S) I - S``, ``S = sym(Y)``, and whether B is positive
    definite (Sylvester's minors). Plain arithmetic, elementwise on torch tensors, and on floats where
    physface._local_kernel compiles it."""
    s12 = 0.5 * (y12 + y21)
    s02 = 0.5 * (y02 + y20)
    s01 = 0.5 * (y01 + y10)
    tr = y00 + y11 + y22
    b00, b11, b22 = tr - y00, tr - y11, tr - y22  # B = tr(S) I - S, off-diagonals -s_ij
    c00 = b11 * b22 - s12 * s12
    c11 = b00 * b22 - s02 * s02
    c22 = b00 * b11 - s01 * s01
    c01 = s01 * b22 + s12 * s02
    c02 = s01 * s12 + s02 * b11
    c12 = b00 * s12 + s01 * s02
    dB = b00 * c00 - s01 * c01 - s02 * c02
    v0, v1, v2 = y21 - y12, y02 - y20, y10 - y01
    definite = (b00 > 0) & (c22 > 0) & (dB > 0)
    return (c00 * v0 + c01 * v1 + c02 * v2, c01 * v0 + c11 * v1 + c12 * v2, c02 * v0 + c12 * v1 + c22 * v2,
            dB, definite)  # fmt: skip


def _rotation_step(Y: torch.Tensor):
    """Newton step w (3,n) for the rotation of Y = R^T M, and whether ``B = tr(S) I - S`` is positive definite (n,)
    (Sylvester's minors), the safety check: at a stationary point where S has two negative eigenvalues (R a half
    turn away from the polar rotation) B is not, so an item that stays definite converges to the polar rotation."""
    n0, n1, n2, dB, definite = rotation_step_terms(*(Y[r, k] for r in range(3) for k in range(3)))
    inv = 1.0 / torch.where(dB > 0, dB, 1.0)
    return torch.stack([n0, n1, n2]) * inv, definite


def cayley_entries(w0, w1, w2):
    """The 9 entries (row-major) of the rotation of the unit quaternion (1, w/2)/|.|, the Cayley transform of
    [w]_x; plain arithmetic, as :func:`rotation_step_terms`."""
    x, y, z = 0.5 * w0, 0.5 * w1, 0.5 * w2
    s = 2.0 / (1.0 + x * x + y * y + z * z)
    xx, yy, zz = s * x * x, s * y * y, s * z * z
    xy, xz, yz = s * x * y, s * x * z, s * y * z
    wx, wy, wz = s * x, s * y, s * z
    return (1 - yy - zz, xy - wz, xz + wy,
            xy + wz, 1 - xx - zz, yz - wx,
            xz - wy, yz + wx, 1 - xx - yy)  # fmt: skip


def cayley(w: torch.Tensor) -> torch.Tensor:
    """Rotation of the unit quaternion (1, w/2)/|.| (the Cayley transform of [w]_x): (3,n) -> (3,3,n)."""
    return torch.stack(cayley_entries(w[0], w[1], w[2])).reshape(3, 3, -1)


def _newton_polar(
    M: torch.Tensor, R0: torch.Tensor | None = None, tol: float = 1e-13, max_iter: int = 30
) -> tuple[torch.Tensor, int]:
    """Scaled Newton polar iteration (cold path of :func:`polar_rotation`)."""
    shape = M.shape
    M = M.reshape(3, 3, -1)
    Y = M if R0 is None else matmul(transpose(R0.reshape(3, 3, -1)), M)
    scale = M.abs().amax(dim=(0, 1)).clamp_min(1e-300)
    d0 = det(M) / scale**3
    bad = d0 <= 1e-8  # inverted or nearly singular: SVD route below
    if bad.any():
        Y = torch.where(bad, torch.eye(3, dtype=M.dtype, device=M.device)[:, :, None], Y)
    it = 0
    Y = Y.clone() if Y is M else Y
    step_tol = (2.0 * tol) ** 0.5  # Newton: error after a step ~ (step size)^2 / 2
    for it in range(1, max_iter + 1):
        C = _cofactor_components(Y)
        d = Y[0, 0] * C[0] + Y[0, 1] * C[1] + Y[0, 2] * C[2]
        g = d.abs().pow_(-1.0 / 3.0)
        s_y = 0.5 * g
        s_c = 0.5 / (g * d)
        change = torch.zeros((), dtype=M.dtype, device=M.device)
        for k in range(9):
            y = Y[k // 3, k % 3]
            new = C[k] * s_c
            new.addcmul_(y, s_y)
            change = torch.maximum(change, (new - y).abs().max())
            y.copy_(new)
        if change <= step_tol:
            break
    R = Y if R0 is None else matmul(R0.reshape(3, 3, -1), Y)
    if bad.any():
        idx = bad.nonzero().squeeze(1)
        R = R.clone()
        R[:, :, idx] = _svd_rotation(M[:, :, idx])
    return R.reshape(shape), it


def polar_differential_operator(R: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
    """The symmetric 3x3 ``(tr(S) I - S)^-1`` per item, ``S = sym(R^T M)``: (3,3,*b) -> (3,3,*b).

    Singular cases (two zero singular values, or an inverted element with s2 == s3) are regularized by a tiny
    diagonal shift so the differential stays finite.
    """
    S = matmul(transpose(R), M)
    S = 0.5 * (S + transpose(S))
    tr = S[0, 0] + S[1, 1] + S[2, 2]
    eye = torch.eye(3, dtype=M.dtype, device=M.device).reshape(3, 3, *([1] * (M.dim() - 2)))
    B = tr * eye - S
    scale = B.abs().amax(dim=(0, 1)).clamp_min(1e-300)
    d = det(B)
    tiny = d.abs() <= 1e-12 * scale**3
    if tiny.any():
        B = B + (1e-8 * scale * tiny) * eye
        d = det(B)
    return cofactor(B) / d  # B symmetric: inverse = cofactor / det


def polar_jvp(R: torch.Tensor, Minv: torch.Tensor, dM: torch.Tensor) -> torch.Tensor:
    """dR for a variation dM of M, given R and ``Minv = polar_differential_operator(R, M)``."""
    X = matmul(transpose(R), dM)
    w = (Minv * vee(X).unsqueeze(0)).sum(1)
    return matmul(R, hat(w))
