"""Gradients in the idioms a JAX user writes, with ``simulate`` inside and no ``jaximp.jit``:
each agrees with central finite differences (float64), and the compiled gradient program keeps
the fast path's staging (the chain computed once per pass)."""

import dataclasses
import json
import os
import re
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaximp
from jaximp import rollout, scenario
from jaximp.engines import make_engine

from finite_differences import central_difference
from test_tune import Q0, planar_reference

T = 40


@pytest.fixture
def problem(planar, x64):
    ref = planar_reference(planar, (T - 1) * 1e-3)
    K0, B0 = np.array([60.0, 60, 60, 5, 5, 5]), np.array([6.0, 6, 6, 0.5, 0.5, 0.5])

    def loss(s, q0=jnp.asarray(Q0), dq0=jnp.zeros(2), position=jnp.asarray(ref.position), f_ext=jnp.zeros((T, 6))):
        r = jaximp.simulate(planar, dataclasses.replace(ref, position=position), jaximp.Gains(K=K0 * s[0], B=B0 * s[1]),
                            q0=q0, dq0=dq0, f_ext=f_ext)
        return 1e6 * jnp.mean(jnp.sum(r.e[:, :3] ** 2, -1)) + jnp.sum(r.q[-1] ** 2)

    args = (jnp.array([1.0, 1.0]), jnp.asarray(Q0), jnp.zeros(2), jnp.asarray(ref.position), jnp.zeros((T, 6)))
    return loss, args


def test_every_idiom_gives_the_finite_difference_gradient(problem):
    loss, args = problem
    s = args[0]
    fd = np.array([central_difference(loss, (s,), (e,)) for e in np.eye(2)])
    grads = {
        "grad": jax.grad(loss)(s),
        "value_and_grad": jax.value_and_grad(loss)(s)[1],
        "jit(grad)": jax.jit(jax.grad(loss))(s),
        "jaximp.jit(grad)": jaximp.jit(jax.grad(loss))(s),
        "jaximp.jit(vmap(grad))": jaximp.jit(jax.vmap(jax.grad(loss)))(jnp.stack([s, s]))[1],
        "vmap(grad)": jax.vmap(jax.grad(loss))(jnp.stack([s, s]))[1],
        "jacfwd": jax.jacfwd(loss)(s),
        "jvp": jnp.array([jax.jvp(loss, (s,), (e,))[1] for e in jnp.eye(2)]),
    }
    for name, g in grads.items():
        np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4, err_msg=name)


@pytest.mark.parametrize("argnum, name", [(1, "q0"), (2, "dq0"), (3, "reference position"), (4, "f_ext")])
def test_gradient_with_respect_to_the_scenario_inputs(problem, argnum, name):
    loss, args = problem
    direction = np.random.default_rng(argnum).normal(size=args[argnum].shape)
    g = jax.jit(jax.grad(loss, argnums=argnum))(*args)
    ad = float(np.sum(np.asarray(g) * direction))
    fd = central_difference(loss, args, [direction if i == argnum else None for i in range(len(args))])
    assert abs(ad) > 0 and abs(ad - fd) <= 1e-4 * abs(ad), (name, ad, fd)


def test_compiled_gradient_computes_the_chain_once_per_pass():
    """``jax.jit(jax.grad(loss))`` on the PUMA, compiled with XLA's default options (the fusion
    emitters that made it hang before the derivatives were staged): the joints' sines and cosines
    appear once in the forward pass and once where the backward pass recomputes the step, and
    every body of the chain is a conditional in each pass. The same loss differentiated under
    ``jaximp.jit`` first (plain derivatives) does not leak its trace into the default compile."""
    arm = scenario.default_arm()
    ref = jaximp.quintic(scenario.START, scenario.END, 0.02, 1e-3)
    q0 = jaximp.solve_ik(arm, scenario.START)

    def loss(K):
        r = jaximp.simulate(arm, ref, jaximp.Gains(K=K, B=scenario.B_DEFAULT), q0=q0)
        return jnp.mean(jnp.sum(r.e[:, :3] ** 2, -1))

    K = jnp.asarray(scenario.K_DEFAULT, jnp.float32)
    jaximp.jit(jax.grad(loss)).lower(K)
    hlo = jax.jit(jax.grad(loss)).lower(K).compile().as_text()
    assert len(re.findall(r" sine\(", hlo)) <= 2 and len(re.findall(r" cosine\(", hlo)) <= 2
    assert len(re.findall(r" conditional\(", hlo)) >= 3 * (arm.mj_model.nbody - 1)


