"""The paper's scenarios (Sec. V) as train/test splits of a fleet.

Test robots: the last ``n_test`` variants of every platform; no scenario trains on them.

* a:   per platform p, train on p's other robots, test on p's test robots (four models);
* b:   train on every non-test robot, test on all test robots;
* c:   per platform p, train on the other three platforms, test on p's test robots;
* d10, d20: as c, with the first 10 / 20 non-test robots of p added to training.

Within a scenario every split has the same number of training robots, so its trainings run as one vmapped
program.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from armfleet.errors import ConfigError
from armfleet.robots.platforms import PLATFORM_LETTER

SCENARIOS = ("a", "b", "c", "d10", "d20")


@dataclasses.dataclass(frozen=True)
class Split:
    name: str
    train: tuple[int, ...]
    test: tuple[int, ...]


def novel_robots(robots, n_test: int) -> dict[str, list[int]]:
    by_platform: dict[str, list[int]] = {}
    for i, r in enumerate(robots):
        by_platform.setdefault(r.platform, []).append(i)
    for p, ids in by_platform.items():
        if len(ids) <= n_test:
            raise ConfigError(f"platform {p} has {len(ids)} robots: need more than n_test = {n_test}")
    return {p: ids[-n_test:] for p, ids in by_platform.items()}


def labels(robots, n_test: int) -> dict[int, str]:
    """Paper-style labels of the test robots: Y1, Y2, ..., K1, F1, B1 (platform letter and index)."""
    return {i: f"{PLATFORM_LETTER[p]}{k + 1}" for p, ids in novel_robots(robots, n_test).items()
            for k, i in enumerate(ids)}


def splits(robots, scenario: str, n_test: int) -> list[Split]:
    if scenario not in SCENARIOS:
        raise ConfigError(f"unknown scenario {scenario!r}: choose from {', '.join(SCENARIOS)}")
    tests = novel_robots(robots, n_test)
    held = {i for ids in tests.values() for i in ids}
    pool = {p: [i for i, r in enumerate(robots) if r.platform == p and i not in held] for p in tests}
    platforms = list(tests)
    if scenario == "a":
        return [Split(f"a_{p}", tuple(pool[p]), tuple(tests[p])) for p in platforms]
    if scenario == "b":
        return [Split("b", tuple(sorted(i for p in platforms for i in pool[p])), tuple(sorted(held)))]
    if len(platforms) < 2:
        raise ConfigError(f"scenario {scenario} needs at least two platforms")
    extra = 0 if scenario == "c" else int(scenario[1:])
    out = []
    for p in platforms:
        if extra > len(pool[p]):
            raise ConfigError(f"scenario {scenario} adds {extra} robots of {p}, which has {len(pool[p])}")
        train = sorted(i for q in platforms if q != p for i in pool[q]) + pool[p][:extra]
        out.append(Split(f"{scenario}_{p}", tuple(train), tuple(tests[p])))
    return out


def stack_train_ids(split_list: list[Split]) -> np.ndarray:
    sizes = {len(s.train) for s in split_list}
    if len(sizes) != 1:
        raise ConfigError(f"the splits of one scenario must have equal training sizes, got {sorted(sizes)}")
    return np.array([s.train for s in split_list])
