"""3-vectors, 3 x 3 matrices and spatial vectors as tuples of scalars, for the serial chain.

Under ``vmap`` each scalar is a ``(B,)`` vector, so every operation is elementwise (no batched tiny
matmuls, gathers or scatters); the model's constants are Python floats, folded at trace time by
:mod:`jaximp.linalg`'s scalar helpers.

Spatial vectors are world-frame Plücker vectors about the world origin: a motion ``(w, v)`` (angular
velocity, velocity of the body point at the origin), a force ``(n, f)`` (moment about the origin,
force), and a rigid body's inertia ``(m, h, J)`` (mass, first moment ``m c``, rotational inertia
about the origin).
"""

from __future__ import annotations

from jaximp.linalg import minus, mul, total


def mv(M, v):
    return tuple(total(*(mul(M[i][k], v[k]) for k in range(3))) for i in range(3))


def mm(A, B):
    return tuple(tuple(total(*(mul(A[i][k], B[k][j]) for k in range(3))) for j in range(3)) for i in range(3))


def rirt(R, inertia):
    """``R I R^T`` for a constant symmetric ``I``: six products, the rest by symmetry."""
    RI = mm(R, inertia)
    return symmetric(lambda i, j: total(*(mul(RI[i][k], R[j][k]) for k in range(3))))


def add(a, b):
    return tuple(total(x, y) for x, y in zip(a, b))


def sub(a, b):
    return tuple(minus(x, y) for x, y in zip(a, b))


def scale(a, s):
    return tuple(mul(x, s) for x in a)


def cross(a, b):
    return (
        minus(mul(a[1], b[2]), mul(a[2], b[1])),
        minus(mul(a[2], b[0]), mul(a[0], b[2])),
        minus(mul(a[0], b[1]), mul(a[1], b[0])),
    )


def dot(a, b):
    return total(*(mul(x, y) for x, y in zip(a, b)))


# Spatial algebra (Featherstone's, in world coordinates about the origin).

ZERO = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def s_add(a, b):
    return add(a[0], b[0]), add(a[1], b[1])


def s_sub(a, b):
    return sub(a[0], b[0]), sub(a[1], b[1])


def s_scale(a, s):
    return scale(a[0], s), scale(a[1], s)


def motion_cross(m, u):
    """``m x u`` of two motions (the rate of change of ``u`` carried by motion ``m``)."""
    return cross(m[0], u[0]), add(cross(m[0], u[1]), cross(m[1], u[0]))


def force_cross(m, f):
    """``m x* f``: a force ``f`` carried by motion ``m`` (``u . (m x* f) = -(m x u) . f``)."""
    return add(cross(m[0], f[0]), cross(m[1], f[1])), cross(m[0], f[1])


def pair(m, f):
    """The power of force ``f`` on motion ``m``."""
    return total(dot(m[0], f[0]), dot(m[1], f[1]))


def symmetric(entry):
    """The symmetric 3 x 3 matrix with upper-triangle entries ``entry(i, j)`` (``i <= j``), each
    computed once and shared with its mirror."""
    out = [[None] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(i, 3):
            out[i][j] = out[j][i] = entry(i, j)
    return tuple(tuple(row) for row in out)


def inertia(mass, com, rot_inertia):
    """A body's spatial inertia from its mass, centre and (symmetric) rotational inertia about the
    centre (world axes): the parallel-axis theorem for ``J``."""
    cc = dot(com, com)
    J = symmetric(lambda i, j: total(rot_inertia[i][j], mul(mass, minus(cc if i == j else 0.0, mul(com[i], com[j])))))
    return mass, scale(com, mass), J


def inertia_add(A, B):
    return total(A[0], B[0]), add(A[1], B[1]), symmetric(lambda i, j: total(A[2][i][j], B[2][i][j]))


def momentum(I, m):
    """The momentum (a force) of inertia ``I`` moving with motion ``m``."""
    mass, h, J = I
    w, v = m
    return add(mv(J, w), cross(h, v)), add(scale(v, mass), cross(w, h))


def inertia_rate(I, m):
    """How inertia ``I`` changes when moved rigidly by motion ``m = (t, u)`` (an inertia with
    zero mass): its centre moves by ``t x c + u``, its axes turn by ``t``."""
    mass, h, J = I
    t, u = m
    tJ = [cross(t, tuple(J[r][c] for r in range(3))) for c in range(3)]  # columns of [t]x J
    ht = dot(h, u)
    dJ = symmetric(lambda r, c: total(tJ[c][r], tJ[r][c], mul(2.0, ht) if r == c else 0.0, mul(-1.0, mul(u[r], h[c])),
                                      mul(-1.0, mul(h[r], u[c]))))
    return 0.0, add(cross(t, h), scale(u, mass)), dJ
