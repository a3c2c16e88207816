"""The two reference points of every table: no adaptation, and an oracle decoder per test robot.

* no_adapt: the reference robot's VAE decoder used as is on the new robot.
* oracle: a 938-parameter decoder fitted by Adam to the full dataset of the test robot,
  min_phi L(phi, D_test) (the loss of Eq. 2's likelihood term, alpha' fixed by Sec. IV-D).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from armfleet.models.decoder import init_decoder, trajectory_loss


def train_oracle(alpha, tau, weight, *, key: jax.Array, steps: int = 3000, learning_rate: float = 3e-3):
    """A decoder (938,) fitted to one robot's trajectories: alpha (N, 6), tau (N, 98), weight (N,) validity."""
    alpha, tau, weight = (jnp.asarray(a, jnp.float32) for a in (alpha, tau, weight))
    opt = optax.adam(learning_rate)
    phi = init_decoder(key)
    state = opt.init(phi)

    def body(_, carry):
        phi, state = carry
        grads = jax.grad(trajectory_loss)(phi, alpha, tau, weight)
        updates, state = opt.update(grads, state)
        return optax.apply_updates(phi, updates), state

    return jax.jit(lambda p, s: jax.lax.fori_loop(0, steps, body, (p, s))[0])(phi, state)


def best_sample(states, support_losses):
    """The adapted state with the lowest support loss (the option named in Sec. IV-B)."""
    return jax.tree_util.tree_map(lambda s: s[jnp.argmin(support_losses)], states)