DATA = os.path.join(os.path.dirname(__file__), "data")


@pytest.mark.parametrize("name", ["puma560", "panda7_like", "puma560 with payload", "planar2"])
def test_chain_derivative_by_kinematics_matches_differentiating_its_operations(name, x64):
    """The serial chain's analytical tangent (:mod:`jaximp.engines.chain_tangent`) against JAX's
    derivative of the chain's own operations, for every output the law and the step use (and the
    residuals the tangent keeps), at a random state along a random direction; with a body without
    a joint at the tip (the payload) and a seven-joint arm from a model file."""
    from jaximp.engines.chain import ChainEngine
    from jaximp.observation import Needs

    arm = (jaximp.load_arm(os.path.join(DATA, name + ".xml")) if name.endswith("_like") else
           jaximp.with_payload(jaximp.load_arm("puma560"), 2.0, com=(0.0, 0.01, 0.05)) if "payload" in name else jaximp.load_arm(name))
    engine = ChainEngine(arm, 1e-3)
    rng = np.random.default_rng(3)
    q, dq, tq, tdq = (jnp.asarray(rng.normal(size=arm.nv)) for _ in range(4))
    for needs, staged in ((Needs(), False), (Needs(minv_jt=True, jdot_dq=True, gravity=True), False),
                          (Needs(minv_jt=True, jdot_dq=True, gravity=True), True)):
        out, expected = jax.jvp(lambda q, dq: engine._observed(needs, q, dq, None), (q, dq), (tq, tdq))
        with jaximp.compile.staged_derivatives(staged):
            got = engine._tangent((q, dq, jnp.asarray(True)), (tq, tdq, 0.0), out)
        paths, tree = jax.tree_util.tree_flatten_with_path(expected)
        assert jax.tree_util.tree_structure(got) == tree
        for (path, want), have in zip(paths, jax.tree_util.tree_leaves(got)):
            np.testing.assert_allclose(have, want, rtol=1e-9, atol=1e-9 * (1 + float(np.max(np.abs(want)))),
                                       err_msg=jax.tree_util.keystr(path))

    # Reverse mode through observe (JAX's transpose of that tangent) against the operations' own.
    def pulled(eng):
        def f(q, dq):
            obs, work = eng.observe((q, dq), needs)
            return (obs.position, obs.rotation, obs.jacobian, obs.twist, obs.bias, obs.gravity, obs.minv_jt, obs.jdot_dq,
                    jnp.stack([jnp.stack([jnp.asarray(x) for x in row]) for row in work[0]]))
        y, vjp = jax.vjp(f, q, dq)
        cot = jax.tree_util.tree_map(lambda x: jnp.asarray(np.random.default_rng(4).normal(size=x.shape)), y)
        return vjp(cot)

    for have, want in zip(pulled(engine), pulled(dataclasses.replace(engine, kinematic_derivative=False))):
        np.testing.assert_allclose(have, want, rtol=1e-9, atol=1e-9)


def planar_problem():
    """A 20-step move of the planar arm: ``(loss(K), K)`` in float32, for the process-flags test."""
    arm = jaximp.load_arm("planar2")
    ref = planar_reference(arm, 0.019)

    def loss(K):
        return jnp.mean(jnp.sum(jaximp.simulate(arm, ref, jaximp.Gains(K=K, B=[5.0] * 6), q0=Q0).e[:, :3] ** 2, -1))

    return loss, jnp.full(6, 60.0, jnp.float32)


