"""The derivative of the serial chain's outputs, by rigid-body kinematics instead of by
differentiating every scalar operation of :class:`jaximp.engines.ChainEngine`.

A change ``dq`` of the joint angles moves each body rigidly, by the motion ``V_b = sum_{j <= b} S_j
dq_j`` (its joints' twists ``S``): every world-frame quantity attached to body ``b`` (its axes,
points, inertia) changes as ``V_b`` carries it. Velocities and bias accelerations mix the motion of
a body's joints with that of the joints before them, and their changes beyond the rigid part,
``nu_b = dv_b - V_b x v_b`` and ``alpha_b = da_b - V_b x a_b``, follow one pass out from the base.
Forces and inertias summed over a subtree change beyond the rigid motion of its first body by what
the joints inside the subtree add (``E`` for the bias forces, ``E_g`` for gravity's, ``Delta`` for
the composite inertias), one pass back from the tip. A joint's bias torque ``S_k . F_k`` then
changes by ``S_k . E_k`` alone, the rigid parts cancelling (a power is frame invariant), and so does
every entry of the mass matrix. This is the tangent-space form of the analytical derivatives of
recursive Newton-Euler and composite rigid bodies (Carpentier and Mansard, RSS 2018): a few
spatial products per body, and a reverse pass that JAX transposes from it with the same count.
"""

from __future__ import annotations

import functools

from jaximp import compile as _compile
from jaximp import linalg
from jaximp.linalg import total
from jaximp.staging import stager
from jaximp.engines.vectors import (ZERO, add, cross, force_cross, inertia_add, inertia_rate, momentum, motion_cross,
                                    pair, s_add, s_scale, s_sub)


_NO_INERTIA = (0.0, (0.0,) * 3, ((0.0,) * 3,) * 3)


def _carried(m, x):
    """``m x x`` for a motion ``x`` (or None)."""
    return None if x is None else motion_cross(m, x)


def _outward(S, v, v_prev, a_prev, prev, tq, tdq, dq):
    """Body ``b``'s ``(V, nu, alpha)`` from its parent's ``prev``, and its joint's share ``S tq``
    of ``V``."""
    V_prev, nu_prev, alpha_prev = prev
    d = s_scale(S, tq)
    nu = s_add(s_sub(nu_prev, motion_cross(d, v_prev)), s_scale(S, tdq))
    alpha = s_add(s_sub(alpha_prev, motion_cross(d, a_prev)), s_add(s_scale(motion_cross(nu, S), dq), s_scale(motion_cross(v, S), tdq)))
    return (s_add(V_prev, d), nu, alpha), d


def _inward(base_acc, I, v, own, inner):
    """Body ``b``'s subtree's ``(E, E_g, Delta)`` (``E_g`` None without gravity) from its own
    ``(V, nu, alpha)`` and what its child's subtree adds, ``inner``."""
    V, nu, alpha = own
    E_in, Eg_in, D_in = inner
    E = s_add(s_add(momentum(I, alpha), s_add(force_cross(nu, momentum(I, v)), force_cross(v, momentum(I, nu)))), E_in)
    Eg = None if Eg_in is None else s_sub(Eg_in, momentum(I, motion_cross(V, base_acc)))
    return E, Eg, D_in


def _child_share(base_acc, d, F, Ic, child):
    """What a child's subtree (its ``(E, E_g, Delta)``, bias force ``F`` and inertia ``Ic``) adds
    to its parent's, its joint moving it by ``d`` relative to the parent (None: no joint)."""
    E, Eg, D = child
    if d is None:
        return child
    return (s_add(E, force_cross(d, F)), None if Eg is None else s_add(Eg, force_cross(d, momentum(Ic, base_acc))),
            inertia_add(D, inertia_rate(Ic, d)))


def _mass_matrix(S, Ic, V, Delta):
    """The mass matrix's tangent (nested lists over the dofs' bodies ``S``... in chain order)."""
    n = len(S)
    dM = [[None] * n for _ in range(n)]
    for i in range(n):
        Y = momentum(Ic[i], S[i])
        for j in range(i + 1):
            dM[i][j] = dM[j][i] = total(pair(motion_cross(s_sub(V[j], V[i]), S[j]), Y), pair(S[i], momentum(Delta[i], S[j])))
    return dM


def _site(s, R, V_site, S, V):
    """The tangents of the site's position, rotation and Jacobian columns (of the dofs ``S`` up to
    the site's body, moving by ``V``)."""
    th, t = V_site
    ds = add(cross(th, s), t)
    dR = tuple(zip(*(cross(th, tuple(R[r][c] for r in range(3))) for c in range(3))))
    cols = []
    for S_k, V_k in zip(S, V):
        dw, dv = motion_cross(V_k, S_k)
        cols.append(add(add(dv, cross(dw, s)), cross(S_k[0], ds)) + dw)
    return ds, dR, cols


