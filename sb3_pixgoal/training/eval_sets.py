"""The goal sets that evaluations run on: a development set for training curves and every config choice, and a
disjoint test set for published figures, each drawn from the env's own samplers with reserved reset seeds."""

import hashlib

import gymnasium as gym
import numpy as np

#: First reset seed of each named set. A set uses seeds ``[first, first + SET_SEEDS)`` only, so the sets never share
#: a seed; any other integer names a custom set of that first seed (the seed ranges of training envs are not used).
EVAL_SETS = {"dev": 1_000_000, "test": 2_000_000}
#: Reset seeds reserved for each named set.
SET_SEEDS = 1_000_000
#: ``"pairs"``: each (start, goal) pair is one reset of its own seed, so ``n_pairs`` pairs have ``n_pairs`` distinct
#: goals. ``"paper"``: the paper's protocol (III.D), ``n_goals`` goals crossed with ``n_starts`` starts.
#: ``"benchmark"``: the env's fixed goal list (``env.unwrapped.benchmark_goals``, e.g. RoboYoga's 12 poses), each
#: from ``n_starts`` starts.
PROTOCOLS = ("pairs", "paper", "benchmark")
#: Seed offset of the starts under the paper protocol (its goals take the first seeds).
PAPER_STARTS_OFFSET = 100_000

Pairs = list[tuple[np.ndarray, np.ndarray]]


def set_sizes(protocol: str, n_pairs: int = 100, n_starts: int = 10, n_goals: int = 10) -> dict[str, int]:
    """
    :param protocol: One of :data:`PROTOCOLS`.
    :param n_pairs: Pairs of the ``"pairs"`` protocol.
    :param n_starts: Starts of the ``"paper"`` and ``"benchmark"`` protocols.
    :param n_goals: Goals of the ``"paper"`` protocol.
    :return: The counts that size a set of ``protocol``, by name (``n_pairs``; ``n_goals`` and ``n_starts``;
        ``n_starts``).
    """
    return {
        "pairs": dict(n_pairs=n_pairs),
        "paper": dict(n_goals=n_goals, n_starts=n_starts),
        "benchmark": dict(n_starts=n_starts),
    }[protocol]


def eval_set_seeds(
    eval_set: str | int = "dev", protocol: str = "pairs", n_pairs: int = 100, n_starts: int = 10, n_goals: int = 10
) -> list[range]:
    """
    :param eval_set: ``"dev"``, ``"test"`` (see :data:`EVAL_SETS`) or the first seed of a custom set.
    :param protocol: One of :data:`PROTOCOLS`.
    :param n_pairs: Pairs of the ``"pairs"`` protocol.
    :param n_starts: Starts of the ``"paper"`` protocol.
    :param n_goals: Goals of the ``"paper"`` protocol.
    :return: The reset seeds the set draws from: one range (pairs), or the goals' and the starts' (paper).
    :raises ValueError: For an unknown set or protocol, a count below 1, or a named set that would need more seeds
        than it has.
    """
    if isinstance(eval_set, str) and eval_set not in EVAL_SETS:
        raise ValueError(f"eval_set={eval_set!r}: choose one of {sorted(EVAL_SETS)} or give a seed (an integer).")
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol={protocol!r}: choose one of {PROTOCOLS}.")
    counts = set_sizes(protocol, n_pairs, n_starts, n_goals)
    if min(counts.values()) < 1:
        raise ValueError(f"An evaluation set needs at least one pair, got {counts} for protocol={protocol!r}.")
    first = EVAL_SETS[eval_set] if isinstance(eval_set, str) else int(eval_set)
    if protocol == "pairs":
        seeds = [range(first, first + n_pairs)]
    elif protocol == "benchmark":  # the goals are given: the starts take the seeds of the paper protocol's starts
        seeds = [range(first + PAPER_STARTS_OFFSET, first + PAPER_STARTS_OFFSET + n_starts)]
    else:
        seeds = [range(first, first + n_goals), range(first + PAPER_STARTS_OFFSET, first + PAPER_STARTS_OFFSET + n_starts)]
    overlapping = len(seeds) == 2 and seeds[0].stop > seeds[1].start  # paper goals past the starts' first seed
    if isinstance(eval_set, str) and (seeds[-1].stop > first + SET_SEEDS or overlapping):
        raise ValueError(f"The {eval_set!r} set has {SET_SEEDS} seeds; ask for fewer pairs than {counts}.")
    return seeds