_CHILD = """
import json, re, sys
sys.path.insert(0, sys.argv[1])
import jaximp
jaximp.compile.use_process_flags()
import jax
from test_gradients import planar_problem
loss, K = planar_problem()
out = {}
for name, wrap in (("jax.jit", jax.jit), ("jaximp.jit", jaximp.jit)):
    compiled = wrap(jax.grad(loss)).lower(K).compile()
    hlo = compiled.as_text()
    out[name] = [len(re.findall(r" conditional\\(", hlo)), "xla_cpu_small_call" in hlo, compiled(K).tolist()]
print(json.dumps(out))
"""


def test_process_flags_give_plain_jit_jaximps_program():
    """Under jaximp's process flags (``jaximp.compile.use_process_flags`` in a fresh process: XLA
    reads its flags once), ``jax.jit(jax.grad(loss))`` compiles the program ``jaximp.jit`` does:
    the same conditionals, the rollout's loop as one kernel (XLA's small call), and the gradient
    of this process's default compilation."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    tests = os.path.dirname(os.path.abspath(__file__))
    out = subprocess.run([sys.executable, "-c", _CHILD, tests], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    rows = json.loads(out.stdout.splitlines()[-1])
    assert rows["jax.jit"][:2] == rows["jaximp.jit"][:2] and rows["jax.jit"][0] > 0 and rows["jax.jit"][1]
    np.testing.assert_allclose(rows["jax.jit"][2], rows["jaximp.jit"][2], rtol=1e-6)
    loss, K = planar_problem()
    here = jaximp.jit(jax.grad(loss))(K)
    np.testing.assert_allclose(rows["jaximp.jit"][2], here, rtol=1e-5, atol=1e-5 * float(jnp.abs(here).max()))  # float32


def test_process_flags_keep_the_users_and_refuse_once_jax_has_started(monkeypatch):
    from jaximp.compile import PROCESS_FLAGS

    monkeypatch.setenv("XLA_FLAGS", " ".join(PROCESS_FLAGS))
    assert jaximp.compile.use_process_flags() == " ".join(PROCESS_FLAGS)  # already set: nothing to do
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    jnp.zeros(1).block_until_ready()  # JAX has started, whatever ran before
    with pytest.raises(jaximp.JaximpError, match="too late to set jaximp's XLA flags"):
        jaximp.compile.use_process_flags()  # this process's JAX has started


@pytest.mark.parametrize("flags, on", [("--xla_cpu_use_fusion_emitters=false", True), ("--foo=1 --xla_cpu_use_fusion_emitters=0", True),
                                       ("--xla_cpu_use_fusion_emitters=true", False),
                                       ("--xla_cpu_use_fusion_emitters=false --xla_cpu_use_fusion_emitters=true", False), ("", False)])
def test_process_flags_are_read_from_the_environment(monkeypatch, flags, on):
    monkeypatch.setenv("XLA_FLAGS", flags)
    assert jaximp.compile.process_options() is on and jaximp.compile.derivatives_staged() is not on


@pytest.mark.parametrize("flags, hoisted", [(" ".join(jaximp.compile.PROCESS_FLAGS), True),
                                            ("--xla_backend_extra_options=a=1,xla_cpu_small_while_loop_byte_threshold=1000000", True),
                                            ("--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000", False),
                                            ("--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=10000000 "
                                             "--xla_backend_extra_options=a=1", False), ("", False)])
def test_hoisted_loops_are_read_from_the_environment_and_stage_derivatives(monkeypatch, flags, hoisted):
    monkeypatch.setenv("XLA_FLAGS", flags)
    assert jaximp.compile.loops_hoisted() is hoisted
    assert jaximp.compile.stage_derivatives_for(1) is hoisted and jaximp.compile.stage_derivatives_for(64)
    assert jaximp.compile.derivatives_staged()  # no fusion-emitter flag here: staged either way
    monkeypatch.setenv("XLA_FLAGS", flags + " --xla_cpu_use_fusion_emitters=false")
    assert jaximp.compile.derivatives_staged() is hoisted


def test_mjx_inside_a_foreign_trace_warns(planar, x64):
    ref = planar_reference(planar, 0.005)
    loss = lambda K: jaximp.simulate(planar, ref, jaximp.Gains(K=K, B=[5.0] * 6), q0=Q0, engine="mjx").q[-1, 0]  # noqa: E731
    with pytest.warns(jaximp.SimulationWarning, match="Wrap your outermost function in jaximp.jit"):
        jax.make_jaxpr(jax.grad(loss))(jnp.full(6, 50.0))
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        jaximp.jit(jax.grad(loss))(jnp.full(6, 50.0))
    assert not any(issubclass(w.category, jaximp.SimulationWarning) for w in record)


def test_traced_reference_asks_for_dt_and_q0(planar):
    ref = planar_reference(planar, 0.01)
    gains = jaximp.Gains(K=[50.0] * 6, B=[5.0] * 6)
    with pytest.raises(jaximp.JaximpError, match="time stamps are traced .*pass dt="):
        jax.make_jaxpr(lambda t: jaximp.simulate(planar, dataclasses.replace(ref, time=t), gains, q0=Q0).q)(jnp.asarray(ref.time))
    with pytest.raises(jaximp.JaximpError, match="reference is traced .*pass q0="):
        jax.make_jaxpr(lambda p: jaximp.simulate(planar, dataclasses.replace(ref, position=p), gains).q)(jnp.asarray(ref.position))


def test_simulate_without_q0_inside_a_trace_solves_ik_on_the_constant_reference(planar):
    """No q0 under jax.jit(jax.grad(...)): the start comes from inverse kinematics of the
    reference's first pose, which is a constant there, so the gradient is the one with that q0."""
    ref = planar_reference(planar, 0.01)
    q0 = jaximp.solve_ik(planar, ref.position[0], ref.rotation[0])

    def loss(K, q0=None):
        return jnp.sum(jaximp.simulate(planar, ref, jaximp.Gains(K=K, B=[5.0] * 6), q0=q0).q[-1])

    K = jnp.full(6, 50.0)
    np.testing.assert_allclose(jax.jit(jax.grad(loss))(K), jax.jit(jax.grad(lambda k: loss(k, q0)))(K), rtol=1e-6)