def _site_acceleration(s, ds, v, al, dv, da):
    """The tangent of ``jdot_dq`` (the site's bias acceleration, then the body's angular one) from
    the body's velocity ``v``, angular acceleration ``al`` and the tangents of both."""
    (w, v0), (dw, dv0), (dal, da0) = v, dv, da
    sdot = add(v0, cross(w, s))
    dsdot = add(add(dv0, cross(dw, s)), cross(w, ds))
    return add(add(da0, cross(dal, s)), add(cross(al, ds), add(cross(dw, sdot), cross(w, dsdot)))) + dal


def tangent(dofs, site_body, up, args, dargs, out):
    """The tangent of ``ChainEngine._observed``'s ``out`` at ``args = (q, dq, token)`` along
    ``dargs = (dq_angles, dq_rates, _)`` (``(nv,)`` each). ``dofs``: each body's dof (None for a
    body without a joint), in chain order; ``site_body``: the end effector's body; ``up``: minus
    gravity. Where derivatives are staged (:func:`jaximp.compile.derivatives_staged`), each body's
    step out and back is a staged piece, and so are the outputs: transposed, each stays one."""
    _, dq, token = args
    stage = stager(token if _compile.derivatives_staged() else None)
    tq, tdq = (linalg.unstack(d) for d in dargs[:2])
    dq = linalg.unstack(dq)
    res = out["res"]
    S, v, a, inertia, F, Ic = (res[k] for k in ("S", "v", "a", "I", "F", "Ic"))
    n = len(dofs)
    base_acc = ((0.0, 0.0, 0.0), up)

    # Out from the base: each body's motion V and the non-rigid changes of velocity and acceleration.
    own, step = [], []
    prev = (ZERO, ZERO, ZERO)
    for b, k in enumerate(dofs):
        d = None
        if k is not None:
            prev, d = stage(_outward, S[b], v[b], v[b - 1] if b else ZERO, a[b - 1] if b else base_acc, prev, tq[k], tdq[k], dq[k])
        own.append(prev)
        step.append(d)  # V_b - V_{b-1}
    V = [o[0] for o in own]

    # Back from the tip: the subtrees' non-rigid changes of bias force, gravity force and inertia.
    gravity = out["gravity"] is not None
    sub = [None] * n
    inner = (ZERO, ZERO if gravity else None, _NO_INERTIA)
    for b in reversed(range(n)):
        if b < n - 1:
            inner = stage(functools.partial(_child_share, base_acc), step[b + 1], F[b + 1], Ic[b + 1], sub[b + 1])
        sub[b] = stage(functools.partial(_inward, base_acc), inertia[b], v[b], own[b], inner)
    E, E_g, Delta = zip(*sub)

    body_of = [dofs.index(k) for k in range(len(dofs) - dofs.count(None))]
    d_out = dict(out, bias=[pair(S[b], E[b]) for b in body_of])
    if gravity:
        d_out["gravity"] = [pair(S[b], E_g[b]) for b in body_of]
    d_out["M"] = stage(_mass_matrix, [S[b] for b in body_of], [Ic[b] for b in body_of], [V[b] for b in body_of],
                       [Delta[b] for b in body_of])

    # The site and its Jacobian move with the end effector's body.
    before = [b for b in body_of if b <= site_body]
    ds, d_out["R"], cols = stage(_site, out["s"], out["R"], V[site_body], [S[b] for b in before], [V[b] for b in before])
    d_out["s"] = ds
    d_out["cols"] = cols + [(0.0,) * 6] * (len(body_of) - len(before))
    if out["jdot_dq"] is not None:
        dv = s_add(motion_cross(V[site_body], v[site_body]), own[site_body][1])
        da = s_add(motion_cross(V[site_body], a[site_body]), own[site_body][2])
        d_out["jdot_dq"] = stage(_site_acceleration, out["s"], ds, v[site_body], a[site_body][0], dv, da)

    # The residuals, exactly (unused by the outputs' consumers, so dropped when compiled).
    d_out["res"] = dict(
        S=[_carried(V[b], S[b]) for b in range(n)],
        v=[s_add(motion_cross(V[b], v[b]), own[b][1]) for b in range(n)],
        a=[s_add(motion_cross(V[b], a[b]), own[b][2]) for b in range(n)],
        I=[inertia_rate(inertia[b], V[b]) for b in range(n)],
        F=[s_add(force_cross(V[b], F[b]), E[b]) for b in range(n)],
        Ic=[inertia_add(inertia_rate(Ic[b], V[b]), Delta[b]) for b in range(n)],
    )
    return d_out
