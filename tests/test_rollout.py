"""The one rollout (armfleet.rollout): its NumPy float64 and JAX float32 forms are one definition, and
"executed" means clipped to the joint limits."""

import jax
import jax.numpy as jnp
import numpy as np

from armfleet.models.decoder import decode, init_decoder
from armfleet.robots import load
from armfleet.rollout import executed_commands, executed_ends, jax_executor, reaching_errors


def test_jax_and_numpy_rollouts_agree_and_clip_to_the_limits(rng):
    robot = load("panda")
    phi = init_decoder(jax.random.PRNGKey(0)) * 3.0  # large outputs: many commands beyond the limits
    alpha = jnp.asarray(rng.normal(size=(64, 6)), jnp.float32)
    tau = np.asarray(decode(phi, alpha), np.float64)
    q = executed_commands(robot, tau)
    assert q.shape == (64, 14, 7)
    beyond = (q == robot.lower) | (q == robot.upper)
    assert beyond[:, -1].any(), "the test needs some last commands at a limit"
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
    ends = executed_ends(robot, tau)
    np.testing.assert_allclose(ends, robot.fk(q[:, -1]), atol=1e-12)
    # the JAX form (EM's reward) is the same quantity in float32 (unclipped, it would differ by centimetres here)
    np.testing.assert_allclose(np.asarray(jax_executor(robot)(phi, alpha)), ends, atol=2e-5)
    goals = ends + 0.01
    np.testing.assert_allclose(reaching_errors(robot, tau, goals), np.sqrt(3) * 0.01, rtol=1e-9)