def test_full_law_gradient_on_the_puma_with_damped_least_squares(x64):
    """The operational-space law's staged pieces (smallest singular value by inverse iteration,
    task-space Cholesky solve, M^-1 J^T) differentiate correctly: a threshold above every singular
    value keeps the damping active, so its derivative is in the gradient. Under ``jax.jit`` the
    derivatives are staged; under ``jaximp.jit`` not, and ``vmap`` of ``value_and_grad`` over two
    references there gives each one's own loss (the staged forward under a batched reference)."""
    arm = scenario.default_arm()
    ref = jaximp.quintic(scenario.START, scenario.END, 0.015, 1e-3)
    q0 = jnp.asarray(jaximp.solve_ik(arm, scenario.START))
    config = jaximp.LawConfig(law="full", singular_threshold=5.0, max_damping=0.5)

    def loss(s, position):
        gains = jaximp.Gains(K=jnp.asarray(scenario.K_DEFAULT) * s[0], B=jnp.asarray(scenario.B_DEFAULT) * s[1])
        r = jaximp.simulate(arm, dataclasses.replace(ref, position=position), gains, q0=q0, law="full", law_config=config)
        return 1e6 * jnp.mean(jnp.sum(r.e[:, :3] ** 2, -1)) + jnp.sum(r.dq[-1] ** 2)

    s, position = jnp.array([1.0, 1.0]), jnp.asarray(ref.position)
    f = jax.jit(loss)
    fd = np.array([central_difference(f, (s, position), (e, None)) for e in np.eye(2)])
    np.testing.assert_allclose(np.asarray(jax.jit(jax.grad(loss))(s, position)), fd, rtol=1e-4)
    positions = jnp.stack([position, position + jnp.array([0.0, 0.0, 0.01])])
    values, grads = jaximp.jit(jax.vmap(jax.value_and_grad(loss), in_axes=(None, 0)))(s, positions)
    np.testing.assert_allclose(np.asarray(values), [float(f(s, p)) for p in positions], rtol=1e-10)
    assert np.all(np.isfinite(np.asarray(grads))) and float(jnp.abs(grads[1] - grads[0]).max()) > 0


