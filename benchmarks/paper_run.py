"""What the blr benchmarks (blr_ratio.py, blr_region.py) share: a finished paper-preset run opened read-only, and its
trained blr models per training seed."""

import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

from armfleet.eval.reproduce import PRESETS, Run, _load_runs, unit_result_path
from armfleet.eval.scenarios import splits, stack_train_ids


def open_blr_run(path: str, scenario: str):
    """(run, cfg, split_list, ids) of the paper-preset run at ``path`` for ``scenario``; exits in one line where it
    is no finished run with blr units there (read only: never train or generate into it)."""
    needed = [Path(path) / p for p in ("data/manifest.json", "vae/config.json", "policy/config.json")]
    needed += [unit_result_path(path, (scenario, "blr", k)) for k in range(PRESETS["paper"].seeds)]
    if missing := [str(p) for p in needed if not p.exists()]:
        sys.exit(f"--run {path!r} is no finished paper-preset run with blr in ({scenario}): "
                 f"{missing[0]} is missing; pass the --out of `armfleet reproduce --preset paper`")
    cfg = dataclasses.replace(PRESETS["paper"], scenarios=(scenario,), ablation=())
    run = Run(path, cfg, attach=True)
    run.unit_data()
    run.unit_reference()
    split_list = splits(run.ds.robots, scenario, cfg.n_test)
    return run, cfg, split_list, stack_train_ids(split_list)


def blr_models(run, path: str, scenario: str, seed: int, ids, mcfg):
    """(the seed's key, its trained blr parameters stacked over the scenario's splits), as the run made them."""
    key = run.seed_key(seed)
    keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.fold_in(key, 20), s))(jnp.arange(len(ids)))
    params, _ = _load_runs(unit_result_path(path, (scenario, "blr", seed)).parent / "model", mcfg, keys)
    return key, params


def adaptations(run, path: str, scenario: str, split_list, ids, mcfg, seeds: int):
    """(seed, robot index r, that split's trained parameters, r's support set, r's adaptation key) for every training
    seed below ``seeds`` and novel robot of the scenario, as the run's evaluation takes them."""
    from armfleet.robots.ik import robot_id

    for seed in range(seeds):
        key, params = blr_models(run, path, scenario, seed, ids, mcfg)
        for s, split in enumerate(split_list):
            p = jax.tree_util.tree_map(lambda a: a[s], params)
            for r in split.test:
                yield seed, r, p, run.support(r, seed), jax.random.fold_in(jax.random.fold_in(key, 30),
                                                                           robot_id(run.ds.robots[r]))
