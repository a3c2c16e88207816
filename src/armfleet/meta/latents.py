"""Consistent action latents (Sec. IV-D): every trajectory gets the alpha' of its reference-robot twin.

A trajectory tau' of any robot is matched to the trajectory tau'_* of the reference robot's dataset whose end
state (tool position) is nearest to tau''s end state, and alpha' is the mean of q(alpha | tau'_*) under the
reference VAE encoder. Matching by end state, not by target index, works for demonstrations recorded anywhere.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from armfleet.models.vae import encode


def consistent_latents(end_positions, ref_end_positions, ref_tau, vae: dict):
    """alpha' (..., 6) and the match distance (...) in metres for end positions (..., 3).

    ref_end_positions (M, 3) and ref_tau (M, 98): the reference robot's valid trajectories (normalised).

    The nearest reference end is found by a k-d tree (scipy), then chosen among its 2 nearest candidates by the
    exact squared distance below, the lower index on a tie: the choice and the distance of a brute-force
    ``argmin`` over all M, bit for bit, without its (N, M, 3) array (2.3 GB and 21 s for the paper preset's
    80,000 trajectories).
    """
    from scipy.spatial import cKDTree

    ends = np.asarray(end_positions, dtype=np.float64)
    flat = ends.reshape(-1, 3)
    ref_ends = np.asarray(ref_end_positions, dtype=np.float64)
    k = min(2, len(ref_ends))
    _, cand = cKDTree(ref_ends).query(flat, k=k)
    cand = np.sort(np.asarray(cand).reshape(len(flat), k), axis=1)  # ascending index: argmin takes the first
    d2 = ((flat[:, None, :] - ref_ends[cand]) ** 2).sum(-1)  # (N, k), the brute force's own arithmetic
    pick = np.argmin(d2, axis=1)
    nearest = cand[np.arange(len(flat)), pick]
    dist = np.sqrt(d2[np.arange(len(flat)), pick])
    ref_alpha = np.asarray(encode(vae, jnp.asarray(ref_tau, jnp.float32))[0])
    return ref_alpha[nearest].reshape(ends.shape[:-1] + (-1,)), dist.reshape(ends.shape[:-1])


def task_data(ds, vae: dict, ref, *, kinematics: bool = True):
    """Every trajectory of dataset ``ds`` with its consistent latent under the reference ``ref``: the
    meta-learners' :class:`~armfleet.meta.train.TaskData` and the match distances (R, N) in metres.
    ``kinematics``: also the robots' kinematics and end positions (the task-space term of the outer loss)."""
    from armfleet.meta.train import TaskData
    from armfleet.models.normalize import normalize, scales
    from armfleet.robots.ik import stack_params

    alpha, dist = consistent_latents(ds.end_positions, ref.end_positions, ref.tau, vae)
    tau = np.stack([normalize(r, ds.trajectories[i]) for i, r in enumerate(ds.robots)])
    platforms = list(dict.fromkeys(r.platform for r in ds.robots))
    group = np.array([platforms.index(r.platform) for r in ds.robots], np.float32)
    data = TaskData(alpha, tau, ds.valid.astype(np.float32), group=group)
    if kinematics:
        home, half = (np.stack(a) for a in zip(*(scales(r) for r in ds.robots)))
        data = data._replace(kin=stack_params(ds.robots), home=home, half=half, ends=ds.end_positions)
    return data, dist