def make_eval_pairs(
    env: gym.Env,
    eval_set: str | int = "dev",
    protocol: str = "pairs",
    n_pairs: int = 100,
    n_starts: int = 10,
    n_goals: int = 10,
) -> Pairs:
    """
    Draw an evaluation set from the env's own samplers, seeded, so it is identical at every evaluation and in
    every run. Under ``"pairs"`` the reset of seed ``s`` gives pair ``s``, its start and its own goal; under
    ``"paper"`` the reset of each goal seed gives a goal and that of each start seed a start, and all goals are
    crossed with all starts (all starts of goal 0 first); under ``"benchmark"`` the env's ``benchmark_goals`` are
    crossed with ``n_starts`` starts.

    :param env: A pixel goal env (its ``reset`` reports ``state`` and ``goal_state`` in ``info``).
    :param eval_set: ``"dev"``, ``"test"`` or the first seed of a custom set (see :func:`eval_set_seeds`).
    :param protocol: ``"pairs"`` (default), ``"paper"`` or ``"benchmark"``.
    :param n_pairs: Pairs of the ``"pairs"`` protocol.
    :param n_starts: Starts of the ``"paper"`` and ``"benchmark"`` protocols.
    :param n_goals: Goals of the ``"paper"`` protocol.
    :return: Pairs ``(start_state, goal_state)``.
    """
    seeds = eval_set_seeds(eval_set, protocol, n_pairs, n_starts, n_goals)
    if protocol == "pairs":
        infos = [env.reset(seed=seed)[1] for seed in seeds[0]]
        return [(np.array(info["state"]), np.array(info["goal_state"])) for info in infos]
    if protocol == "benchmark":
        benchmark_goals = getattr(env.unwrapped, "benchmark_goals", None)
        if benchmark_goals is None:
            raise ValueError(
                f"protocol='benchmark' needs an env with benchmark_goals (e.g. PixelGoalWalkerPose-v0), not {env}."
            )
        starts = [np.array(env.reset(seed=seed)[1]["state"]) for seed in seeds[0]]
        return [(start, np.array(goal)) for goal in benchmark_goals for start in starts]
    goals = [np.array(env.reset(seed=seed)[1]["goal_state"]) for seed in seeds[0]]
    starts = [np.array(env.reset(seed=seed)[1]["state"]) for seed in seeds[1]]
    return [(start, goal) for goal in goals for start in starts]


def distinct_goals(pairs: Pairs) -> list[np.ndarray]:
    """
    :param pairs: An evaluation set, from :func:`make_eval_pairs`.
    :return: Its distinct goal states, in the order they first appear (the order of ``success_by_goal``).
    """
    goals: list[np.ndarray] = []
    for _, goal in pairs:
        if not any(np.array_equal(seen, goal) for seen in goals):
            goals.append(goal)
    return goals


def pairs_digest(pairs: Pairs) -> str:
    """
    :param pairs: An evaluation set.
    :return: A short hash of it, to check that two evaluations used the same (start, goal) pairs.
    """
    data = np.stack([np.concatenate([start, goal]) for start, goal in pairs]).astype(np.float64)
    return hashlib.sha1(data.tobytes()).hexdigest()[:16]


def success_standard_error(success_rate: float, n_pairs: int) -> float:
    """
    :param success_rate: A success rate over ``n_pairs`` independent pairs.
    :param n_pairs: The number of pairs.
    :return: Its binomial standard error, ``sqrt(p (1 - p) / n)`` (at most ``0.5 / sqrt(n)``: 0.05 for 100 pairs).
        Pairs that share goals (the paper protocol) are not independent: their error is larger.
    """
    return float(np.sqrt(success_rate * (1.0 - success_rate) / n_pairs))
