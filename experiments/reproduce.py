"""
Run one row of docs/benchmarks.md or docs/ablations.md that needs code outside the package (``knobs.py``,
``actor_routes.py``, ``wall_goals.py``, ``previous_frame.py`` beside this script) through ``benchmarks/reproduce.py``:
the same flags, zoo entry, training sequence and ``runs/<row>/seed<k>/`` folders.

Usage, from the repository root (neither benchmarks/ nor experiments/ is installed):
``python -m experiments.reproduce ROW [--seed 0] [--updates 20000] [--eval-freq 2000]`` (the numbers count
gradient updates); ``python -m experiments.reproduce --list`` shows the rows.
"""

from typing import Any

import gymnasium as gym

from benchmarks.reproduce import ENV_IDS, ONE_STEP_NO_PENALTY
from benchmarks.reproduce import main as run_row
from experiments.actor_routes import ActorRoutedTD3
from experiments.knobs import ActionPenaltyTD3
from experiments.previous_frame import PreviousFrameTD3, with_previous_frame
from experiments.wall_goals import WallBandGoalWrapper

# Row name -> env id and overrides of the algorithm / buffer kwargs, as in benchmarks/reproduce.py.
ROWS: dict[str, dict[str, Any]] = {}
# HER's DDPG action penalty against the bang-bang policy that overshoots wall and corner goals.
# HER's 1.0 held the actions to an RMS of 0.18 on point_mass: its Q scale is larger than this dense reward's.
for _coef in (0.03, 0.1, 1.0):
    for _short in ("reacher", "point_mass"):
        ROWS[f"action_l2_{_coef}-{_short}"] = dict(env=ENV_IDS[_short], action_l2=_coef)
# 0.1 fixed the corner goal but held the mass 6 mm outside another goal's radius: fade it out instead.
ROWS["action_l2_0.1_until_15000-point_mass"] = dict(env="PixelGoalPointMass-v0", action_l2=0.1, action_l2_until=15000)
# HER's exploration: 20% uniformly random actions (HER's paper, appendix). The wall misses rest pressed into the wall,
# where the policy's saturated action plus its 0.1 noise never tries leaving it.
ROWS["random_action_0.2-point_mass"] = dict(env="PixelGoalPointMass-v0", random_action_prob=0.2)
# Half the training episodes aim at a goal 2 mm to 3 cm off a wall (18% of the arena): the models leave such goals for
# the wall, and their own episodes, HER's future goals, visit that band 2-3x less than by area.
ROWS["wall_goals_0.5-point_mass"] = dict(env="PixelGoalPointMass-v0", wall_goal_ratio=0.5)
# Gradient routing through the actor loss (paper Figure 6), beside benchmarks/reproduce.py's routing-* rows: with the
# online reward, and with the pretrained one.
for _routing in ("critic+contrastive", "critic"):
    _kwargs = dict(env="PixelGoalPointMass-v0", encoder_gradients=_routing, actor_trains_encoder=True)
    ROWS[f"routing-{_routing}+actor"] = _kwargs
    ROWS[f"routing_pretrained-{_routing}+actor"] = dict(_kwargs, pretrained=True)
# The previous frame beside the current one (velocities; paper III.A leaves it for when they are needed).
for _short in ("reacher", "point_mass"):
    ROWS[f"previous_frame-{_short}"] = dict(env=ENV_IDS[_short], previous_frame=True)
ROWS["previous_frame-reacher"].update(ONE_STEP_NO_PENALTY)  # as benchmarks/reproduce.py's reacher ablation rows
# The same with the shared translation and the target actor set here, so the row keeps its meaning if the entry changes.
ROWS["previous_frame-target_actor-point_mass"] = dict(
    env="PixelGoalPointMass-v0",
    previous_frame=True,
    policy_kwargs=dict(features_extractor_kwargs=dict(shared_translation=True), predict_with_target_actor=True),
)


class ExperimentTD3(ActionPenaltyTD3, ActorRoutedTD3, PreviousFrameTD3):
    """Every experiment option of this folder in one class; with them all off it trains as ContrastiveTD3."""


def wall_band_goals(env: gym.Env, ratio: float) -> gym.Env:
    """
    :param env: The training env.
    :param ratio: Share of its resets whose goal lies just off a wall.
    :return: The env in a ``WallBandGoalWrapper``.
    """
    return WallBandGoalWrapper(env, ratio=ratio)


#: Row keys that wrap the training env -> the function that does it.
ENV_WRAPPERS = {"wall_goal_ratio": wall_band_goals, "previous_frame": with_previous_frame}
#: The keys of ENV_WRAPPERS that change the observations, and so wrap the evaluation envs too.
EVAL_WRAPPED = ("previous_frame",)


def main(argv: list[str] | None = None) -> None:
    """
    :param argv: Command-line arguments; None reads ``sys.argv``.
    """
    run_row(
        argv, rows=ROWS, algo_class=ExperimentTD3, env_wrappers=ENV_WRAPPERS, description=__doc__, eval_wrapped=EVAL_WRAPPED
    )


if __name__ == "__main__":
    main()
