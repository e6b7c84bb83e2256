"""Physics engines behind the closed loop: what the law observes and how a step advances.

Implementations of one small interface (``init``, ``observe``, ``advance``, ``with_state``,
``with_plane``, ``with_payload``), all pure JAX:

- :class:`jaximp.engines.mjx.MjxEngine`: MuJoCo MJX, for any model and any scene.
- :class:`jaximp.engines.chain.ChainEngine`: the fast path for serial chains of hinges, with the
  wall's contact (frictionless, or MuJoCo's pyramidal friction cone) of
  :mod:`jaximp.engines.contact` solved exactly, and the joints' dry friction of
  :mod:`jaximp.engines.friction` (solved together with the contact when there are both).

:func:`make_engine` picks the chain when it applies (``engine="auto"``).
"""

from __future__ import annotations

import functools

import jax

from jaximp import scene
from jaximp._mjx import put_model
from jaximp.arm import Arm
from jaximp.engines.chain import ChainEngine, chain_unsupported
from jaximp.engines.contact import PlaneContact
from jaximp.engines.mjx import MjxEngine, sim_model
from jaximp.errors import JaximpError

ENGINES = ("auto", "mjx", "chain")

__all__ = ["ENGINES", "ChainEngine", "MjxEngine", "describe", "make_engine", "sim_model", "with_model_params"]


def with_model_params(engine, params: dict):
    """The engine with per-run model parameters set: ``params`` may hold ``"payload"`` (mass, kg)
    and ``"scene"`` (``(point (3,), solref (2,), normal (3,))`` of the wall); values may be traced."""
    if "payload" in params:
        engine = engine.with_payload(params["payload"])
    if "scene" in params:
        engine = engine.with_plane(*params["scene"])
    return engine


def chain_covers(arm: Arm, wall: scene.Wall | None) -> bool:
    """Whether the fast path runs this arm and scene (a wall, with friction on a pyramidal cone)."""
    m = arm.mj_model
    return not chain_unsupported(m) and (wall is None or wall.condim == 1 or m.opt.cone == 0)


def make_engine(arm: Arm, dt: float, wall, engine: str = "auto"):
    """The engine for a run (cached per arm, step, scene, choice and precision)."""
    if engine not in ENGINES:
        raise JaximpError(f"unknown engine {engine!r}; choose one of {ENGINES}")
    return _make_engine(arm, dt, wall, engine, bool(jax.config.jax_enable_x64))


@functools.lru_cache(maxsize=64)
def _make_engine(arm: Arm, dt: float, wall, engine: str, x64: bool):
    del x64  # cache key: put_model makes arrays of the precision enabled now
    if engine == "chain" or (engine == "auto" and chain_covers(arm, wall)):
        return ChainEngine(arm, dt, None if wall is None else PlaneContact.from_wall(arm, wall, dt))
    sim_arm = arm if wall is None else scene.contact_arm(arm, wall)
    return MjxEngine(sim_arm, put_model(sim_model(sim_arm, dt, wall is not None)), dt)


def describe(engine, wall) -> str:
    """What a run on ``engine`` (with scene ``wall``, or None) simulates, in a line: the engine,
    its step and integrator, and the constraints it leaves out, whatever the model file asks for."""
    name = "serial-chain fast path" if isinstance(engine, ChainEngine) else "MJX"
    damping = " (joint damping implicit)" if engine.arm.mj_model.dof_damping.any() else ""
    contact = "contact with the wall" if wall is not None else "no contact"
    friction = "; joint dry friction (frictionloss)" if engine.arm.mj_model.dof_frictionloss.any() else ""
    return f"{name}, semi-implicit Euler at {engine.dt * 1e3:g} ms{damping}; {contact}{friction}; joint limits and equality constraints off"