def test_derivative_staging_follows_the_compiler_options():
    """Plain ``jax.jit`` stages derivatives (XLA's default fusion would otherwise duplicate them);
    under ``jaximp.jit`` they are plain unless a block asks (as ``tune`` does for large batches)."""
    from jaximp import compile as _compile

    seen = []

    def probe(x):
        seen.append(_compile.derivatives_staged())
        return x

    jax.jit(probe)(1.0)
    jaximp.jit(probe)(2.0)
    with _compile.staged_derivatives(True):
        jaximp.jit(probe)(3.0)
    assert seen == [True, False, True]


def test_gradient_through_the_realistic_plant(planar, x64):
    """Delay, filtered finite-difference velocity, motor lag, smooth saturation and joint friction
    are differentiable: the gradient matches central differences. The encoder's rounding has a
    straight-through derivative (finite; finite differences of a staircase are not a reference)."""
    ref = planar_reference(planar, (T - 1) * 1e-3)
    K0, B0 = np.array([60.0, 60, 60, 5, 5, 5]), np.array([6.0, 6, 6, 0.5, 0.5, 0.5])
    smooth = jaximp.Actuator.realistic(planar, quantization=0.0, coulomb=0.3, viscous=(0.05, 0.02), coulomb_speed=0.5)

    def loss(s, actuator=smooth):
        r = jaximp.simulate(planar, ref, jaximp.Gains(K=K0 * s[0], B=B0 * s[1]), q0=Q0, dq0=np.array([0.3, -0.2]),
                            actuator=actuator)
        return 1e6 * jnp.mean(jnp.sum(r.e[:, :3] ** 2, -1)) + jnp.sum(r.q[-1] ** 2)

    s = jnp.array([1.0, 1.0])
    fd = np.array([central_difference(loss, (s,), (e,)) for e in np.eye(2)])
    np.testing.assert_allclose(np.asarray(jax.jit(jax.grad(loss))(s)), fd, rtol=1e-4)
    quantized = jax.grad(lambda s: loss(s, dataclasses.replace(smooth, quantization=1e-4)))(s)
    assert np.all(np.isfinite(np.asarray(quantized))) and np.allclose(quantized, fd, rtol=0.2)


@pytest.mark.parametrize("bad", [np.inf, np.nan])
def test_the_initial_carrys_link_to_the_inputs_is_an_exact_zero(planar, bad):
    """``rollout`` links its initial carry to the inputs (so that JAX's scan rules find its tangents
    and batch axes in one pass) by adding a zero that stays zero for an infinite or NaN input:
    the carry's values are unchanged, never NaN, with or without jit."""
    config = rollout.SimConfig(actuator=jaximp.Actuator.realistic(planar))
    engine = make_engine(planar, 1e-3, None, "auto")
    q0 = jnp.asarray(Q0)
    carry = rollout.initial_carry(engine, config, q0, jnp.zeros(2))
    inputs = ((jnp.full(6, bad), jnp.ones(6)), q0, jnp.full((5, 6), bad))  # gains as the step's leaves
    link = lambda *inputs: rollout._linked(engine, carry, *inputs)  # noqa: E731
    for linked in (link(*inputs), jax.jit(link)(*inputs)):
        for before, after in zip(jax.tree_util.tree_leaves(carry), jax.tree_util.tree_leaves(linked)):
            np.testing.assert_array_equal(np.asarray(after), np.asarray(before))
