"""An independent NumPy model of the PUMA 560 from its standard DH table (the reference page's
published values, not the MJCF): forward kinematics, geometric Jacobian and recursive Newton-Euler.
"""

import numpy as np

DEG = np.pi / 180
A = np.array([0, 0.4318, 0.0203, 0, 0, 0])
D = np.array([0.67183, 0, 0.15005, 0.4318, 0, 0])
ALPHA = np.array([90, 0, -90, 90, -90, 0]) * DEG
MASS = np.array([0, 17.4, 4.8, 0.82, 0.34, 0.09])
COM = np.array([[0, 0, 0], [-0.3638, 0.006, 0.2275], [-0.0203, -0.0141, 0.070], [0, 0.019, 0], [0, 0, 0], [0, 0, 0.032]])
INERTIA = np.array(
    [[0, 0.35, 0], [0.13, 0.524, 0.539], [0.066, 0.086, 0.0125], [1.8e-3, 1.3e-3, 1.8e-3], [3e-4, 4e-4, 3e-4], [1.5e-4, 1.5e-4, 4e-5]]
)
GRAVITY = np.array([0, 0, -9.81])


def dh(q, j):
    ct, st, ca, sa = np.cos(q), np.sin(q), np.cos(ALPHA[j]), np.sin(ALPHA[j])
    return np.array([[ct, -st * ca, st * sa, A[j] * ct], [st, ct * ca, -ct * sa, A[j] * st], [0, sa, ca, D[j]], [0, 0, 0, 1]])


def frames(q):
    """[T_0, T_1, ..., T_6] base-to-frame transforms."""
    T = [np.eye(4)]
    for j in range(6):
        T.append(T[-1] @ dh(q[j], j))
    return T


def fk(q):
    T = frames(q)[-1]
    return T[:3, 3], T[:3, :3]


def jacobian(q):
    T = frames(q)
    o6 = T[6][:3, 3]
    J = np.zeros((6, 6))
    for j in range(6):
        z, o = T[j][:3, 2], T[j][:3, 3]
        J[:3, j] = np.cross(z, o6 - o)
        J[3:, j] = z
    return J


def rne(q, dq, ddq, gravity=GRAVITY):
    """Joint torques of the rigid arm (no armature): M ddq + C dq + g."""
    T = frames(q)
    w = np.zeros(3)
    alpha = np.zeros(3)
    acc = -np.asarray(gravity, dtype=float)  # acceleration of the origin o_{j-1}, gravity as base acceleration
    forces, moments, origins, coms = [], [], [], []
    for j in range(6):
        z, o_prev = T[j][:3, 2], T[j][:3, 3]
        R, o = T[j + 1][:3, :3], T[j + 1][:3, 3]
        alpha = alpha + z * ddq[j] + np.cross(w, z * dq[j])
        w = w + z * dq[j]
        c = o + R @ COM[j]
        a_c = acc + np.cross(alpha, c - o_prev) + np.cross(w, np.cross(w, c - o_prev))
        I = R @ np.diag(INERTIA[j]) @ R.T
        forces.append(MASS[j] * a_c)
        moments.append(I @ alpha + np.cross(w, I @ w))
        origins.append((o_prev, o))
        coms.append(c)
        acc = acc + np.cross(alpha, o - o_prev) + np.cross(w, np.cross(w, o - o_prev))
    tau = np.zeros(6)
    F_next, N_next = np.zeros(3), np.zeros(3)
    for j in reversed(range(6)):
        o_prev, o = origins[j]
        F = forces[j] + F_next
        N = moments[j] + np.cross(coms[j] - o_prev, forces[j]) + N_next + np.cross(o - o_prev, F_next)
        tau[j] = T[j][:3, 2] @ N
        F_next, N_next = F, N
    return tau


def mass_matrix(q):
    return np.column_stack([rne(q, np.zeros(6), e, gravity=np.zeros(3)) for e in np.eye(6)])
